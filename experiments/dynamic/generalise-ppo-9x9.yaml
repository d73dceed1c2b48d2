# Generalisation runs: PPO at the comparison's settings (experiments/sota/m1-ppo.yaml) on a fresh random
# map at every reset, with the egocentric window; see generalise-best-9x9.yaml.
name: generalise-ppo-9x9
env:
  id: GridNav-v0
  kwargs: {map: "random:9x9:0.25", view: {radius: 2}, on_collision: terminate, max_episode_steps: 200}
  n_envs: 8
algo: ppo
ppo: {n_steps: 128, batch_size: 64, gae_lambda: 0.95, gamma: 0.99, n_epochs: 10, ent_coef: 0.0,
      learning_rate: 2.5e-4, clip_range: 0.2}
budget: {episodes: null, timesteps: 15000}
evaluation:
  maps: [m1, m2, "random:9x9:0.25:100000-100009", "random:11x11:0.25:100000-100009"]
  episodes: 1
