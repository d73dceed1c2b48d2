# QR-DQN (sb3-contrib) on M1. Its defaults (as SB3 DQN's) update the target network every 10,000 steps,
# once in the comparison's budget, so the update schedule follows rl-baselines3-zoo's CartPole entry (QR-DQN,
# hyperparams/qrdqn.yml: learning_rate 2.3e-3, batch 64, buffer 100000, learning_starts 1000, gamma 0.99,
# target_update_interval 10, train_freq 256, gradient_steps 128, exploration_fraction 0.16, final eps 0.04,
# n_quantiles 10: the default 200 makes each of the 7,500 updates about 20 times dearer).
name: m1-qrdqn
env: {id: GridNav-M1-v0, kwargs: {on_collision: terminate}}
algo: qrdqn
qrdqn: {learning_rate: 2.3e-3, batch_size: 64, buffer_size: 100000, learning_starts: 1000, gamma: 0.99,
        target_update_interval: 10, train_freq: 256, gradient_steps: 128, exploration_fraction: 0.16,
        exploration_final_eps: 0.04, policy_kwargs: {n_quantiles: 10}}
budget: {episodes: null, timesteps: 15000}
