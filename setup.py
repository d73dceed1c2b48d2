"""What the wheel holds, beside pyproject.toml's metadata: every package of ``envs/`` and ``harness/``, and the
paper's experiment configs and sweep specs as package data.

The YAML ships under ``harness/builtin/`` (`harness.config.builtins`: ``harness train m2-best``, ``harness list``)
from the top-level ``experiments/`` and ``sweeps/`` that the Makefile and the docs name, the two folders side by
side as in the repository, so that a spec's ``base: ../experiments/m1.yaml`` resolves inside the package too. A
folder that ``package_dir`` maps to another name is not found by ``packages.find``, hence this file: it lists
the packages at build time, so that a new package or data folder needs no edit here.
"""

from __future__ import annotations

from pathlib import Path

from setuptools import find_namespace_packages, setup

ROOT = Path(__file__).resolve().parent
#: Each shipped data folder and the package it becomes.
DATA = {"experiments": "harness.builtin.experiments", "sweeps": "harness.builtin.sweeps"}


def data_packages() -> dict[str, str]:
    """Every folder of shipped YAML by its package name (``harness.builtin.experiments.sota.tuned``)."""
    found = {}
    for folder, package in DATA.items():
        top = ROOT / folder
        for path in sorted(p for p in [top, *top.rglob("*")] if p.is_dir()):
            if any(path.glob("*.yaml")):
                found[".".join([package, *path.relative_to(top).parts])] = path.relative_to(ROOT).as_posix()
    return found


setup(
    packages=[*find_namespace_packages(str(ROOT), include=["envs", "envs.*", "harness", "harness.*"]),
              *data_packages()],
    package_dir=dict(data_packages()),
    package_data={
        "envs": ["py.typed"],  # PEP 561: the type hints are part of the package
        "harness": ["py.typed"],
        "envs.maps": ["*.txt"],
        **{package: ["*.yaml"] for package in data_packages()},
    },
)
