# Plain SB3 DQN on M2 with every one of the library's defaults (learning_rate 1e-4, buffer 1e6,
# learning_starts 100, batch 32, train_freq 4, target_update_interval 10000, exploration over the first 10% of
# the budget down to 0.05, Huber loss): the zoo's starting point, untuned.
name: m2-dqn-sb3
env: {id: GridNav-M2-v0, kwargs: {on_collision: terminate}}
algo: dqn_sb3
budget: {episodes: null, timesteps: 15000}
