# Tabular Q-learning (the paper's Eq. 1) on M1 with action masking: exploration and the greedy choice take only
# moves into free cells (the robot senses nearby obstacles, section 3).
name: m1-qlearning-masked
env: {id: GridNav-M1-v0, kwargs: {on_collision: terminate}}
algo: qlearning
qlearning: {alpha: 0.1, gamma: 0.95, initial_q: 0.0}
exploration: {schedule: exponential, initial: 0.9, final: 0.01, decay: 0.99}
aids: {action_masking: true}
budget: {episodes: null, timesteps: 15000}
