# The paper's section 4.4 comparison on M2: proposed DQN, classic DQN (SB3 defaults) and tabular Q-learning,
# over the same seeds, beside the planner's optimum. `paper` holds the paper's claims for the first two.
name: compare-m2
mode: configs
configs:
  - ../experiments/m2.yaml
  - ../experiments/m2-dqn-classic.yaml
  - ../experiments/m2-qlearning.yaml
seeds: 5
paper:
  - {convergence_episode: 690, turns: 6}
  - {convergence_episode: 650, turns: 7}
  - null
