"""The package as a user installs it: a wheel built from this tree, installed (not editable) into a fresh virtual
environment, runs the README's quick start from a folder outside the repository, by the built-in names it ships.

The fresh environment gets its third-party packages from this test's own environment without copying them: a
``.pth`` file names a folder of links to them (the harness's own distribution left out), so that pip, run with
``--no-index`` and no configuration, installs the wheel alone and checks that every requirement, torch's range
included, is met by what is installed.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import sysconfig
import tomllib
from dataclasses import dataclass
from pathlib import Path

import pytest
from conftest import REPO
from packaging.requirements import Requirement
from test_readme_examples import SWEEP_CAP, blocks, shell_lines, words_of

#: What the wheel is built from: the files an sdist of this tree holds.
SOURCES = ("pyproject.toml", "setup.py", "README.md", "harness", "envs", "experiments", "sweeps")


@dataclass(frozen=True)
class Installed:
    """The fresh environment: its interpreter's folder of scripts, its site-packages, and its environment."""

    bin: Path
    site: Path
    env: dict[str, str]

    def run(self, words: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
        return subprocess.run(words, cwd=cwd, env=self.env, capture_output=True, text=True, timeout=240)


def _deps_folder(target: Path) -> Path:
    """A folder of links to every entry of this environment's site-packages but the harness's own (its
    editable-install finder and dist-info) and the ``.pth`` files."""
    target.mkdir()
    for entry in Path(sysconfig.get_paths()["purelib"]).iterdir():
        if entry.name.startswith(("gridnav_harness", "__editable__")) or entry.suffix == ".pth":
            continue
        (target / entry.name).symlink_to(entry)
    return target


def _fresh_env(bin_dir: Path) -> dict[str, str]:
    """This process's environment with ``bin_dir`` first on PATH, no other virtual environment, no pip config."""
    ours = {str(Path(sys.executable).parent), str(REPO / ".venv" / "bin")}
    path = [p for p in os.environ.get("PATH", "").split(os.pathsep) if p and p not in ours]
    env = {k: v for k, v in os.environ.items()
           if k not in ("VIRTUAL_ENV", "PYTHONPATH", "PYTHONHOME") and not k.startswith("PIP_")}
    return {**env, "PATH": os.pathsep.join([str(bin_dir), *path]), "PIP_CONFIG_FILE": os.devnull,
            "PIP_DISABLE_PIP_VERSION_CHECK": "1", "MPLBACKEND": "Agg"}


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Installed:
    root = tmp_path_factory.mktemp("package")
    source = root / "source"  # a copy: an in-tree build would write build/ and *.egg-info into the repository
    source.mkdir()
    for name in SOURCES:
        if not (REPO / name).exists():
            continue
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, source / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(REPO / name, source / name)
    fresh = root / "fresh"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(fresh)], check=True)
    site = Path(subprocess.run([str(fresh / "bin" / "python"), "-c", "import sysconfig; print(sysconfig.get_paths()"
                                "['purelib'])"], check=True, capture_output=True, text=True).stdout.strip())
    (site / "deps.pth").write_text(f"{_deps_folder(root / 'deps')}\n", encoding="utf-8")
    env = _fresh_env(fresh / "bin")
    pip = [str(fresh / "bin" / "python"), "-m", "pip"]
    built = subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", str(source), "-w",
                            str(root / "dist")], env=env, capture_output=True, text=True)
    assert built.returncode == 0, built.stdout[-3000:] + built.stderr[-3000:]
    wheel = next((root / "dist").glob("gridnav_harness-*.whl"))
    done = subprocess.run([*pip, "install", "--no-index", str(wheel)], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return Installed(fresh / "bin", site, env)


def quick_start() -> list[list[str]]:
    """The ``harness`` command lines of the README's "Quick start" block, a sweep's capped as
    tests/test_readme_examples.py caps it."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    heading = text.splitlines().index("## Quick start") + 1
    block = next(b for b in blocks(text) if b.language == "sh" and b.line > heading)
    lines = [words_of(line) for line in shell_lines(block)]
    return [[*w, *SWEEP_CAP] if w[:2] == ["harness", "sweep"] else w for w in lines if w[:1] == ["harness"]]


def test_the_installed_package_runs_the_quick_start_from_another_folder(installed: Installed,
                                                                        tmp_path: Path) -> None:
    where = installed.run([str(installed.bin / "python"), "-c", "import harness, envs; print(harness.__file__); "
                           "print(envs.__file__)"], tmp_path)
    assert where.stdout.splitlines() == [str(installed.site / "harness" / "__init__.py"),
                                         str(installed.site / "envs" / "__init__.py")]
    commands = quick_start()
    assert [w[:2] for w in commands] == [["harness", "train"], ["harness", "sweep"], ["harness", "report"]]
    for words in commands:
        done = installed.run(words, tmp_path)
        assert done.returncode == 0, f"{shlex.join(words)} exited {done.returncode}:\n{done.stderr[-3000:]}"
    summary = json.loads((tmp_path / "runs" / "m2-best" / "seed-0" / "summary.json").read_text(encoding="utf-8"))
    assert summary["episodes"] == 5
    meta = json.loads((tmp_path / "runs" / "sweep-m1" / "sweep.json").read_text(encoding="utf-8"))
    assert meta["spec"] == str(installed.site / "harness" / "builtin" / "sweeps" / "m1.yaml")
    assert (tmp_path / "runs" / "sweep-m1" / "trend_table.md").is_file()
    assert (tmp_path / "runs" / "sweep-m1" / "report.md").is_file()


def test_harness_list_prints_every_shipped_file(installed: Installed, tmp_path: Path) -> None:
    done = installed.run(["harness", "list"], tmp_path)
    assert done.returncode == 0, done.stderr
    titles = [line for line in done.stdout.splitlines() if line and not line.startswith(" ")]
    builtin = installed.site / "harness" / "builtin"
    assert titles == [f"experiments in {builtin / 'experiments'} (harness train NAME, harness check NAME):",
                      f"sweeps in {builtin / 'sweeps'} (harness sweep NAME; a spec with ranges: harness tune NAME):",
                      f"maps in {installed.site / 'envs' / 'maps'} (env.kwargs.map: NAME):"]
    listed = {line.split()[0] for line in done.stdout.splitlines() if line.startswith("  ")}
    shipped = {p.relative_to(REPO / folder).with_suffix("").as_posix() for folder in ("experiments", "sweeps")
               for p in (REPO / folder).rglob("*.yaml")}
    assert shipped - listed == set()
    assert {"m1", "m2", "m1-dynamic", "m2-dynamic", "m2-best", "smoke", "sota/tuned/m2-ppo"} <= listed


def test_the_installed_package_ships_type_hints_and_maps(installed: Installed, tmp_path: Path) -> None:
    assert (installed.site / "harness" / "py.typed").is_file()
    assert (installed.site / "envs" / "py.typed").is_file()
    script = ("import gymnasium, envs\nfrom envs.gridmap import load_map\n"
              "for name in ('m1', 'm2', 'm1-dynamic', 'm2-dynamic'):\n"
              "    grid = load_map(name)\n    print(name, grid.shape, grid.start, grid.goal)\n"
              "print(gymnasium.make('GridNav-M2-v0').reset(seed=0)[0].shape)\n")
    done = installed.run([str(installed.bin / "python"), "-c", script], tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[:2] == ["m1 (9, 9) (0, 0) (8, 8)", "m2 (11, 11) (0, 0) (10, 10)"]


def test_the_wheel_holds_every_module_and_shipped_file(installed: Installed) -> None:
    """Every module of envs/ and harness/, every map, and every experiment config and sweep spec of the tree
    (the latter under harness/builtin/), is installed: setup.py finds the packages, none is listed by hand."""
    def files(root: Path, pattern: str) -> set[str]:
        return {p.relative_to(root).as_posix() for p in root.rglob(pattern) if "__pycache__" not in p.parts}

    for package in ("envs", "harness"):
        assert files(REPO / package, "*.py") - files(installed.site / package, "*.py") == set()
    assert files(REPO / "envs" / "maps", "*.txt") == files(installed.site / "envs" / "maps", "*.txt")
    for folder in ("experiments", "sweeps"):
        assert files(REPO / folder, "*.yaml") == files(installed.site / "harness" / "builtin" / folder, "*.yaml")


def test_torch_range_holds_the_makefile_pin_and_no_other_minor() -> None:
    """pip cannot pick a torch the harness was not tested on; the CPU wheel the Makefile installs first meets the
    range, so pip keeps it instead of pulling a CUDA build."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    torch = next(Requirement(r) for r in project["dependencies"] if Requirement(r).name == "torch")
    pinned = re.search(r"^TORCH\s*\?=\s*torch==(\S+)$", (REPO / "Makefile").read_text(encoding="utf-8"), re.M)
    assert pinned is not None
    major, minor = (int(part) for part in pinned.group(1).split(".")[:2])
    assert torch.specifier.contains(pinned.group(1)) and torch.specifier.contains(f"{pinned.group(1)}+cpu")
    assert not torch.specifier.contains(f"{major}.{minor + 1}.0")
    assert not torch.specifier.contains(f"{major}.{minor - 1}.0")
