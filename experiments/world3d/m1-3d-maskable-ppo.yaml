# MaskablePPO (sb3-contrib), masked by the environment's action_masks(), on M1-3D; rollout and batch as the 2-D
# comparison's (experiments/sota/m1-maskable-ppo.yaml, rl-baselines3-zoo's MiniGrid entry).
name: m1-3d-maskable-ppo
env: {id: GridNav3D-M1-v0, kwargs: {on_collision: terminate}, n_envs: 8}
algo: maskable_ppo
maskable_ppo: {n_steps: 128, batch_size: 64, gae_lambda: 0.95, gamma: 0.99, n_epochs: 10, ent_coef: 0.0,
               learning_rate: 2.5e-4, clip_range: 0.2}
budget: {episodes: null, timesteps: 15000}
