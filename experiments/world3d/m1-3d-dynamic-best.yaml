# The best variant on M1-3D with its two movers (the patrol lines of envs/maps/m1-3d.txt); the optimum it is
# reported against is the space-time planner's collision-free path.
name: m1-3d-dynamic-best
seed: 0
env: {id: GridNav3D-M1-v0, kwargs: {on_collision: terminate, max_episode_steps: 200, n_movers: 2}}
algo: dqn
dqn: {learning_rate: 0.001, gamma: 0.95, buffer_size: 20000, batch_size: 32, train_freq: 1, gradient_steps: 1,
      learning_starts: 32, target_update_interval: 1, tau: 0.02, max_grad_norm: null, loss: mse}
policy: {net_arch: [128, 128], activation: relu}
exploration: {schedule: exponential, initial: 0.9, final: 0.01, decay: 0.99}
aids: {action_masking: true, mask_target: true, shaping: true}
budget: {episodes: 300, timesteps: 200000}
convergence: {window: 20}
early_stop: false
