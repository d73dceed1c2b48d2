# The paper's tabular comparator, Q-learning by Eq. 1 on the robot's voxel, on M1-3D (envs/maps/m1-3d.txt).
name: m1-3d-qlearning
seed: 0
env: {id: GridNav3D-M1-v0, kwargs: {on_collision: terminate}}
algo: qlearning
qlearning: {alpha: 0.1, gamma: 0.95, initial_q: 0.0}
exploration: {schedule: exponential, initial: 0.9, final: 0.01, decay: 0.99}
budget: {episodes: 1000, timesteps: 200000}
convergence: {window: 20}
