"""Analyses across sweep folders, each a ``harness analyze`` command (`harness.analysis.commands`).

- `harness.analysis.audit`: issue 9's reproduction audit (``results/audit.md``, ``results/audit-qlearning.md``);
- `harness.analysis.sota`: issue 12's comparison with SB3 and sb3-contrib learners (``results/sota.md``);
- `harness.analysis.ablation`: issue 5's ablation and robustness report (``results/ablation.md``);
- `harness.analysis.crosscheck`: issue 17's harness-vs-reference cross-check (``results/crosscheck.md``) and the
  runner of the reference learners (``tests/reference/``);
- `harness.analysis.tuned_configs`: the tuned learners' configs (``experiments/sota/tuned/``) from their searches.

Each reads sweep folders through `harness.sweep.folder`, never by their file names.
"""
