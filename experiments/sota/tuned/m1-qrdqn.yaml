# Written by results/tuned_configs.py from `harness tune sweeps/tune-sota/m2-qrdqn.yaml --trials 16 --workers 2`
# (16 complete): trial #11, median score 29578 over its 2 seeds (the convergence step; a run that never converged
# scores between one and two budgets of 15,000 steps, the more the less often its greedy policy reached the goal).
# The values tuned on M2, run on M1 (not tuned on M1). The comparison (sweeps/sota-tuned-m*.yaml) runs it on seeds
# 0-9, the search ran on seeds 100-101.
name: m1-qrdqn-tuned
env:
  id: GridNav-M1-v0
  kwargs:
    on_collision: terminate
algo: qrdqn
qrdqn:
  learning_rate: 0.008577560098778922
  batch_size: 64
  buffer_size: 100000
  learning_starts: 1000
  gamma: 0.99
  target_update_interval: 1000
  train_freq: 1
  gradient_steps: -1
  exploration_fraction: 0.07792588287444374
  exploration_final_eps: 0.04
  policy_kwargs:
    n_quantiles: 10
budget:
  episodes: null
  timesteps: 15000
