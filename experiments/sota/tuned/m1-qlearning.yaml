# Written by results/tuned_configs.py from `harness tune sweeps/tune-sota/m2-qlearning.yaml --trials 16 --workers
# 2` (13 complete, 3 pruned): trial #1, median score 2555 over its 2 seeds (the convergence step; a run that never
# converged scores between one and two budgets of 15,000 steps, the more the less often its greedy policy reached
# the goal). The values tuned on M2, run on M1 (not tuned on M1). The comparison (sweeps/sota-tuned-m*.yaml) runs
# it on seeds 0-9, the search ran on seeds 100-101.
name: m1-qlearning-tuned
seed: 0
env:
  id: GridNav-M1-v0
  kwargs:
    on_collision: terminate
algo: qlearning
qlearning:
  alpha: 0.8839874534247039
  gamma: 0.87207104822021
  initial_q: 0.9772041531366338
exploration:
  schedule: exponential
  initial: 0.9
  final: 0.01
  decay: 0.91034937597073
budget:
  episodes: null
  timesteps: 15000
convergence:
  window: 20
