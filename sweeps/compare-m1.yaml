# The paper's section 4.4 comparison on M1: proposed DQN, classic DQN (SB3 defaults) and tabular Q-learning,
# over the same seeds, beside the planner's optimum. `paper` holds the paper's claims for the first two.
name: compare-m1
mode: configs
configs:
  - ../experiments/m1.yaml
  - ../experiments/m1-dqn-classic.yaml
  - ../experiments/m1-qlearning.yaml
seeds: 5
paper:
  - {convergence_episode: 640, turns: 2}
  - {convergence_episode: 300, turns: 7}
  - null
