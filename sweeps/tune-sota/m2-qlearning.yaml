# The state-of-the-art comparison: tabular Q-learning (../../experiments/m2-qlearning.yaml) tuned for the state-of-the-art comparison,
# under the same search as every other learner (sweeps/tune-sota/*.yaml: 4 keys, `harness tune SPEC --trials 16
# --workers 2`, 2 seeds, the comparison's budget of 15,000 environment steps on M2; `make tune-sota` runs them
# all). The score is the median environment step at which the greedy policy converged (greedy_window), twice the
# budget for never.
name: tune-sota-m2-qlearning
base: ../../experiments/m2-qlearning.yaml
params:
  qlearning.alpha: {low: 0.01, high: 1.0, log: true}
  qlearning.gamma: {low: 0.8, high: 0.999}
  qlearning.initial_q: {low: 0.0, high: 1.0}
  exploration.decay: {low: 0.9, high: 0.999}
seeds: 2
first_seed: 100      # seeds 100-101: away from the comparison's seeds 0-9
set:
  budget.episodes: null
  budget.timesteps: 15000
  early_stop: true     # the score is the convergence step, which stopping after it does not change
