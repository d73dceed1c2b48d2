# The documentation site: make docs (mkdocs build --strict) into site/, or mkdocs serve while writing.
site_name: gridnav-harness
site_description: An experiment harness that reproduces, checks and extends deep Q-learning path planning on grid worlds.
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false   # site/index.html opens from disk, links included

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.highlight

# docs/hooks.py: the config reference generated from the schema, and the repository's results/ and
# BENCHMARKS.md brought into the site (under repo/).
hooks:
  - docs/hooks.py
exclude_docs: |
  hooks.py
  __pycache__/

# Every link, anchor and page checked: a broken one fails the strict build.
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Guide:
      - Environments and maps: environments.md
      - Three dimensions and coverage: world3d.md
      - Continuous actions and RRT*: continuous.md
      - The experiment config: config.md
      - Learners: learners.md
      - Runs, play, TensorBoard, checkpoints: runs.md
      - Sweeps and the two engines: sweeps.md
      - Reports and analyses: reports.md
      - rl-baselines3-zoo: zoo.md
      - Reliability and limits: reliability.md
  - Benchmarks: benchmarks.md
  - What we measured:
      - Summary: results.md
      - Cross-check: repo/results/crosscheck.md
      - Cross-check findings: repo/results/crosscheck-findings.md
      - Reproduction audit: repo/results/audit.md
      - Tables under tabular Q-learning: repo/results/audit-qlearning.md
      - State of the art: repo/results/sota.md
      - State of the art, tabular re-run: repo/results/sota-qlearning.md
      - Moving obstacles and unseen maps: repo/results/dynamic.md
      - Voxel worlds: repo/results/world3d.md
      - Learning aids (ablation): repo/results/ablation.md
      - The two engines: repo/results/engines.md
      - BENCHMARKS.md: repo/BENCHMARKS.md
  - Reference:
      - Config keys: reference/config.md
