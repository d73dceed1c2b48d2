"""The documentation: the site builds with ``mkdocs build --strict``, the generated config reference covers and
describes every key of the schema, no page cites a tracker number, and the README's links lead somewhere."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest
from conftest import REPO

DOCS = REPO / "docs"
README = REPO / "README.md"


def hooks() -> ModuleType:
    """docs/hooks.py, loaded as mkdocs loads it (a module from a path, registered in ``sys.modules``)."""
    name = "gridnav_docs_hooks"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, DOCS / "hooks.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def _flat_keys(value: object, prefix: str = "") -> set[str]:
    """The dotted keys of a nested mapping, sections and leaves, as a config dump holds them."""
    if not isinstance(value, dict):
        return set()
    found: set[str] = set()
    for key, inner in value.items():
        dotted = f"{prefix}{key}"
        found.add(dotted)
        if isinstance(inner, dict) and inner and not dotted.endswith(("kwargs", "params", "set")):
            found |= _flat_keys(inner, f"{dotted}.")
    return found


@pytest.mark.timeout(120)
def test_the_site_builds_with_strict_link_checks(tmp_path: Path) -> None:
    site = tmp_path / "site"
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)], cwd=REPO,
                          capture_output=True, text=True, timeout=120, env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert done.returncode == 0, done.stderr[-3000:]
    reference = (site / "reference" / "config.html").read_text(encoding="utf-8")
    assert "dqn.learning_rate" in reference and "params.&lt;key&gt;.low" in reference
    assert (site / "repo" / "results" / "crosscheck.html").is_file()  # "What we measured" links the reports
    assert (site / "repo" / "results" / "figures" / "crosscheck.png").is_file()  # and the figures they show
    assert (site / "repo" / "bench" / "growth.png").is_file()  # BENCHMARKS.md's figure


def test_the_reference_lists_every_key_of_a_resolved_config_and_of_a_spec() -> None:
    from harness.config.schema import ExperimentConfig
    from harness.sweep.spec import SweepSpec

    documented = {doc.key for doc in hooks().experiment_keys()}
    config = ExperimentConfig(name="x", evaluation={"maps": ["m1"]}).model_dump(mode="json")
    assert _flat_keys(config) - documented == set()
    spec_keys = {doc.key for doc in hooks().sweep_keys()}
    assert set(SweepSpec.model_fields) <= spec_keys
    assert {"params.<key>.low", "paper[].convergence_episode"} <= spec_keys
    by_key = {doc.key: doc for doc in hooks().experiment_keys()}
    assert by_key["dqn.gamma"].bounds == ">= 0, <= 1" and by_key["dqn.gamma"].default == "0.95"
    assert "'huber'" in by_key["dqn.loss"].bounds and by_key["evaluation"].default == "null"


def test_every_key_of_the_reference_has_a_description() -> None:
    """A key added to the schema without a description (a field docstring) fails here, so the reference the
    site generates from the schema documents every key."""
    undescribed = [doc.key for doc in [*hooks().experiment_keys(), *hooks().sweep_keys()] if not doc.description]
    assert undescribed == [], f"{len(undescribed)} keys have no description: {', '.join(undescribed)}"


def _documentation_files() -> list[Path]:
    return [README, *sorted(p for p in DOCS.rglob("*") if p.is_file() and "__pycache__" not in p.parts)]


#: A tracker reference: "issue 17", "Issues 9 and 12", "#18" (not an HTML entity such as ``&#39;``).
TRACKER = re.compile(r"\bissues? \d+|(?<![&\w])#\d+\b", re.IGNORECASE)


def test_no_page_cites_a_tracker_number() -> None:
    cited = [f"{path.relative_to(REPO)}:{number}: {match.group(0)}"
             for path in _documentation_files()
             for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1)
             for match in TRACKER.finditer(line)]
    assert cited == []


def test_the_tracker_pattern_finds_what_it_should() -> None:
    assert TRACKER.search("the cross-check (issue 17)") and TRACKER.search("Issues 9 and 12")
    assert TRACKER.search("see #18") and not TRACKER.search("&#39;") and not TRACKER.search("## 1. Speed")


def _anchors(page: Path) -> set[str]:
    """The anchors of a Markdown page's headings, as mkdocs' toc makes them (or an explicit ``{#id}``)."""
    from markdown.extensions.toc import slugify

    found = set()
    for line in page.read_text(encoding="utf-8").splitlines():
        heading = re.match(r"#{1,6} (.*?)(?: \{#([\w-]+)\})?\s*$", line)
        if heading:
            found.add(heading.group(2) or slugify(re.sub(r"[`*]", "", heading.group(1)), "-"))
    return found


def test_the_readmes_links_lead_to_files_and_anchors_that_exist() -> None:
    text = README.read_text(encoding="utf-8")
    links = re.findall(r"\]\(([^)\s]+)\)", text)
    assert len(links) >= 10
    for link in links:
        if re.match(r"[a-z]+:", link):
            continue
        path, _, anchor = link.partition("#")
        target = REPO / path
        assert target.is_file(), f"README links to {link}, which is not a file"
        if anchor:
            assert anchor in _anchors(target), f"README links to {link}: {path} has no heading #{anchor}"


def test_a_brought_in_report_keeps_its_links_to_the_site_and_unlinks_the_rest() -> None:
    known = {"repo/results/sota.md", "repo/results/sota-m1.png"}
    markdown = ("See [the re-run](sota-qlearning.md), [sota](sota.md#both-maps), ![m1](sota-m1.png), "
                "[m1.yaml](../experiments/m1.yaml), [the tests](../tests/) and [a site](https://example.org).")
    out = hooks().unlink_missing(markdown, "repo/results/sota.md", known | {"repo/results/sota-qlearning.md"})
    assert out == markdown.replace("[m1.yaml](../experiments/m1.yaml)", "`m1.yaml`").replace(
        "[the tests](../tests/)", "the tests")
