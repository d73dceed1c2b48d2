"""The ``evaluation:`` section of an experiment config: held-out maps the trained policy is judged on.

```yaml
evaluation:
  maps: [m1, m2, "random:9x9:0.25:1000-1019"]   # built-in names, map files, random:HxW:DENSITY:SEED[-LAST]
  episodes: 5                                  # greedy episodes per map (more than 1 only matters with movers)
```

A map entry is a built-in name, a map file (relative to the config file, as ``env.kwargs.map``), or a random
map ``random:HxW:DENSITY:SEED`` (`envs.random_map` of that seed), where ``SEED-LAST`` stands for one map of each
seed from SEED to LAST. A separate module so that `harness.config.schema` stays one screen per idea; it imports nothing
from `harness.config.schema`.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

#: ``random:HxW:DENSITY:FIRST-LAST``: one random map per seed FIRST .. LAST.
RANDOM_RANGE = re.compile(r"^(random:\d+x\d+:[0-9]*\.?[0-9]+):(\d+)-(\d+)$")
#: Most maps one evaluation may name (each is a set of episodes after training).
MAX_EVALUATION_MAPS = 1000
#: Most digits of a seed in a ``FIRST-LAST`` range (Python refuses to read integers of more than 4,300).
MAX_SEED_DIGITS = 20


def expand_maps(specs: list[str]) -> list[str]:
    """The map specs with every ``...:FIRST-LAST`` range written out, one spec per seed; `ValueError` for an
    empty range or more than `MAX_EVALUATION_MAPS` maps in all, counted before a range is written out."""
    if len(specs) > MAX_EVALUATION_MAPS:
        raise ValueError(f"names {len(specs)} maps; at most {MAX_EVALUATION_MAPS} are allowed.")
    out: list[str] = []
    for spec in specs:
        match = RANDOM_RANGE.match(spec)
        if match is None:
            out.append(spec)
            continue
        if max(len(match[2]), len(match[3])) > MAX_SEED_DIGITS:
            raise ValueError(f"a seed of a range has at most {MAX_SEED_DIGITS} digits (2**64 has 20).")
        first, last = int(match[2]), int(match[3])
        if last < first:
            raise ValueError(f"{spec!r}: the seed range {first}-{last} is empty.")
        if len(out) + (last - first + 1) > MAX_EVALUATION_MAPS:  # arithmetic: the range is not built
            raise ValueError(f"{spec!r} names {last - first + 1} maps{' after the others' if out else ''}; at most "
                             f"{MAX_EVALUATION_MAPS} are allowed in all.")
        out.extend(f"{match[1]}:{seed}" for seed in range(first, last + 1))
    if len(out) > MAX_EVALUATION_MAPS:
        raise ValueError(f"names {len(out)} maps; at most {MAX_EVALUATION_MAPS} are allowed.")
    return out


class EvaluationConfig(BaseModel):
    """Held-out maps to judge the final policy on (`harness.run.evaluation`).

    - ``maps``: map specs (see the module docstring); ranges are expanded when the config is read, so the saved
      config lists every map that was evaluated.
    - ``episodes``: deterministic (greedy) episodes per map, each from its own seed (run seed + episode index).
    """

    model_config = ConfigDict(extra="forbid", use_attribute_docstrings=True)

    maps: list[str] = Field(min_length=1)
    """Map names, files or random:HxW:DENSITY:SEED[-LAST] ranges, at most 1,000 maps in all."""
    episodes: int = Field(1, ge=1, le=10_000)
    """Greedy episodes per map (episode k resets with seed + k)."""

    @field_validator("maps")
    @classmethod
    def _expanded(cls, value: list[str]) -> list[str]:
        return expand_maps(value)


def resolve_evaluation_maps(data: dict[str, Any], resolve: Callable[[str], str]) -> None:
    """Make the relative map file paths of ``evaluation.maps`` absolute with ``resolve`` (the config file's
    own rule for ``env.kwargs.map``)."""
    section = data.get("evaluation")
    if isinstance(section, dict) and isinstance(section.get("maps"), list):
        section["maps"] = [resolve(m) if isinstance(m, str) else m for m in section["maps"]]
