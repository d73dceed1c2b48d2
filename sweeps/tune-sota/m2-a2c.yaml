# The state-of-the-art comparison: a2c from its comparison config (experiments/sota/m2-a2c.yaml, 8 environments) tuned for the state-of-
# the-art comparison, under the same search as every other learner (sweeps/tune-sota/*.yaml: 4 keys, `harness tune
# SPEC --trials 16 --workers 2`, 2 seeds, the comparison's budget of 15,000 environment steps on M2; `make tune-
# sota` runs them all). The score is the median environment step at which the greedy policy converged
# (greedy_window), twice the budget for never.
name: tune-sota-m2-a2c
base: ../../experiments/sota/m2-a2c.yaml
params:
  a2c.learning_rate: {low: 0.00001, high: 0.01, log: true}
  a2c.ent_coef: {low: 0.0001, high: 0.1, log: true}
  a2c.n_steps: [5, 8, 16, 32]
  a2c.gamma: {low: 0.9, high: 0.999}
seeds: 2
first_seed: 100      # seeds 100-101: away from the comparison's seeds 0-9
set:
  budget.episodes: null
  budget.timesteps: 15000
  early_stop: true     # the score is the convergence step, which stopping after it does not change
