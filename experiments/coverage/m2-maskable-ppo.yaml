# The coverage task (GridNav-Coverage-v0) on M2: visit every free cell; +1 per new cell, -1 on a collision (the robot
# stays). MaskablePPO (sb3-contrib) with the rollout and batch of the 2-D comparison
# (experiments/sota/m1-maskable-ppo.yaml).
# Converged: the greedy policy covers every cell within the time limit.
name: m2-coverage-maskable-ppo
env: {id: GridNav-Coverage-v0, kwargs: {map: m2}, n_envs: 8, max_episode_steps: 300}
algo: maskable_ppo
maskable_ppo: {n_steps: 128, batch_size: 64, gae_lambda: 0.95, gamma: 0.99, n_epochs: 10, ent_coef: 0.01,
               learning_rate: 2.5e-4, clip_range: 0.2}
budget: {episodes: null, timesteps: 100000}
