# Written by results/tuned_configs.py from `harness tune sweeps/tune-sota/m2-paper.yaml --trials 16 --workers 2`
# (16 complete): trial #3, median score 15470 over its 2 seeds (the convergence step; a run that never converged
# scores between one and two budgets of 15,000 steps, the more the less often its greedy policy reached the goal).
# Tuned on M2. The comparison (sweeps/sota-tuned-m*.yaml) runs it on seeds 0-9, the search ran on seeds 100-101.
name: m2-paper-tuned
seed: 0
env:
  id: GridNav-M2-v0
  kwargs:
    on_collision: terminate
algo: dqn
dqn:
  learning_rate: 0.02017007149828414
  gamma: 0.9764152781293935
  buffer_size: 20000
  batch_size: 32
  train_freq: 1
  gradient_steps: 1
  learning_starts: 32
  target_update_interval: 100
  max_grad_norm: null
  loss: mse
policy:
  net_arch:
  - 128
  - 128
  activation: relu
exploration:
  schedule: exponential
  initial: 0.30928279319489865
  final: 0.01
  decay: 0.99
budget:
  episodes: null
  timesteps: 15000
convergence:
  window: 20
early_stop: false
