# A2C (SB3) on M2 with the library's defaults (n_steps 5, learning_rate 7e-4, gamma 0.99, RMSprop) and
# 8 environments, as rl-baselines3-zoo runs A2C on small discrete tasks.
name: m2-a2c
env: {id: GridNav-M2-v0, kwargs: {on_collision: terminate}, n_envs: 8}
algo: a2c
budget: {episodes: null, timesteps: 15000}
