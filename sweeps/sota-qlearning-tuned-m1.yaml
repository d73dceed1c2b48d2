# The cross-check: the tuned tabular learners of sweeps/sota-tuned-m1.yaml again, after the tie-break fix (their values
# are the state-of-the-art comparison's, found by searches that broke ties toward the first move), under the comparison's budget of 15,000
# environment steps and its 10 seeds. `make sota-qlearning` runs it beside sweeps/sota-qlearning-m1.yaml.
name: sota-qlearning-tuned-m1
mode: configs
configs:
  - ../experiments/sota/tuned/m1-qlearning.yaml
  - ../experiments/sota/tuned/m1-qlearning-masked.yaml
seeds: 10
set:
  budget.episodes: null
  budget.timesteps: 15000
  early_stop: false
