# The paper's "classic DQN" comparator: Stable-Baselines3's DQN defaults (Huber loss, linear epsilon from 1.0
# to 0.05 over 10% of training, target update every 10000 steps, train every 4 steps), on map M2.
name: m2-dqn-classic
seed: 0
env: {id: GridNav-M2-v0, kwargs: {on_collision: terminate}}
algo: dqn
dqn:
  learning_rate: 0.0001
  gamma: 0.99
  buffer_size: 1000000
  batch_size: 32
  train_freq: 4
  gradient_steps: 1
  learning_starts: 100
  target_update_interval: 10000
  loss: huber
policy: {net_arch: [64, 64], activation: relu}
exploration: {schedule: linear, initial: 1.0, final: 0.05, decay_episodes: 100}
budget: {episodes: 1000, timesteps: 200000}
convergence: {window: 20}
