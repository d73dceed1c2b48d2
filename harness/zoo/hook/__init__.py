"""The folder that registers the GridNav environments in the zoo's scripts that have no ``--gym-packages``
(``record_video``, ``record_training``, ``push_to_hub``): Gymnasium 1.x loads no plugins, and those scripts look
the environment up in the registry before anything imports ``envs``.

The zoo's ``rl_zoo3.import_envs``, which every zoo script imports, imports a module named ``custom_envs`` when
one is importable: the zoo's own place for a custom environment. This folder holds one (`custom_envs`: ``import
envs``), and `with_hook` puts the folder on ``PYTHONPATH``, so that only a process started so (and its children:
``record_training`` runs ``python -m rl_zoo3.record_video``) sees it; nothing is installed under that name.
`harness.zoo.with_envs` runs a zoo script that way.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

#: The folder that holds ``custom_envs.py``.
HOOK_DIR = Path(__file__).resolve().parent


def with_hook(environ: Mapping[str, str]) -> dict[str, str]:
    """``environ`` with `HOOK_DIR` first on ``PYTHONPATH``."""
    paths = [str(HOOK_DIR), *(p for p in environ.get("PYTHONPATH", "").split(os.pathsep) if p)]
    return {**environ, "PYTHONPATH": os.pathsep.join(paths)}
