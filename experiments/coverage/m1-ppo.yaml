# The coverage task (GridNav-Coverage-v0) on M1 with PPO (SB3), the settings of m1-maskable-ppo.yaml without masks.
name: m1-coverage-ppo
env: {id: GridNav-Coverage-v0, kwargs: {map: m1}, n_envs: 8, max_episode_steps: 300}
algo: ppo
ppo: {n_steps: 128, batch_size: 64, gae_lambda: 0.95, gamma: 0.99, n_epochs: 10, ent_coef: 0.01,
      learning_rate: 2.5e-4, clip_range: 0.2}
budget: {episodes: null, timesteps: 100000}
