# The state-of-the-art comparison: qrdqn from its comparison config (experiments/sota/m2-qrdqn.yaml) tuned for the state-of-the-art
# comparison, under the same search as every other learner (sweeps/tune-sota/*.yaml: 4 keys, `harness tune SPEC
# --trials 16 --workers 2`, 2 seeds, the comparison's budget of 15,000 environment steps on M2; `make tune-sota`
# runs them all). The score is the median environment step at which the greedy policy converged (greedy_window),
# twice the budget for never.
name: tune-sota-m2-qrdqn
base: ../../experiments/sota/m2-qrdqn.yaml
params:
  qrdqn.learning_rate: {low: 0.00001, high: 0.01, log: true}
  qrdqn.exploration_fraction: {low: 0.05, high: 0.5}
  qrdqn.target_update_interval: [1, 10, 100, 1000, 10000]
  qrdqn.train_freq: [1, 4, 16]
seeds: 2
first_seed: 100      # seeds 100-101: away from the comparison's seeds 0-9
set:
  budget.episodes: null
  budget.timesteps: 15000
  early_stop: true     # the score is the convergence step, which stopping after it does not change
  qrdqn.gradient_steps: -1   # as many updates as steps collected (the zoo's 128 per 256 steps, scaled to train_freq)
