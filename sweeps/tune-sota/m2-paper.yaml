# The state-of-the-art comparison: the paper's DQN (its Table 2 setting, experiments/m2.yaml), over its own three trend-table knobs and
# the target-network period it does not state, tuned for the state-of-the-art comparison, under the same search as
# every other learner (sweeps/tune-sota/*.yaml: 4 keys, `harness tune SPEC --trials 16 --workers 2`, 2 seeds, the
# comparison's budget of 15,000 environment steps on M2; `make tune-sota` runs them all). The score is the median
# environment step at which the greedy policy converged (greedy_window), twice the budget for never.
name: tune-sota-m2-paper
base: ../../experiments/m2.yaml
params:
  dqn.learning_rate: {low: 0.0001, high: 0.03, log: true}
  dqn.gamma: {low: 0.8, high: 0.999}
  exploration.initial: {low: 0.3, high: 1.0}
  dqn.target_update_interval: [1, 10, 100, 500, 2000]
seeds: 2
first_seed: 100      # seeds 100-101: away from the comparison's seeds 0-9
set:
  budget.episodes: null
  budget.timesteps: 15000
  early_stop: true     # the score is the convergence step, which stopping after it does not change
