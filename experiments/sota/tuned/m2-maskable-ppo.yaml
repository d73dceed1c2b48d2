# Written by results/tuned_configs.py from `harness tune sweeps/tune-sota/m2-maskable-ppo.yaml --trials 16
# --workers 2` (9 complete, 7 pruned): trial #2, median score 5322 over its 2 seeds (the convergence step; a run
# that never converged scores between one and two budgets of 15,000 steps, the more the less often its greedy
# policy reached the goal). Tuned on M2. The comparison (sweeps/sota-tuned-m*.yaml) runs it on seeds 0-9, the
# search ran on seeds 100-101.
name: m2-maskable-ppo-tuned
env:
  id: GridNav-M2-v0
  kwargs:
    on_collision: terminate
  n_envs: 8
algo: maskable_ppo
maskable_ppo:
  n_steps: 16
  batch_size: 64
  gae_lambda: 0.95
  gamma: 0.9980264832583101
  n_epochs: 10
  ent_coef: 0.061829042120109055
  learning_rate: 0.002444059645354987
  clip_range: 0.2
budget:
  episodes: null
  timesteps: 15000
