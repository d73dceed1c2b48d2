# The tabular learners of sweeps/sota-m2.yaml again, after the tie-break fix
# (qlearning.tie_break: random), under the comparison's budget of 15,000 environment steps and its 10 seeds.
# Only the tabular learner's code changed, so the other learners of results/sota.md stand as measured.
# `make sota-qlearning` runs it beside sweeps/sota-qlearning-tuned-m2.yaml and writes results/sota-qlearning.md.
name: sota-qlearning-m2
mode: configs
configs:
  - ../experiments/m2-qlearning.yaml                     # the paper's comparator
  - ../experiments/sota/m2-qlearning-masked.yaml
seeds: 10
set:
  budget.episodes: null
  budget.timesteps: 15000
  early_stop: false
