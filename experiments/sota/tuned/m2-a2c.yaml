# Written by results/tuned_configs.py from `harness tune sweeps/tune-sota/m2-a2c.yaml --trials 16 --workers 2` (16
# complete): trial #0, median score 30000 over its 2 seeds (the convergence step; a run that never converged
# scores between one and two budgets of 15,000 steps, the more the less often its greedy policy reached the goal).
# Tuned on M2. The comparison (sweeps/sota-tuned-m*.yaml) runs it on seeds 0-9, the search ran on seeds 100-101.
name: m2-a2c-tuned
env:
  id: GridNav-M2-v0
  kwargs:
    on_collision: terminate
  n_envs: 8
algo: a2c
budget:
  episodes: null
  timesteps: 15000
a2c:
  learning_rate: 0.0004043878009515106
  ent_coef: 0.005057020226496487
  n_steps: 16
  gamma: 0.9569972133507014
