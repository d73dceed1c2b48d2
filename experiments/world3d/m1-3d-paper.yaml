# The paper's final setting (Table 2, experiments/m1.yaml) on the voxel world M1-3D (envs/maps/m1-3d.txt): the
# same net (Flatten -> 128 -> 128 -> 6) on the flattened voxel grid, six moves, the sparse +1/-1/0 reward.
name: m1-3d-paper
seed: 0
env: {id: GridNav3D-M1-v0, kwargs: {on_collision: terminate}}
algo: dqn
dqn: {learning_rate: 0.01, gamma: 0.95, buffer_size: 20000, batch_size: 32, train_freq: 1, gradient_steps: 1,
      learning_starts: 32, target_update_interval: 200, max_grad_norm: null, loss: mse}
policy: {net_arch: [128, 128], activation: relu}
exploration: {schedule: exponential, initial: 0.9, final: 0.01, decay: 0.99}
budget: {episodes: 1000, timesteps: 200000}
convergence: {window: 20}
early_stop: false
