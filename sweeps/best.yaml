# The the learning aids goal, measured on the shipped -best configs at their own settings (200 episodes, no early stop),
# over 10 seeds: convergence, the final greedy path against the planner's optimum, wall time.
name: best
mode: configs
configs:
  - ../experiments/m1-best.yaml
  - ../experiments/m2-best.yaml
seeds: 10
