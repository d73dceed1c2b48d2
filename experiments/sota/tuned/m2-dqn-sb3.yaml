# Written by results/tuned_configs.py from `harness tune sweeps/tune-sota/m2-dqn-sb3.yaml --trials 16 --workers 2`
# (16 complete): trial #0, median score 30000 over its 2 seeds (the convergence step; a run that never converged
# scores between one and two budgets of 15,000 steps, the more the less often its greedy policy reached the goal).
# Tuned on M2. The comparison (sweeps/sota-tuned-m*.yaml) runs it on seeds 0-9, the search ran on seeds 100-101.
name: m2-dqn-sb3-tuned
env:
  id: GridNav-M2-v0
  kwargs:
    on_collision: terminate
algo: dqn_sb3
budget:
  episodes: null
  timesteps: 15000
dqn_sb3:
  learning_rate: 0.008311303692128173
  exploration_fraction: 0.21297473215625368
  target_update_interval: 1
  train_freq: 4
