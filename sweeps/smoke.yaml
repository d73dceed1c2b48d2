# A tiny sweep for CI (`make smoke`): 2 cells x 2 seeds; the Makefile shrinks the budget with --set.
name: smoke
base: ../experiments/m1.yaml
mode: zip
params:
  dqn.learning_rate: [0.01, 0.001]
seeds: 2
