# The simplest setting found that makes the paper's DQN converge fast and reliably on M1 (the learning aids; measured in
# results/ablation.md). Everything not named here is the paper's (experiments/m1.yaml): network, memory, batch,
# discount, MSE loss, exploration factor 0.9 decayed per episode, sparse +1/-1/0 reward as reported.
name: m1-best
seed: 0
env:
  id: GridNav-M1-v0
  kwargs:
    on_collision: terminate
    max_episode_steps: 200   # with masking no episode ends on a wall; 200 steps bound the wandering ones
    turn_penalty: 0.05       # fewest turns among shortest paths (the paper's energy claim); on M1 every route
    observe_heading: true    # needs >= 2 turns, so the penalty never favours a longer path; heading keeps it Markov
algo: dqn
dqn:
  learning_rate: 0.001       # 0.01 (Table 2) oscillates: the greedy path keeps breaking once found
  gamma: 0.95
  buffer_size: 20000
  batch_size: 32
  train_freq: 1
  gradient_steps: 1
  learning_starts: 32
  target_update_interval: 1  # soft target update every step (Polyak, tau below) instead of a copy every C steps
  tau: 0.02
  max_grad_norm: null
  loss: mse
policy: {net_arch: [128, 128], activation: relu}
exploration: {schedule: exponential, initial: 0.9, final: 0.01, decay: 0.99}
aids:
  action_masking: true       # the robot senses nearby obstacles (section 3): never explore into a wall
  mask_target: true          # the TD target's max over the moves that exist
  shaping: true              # potential-based, from the Manhattan distance to the known target (Ng et al. 1999)
budget: {episodes: 200, timesteps: 200000}
convergence: {window: 20}
early_stop: false
