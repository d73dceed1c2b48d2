# The paper's final setting (Table 2) on map M1. Keys: see README "Experiment config".
name: m1-paper
seed: 0
env: {id: GridNav-M1-v0, kwargs: {on_collision: terminate}}
algo: dqn
dqn:
  learning_rate: 0.01     # Table 2
  gamma: 0.95             # Table 2, "discount factor"
  buffer_size: 20000      # Table 2, "memory"
  batch_size: 32          # Table 2
  train_freq: 1           # Algorithm 1: one minibatch update per environment step
  gradient_steps: 1
  learning_starts: 32     # train as soon as the memory holds one batch (not stated in the paper)
  target_update_interval: 200  # "every C steps"; C is not stated in the paper
  max_grad_norm: null     # the paper clips no gradients (SB3 clips at 10 by default)
  loss: mse               # section 3.7: "mean square error"
policy: {net_arch: [128, 128], activation: relu}   # Fig. 3 / Table 1
exploration:
  schedule: exponential   # Algorithm 1: "bring it down to minimum by decaying", once per episode
  initial: 0.9            # Table 2, "exploration factor"
  final: 0.01             # the minimum; not stated in the paper
  decay: 0.99             # per episode; not stated in the paper
budget: {episodes: 1000, timesteps: 200000}
convergence: {window: 20}
early_stop: false
