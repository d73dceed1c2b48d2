# PPO (SB3) on M2 for the state-of-the-art comparison (sweeps/sota-m2.yaml). SB3's defaults collect
# n_steps 2048 per environment before the first update: with 8 environments one rollout is 16,384 steps, more than
# the comparison's budget, so the rollout and batch follow rl-baselines3-zoo's MiniGrid entry (PPO,
# hyperparams/ppo.yml, MiniGrid-*: n_envs 8, n_steps 128, batch_size 64, gae_lambda 0.95, gamma 0.99,
# n_epochs 10, ent_coef 0.0, learning_rate 2.5e-4, clip_range 0.2).
name: m2-ppo
env: {id: GridNav-M2-v0, kwargs: {on_collision: terminate}, n_envs: 8}
algo: ppo
ppo: {n_steps: 128, batch_size: 64, gae_lambda: 0.95, gamma: 0.99, n_epochs: 10, ent_coef: 0.0,
      learning_rate: 2.5e-4, clip_range: 0.2}
budget: {episodes: null, timesteps: 15000}
