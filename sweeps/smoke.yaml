# A tiny sweep for CI (`make smoke`): 2 cells x 2 seeds on M2, the Makefile shrinks the budget with --set.
# The cells differ in learning rate: Table 2's 0.01 against experiments/m2-best.yaml's 0.001.
name: smoke
base: ../experiments/m2-best.yaml
mode: zip
params:
  dqn.learning_rate: [0.01, 0.001]
seeds: 2
