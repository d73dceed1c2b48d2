"""Analyses across sweep folders, each a ``harness analyze`` command (`harness.reports.commands`).

- `harness.reports.audit`: the reproduction audit (``results/audit.md``,
``results/audit-qlearning.md``);
- `harness.reports.sota`: the state-of-the-art comparison with SB3 and sb3-contrib learners
(``results/sota.md``);
- `harness.reports.ablation`: the learning aids' ablation and robustness report (``results/ablation.md``);
- `harness.reports.crosscheck`: the harness-vs-reference cross-check (``results/crosscheck.md``) and the
  runner of the reference learners (``tests/reference/``);
- `harness.reports.tuned_configs`: the tuned learners' configs (``experiments/sota/tuned/``) from their searches.

Each reads sweep folders through `harness.sweep.sweep_folder`, never by their file names.
"""
