# The paper's Table 3 (M1) read with its "learning rate" as the tabular learner's alpha: the same five
# (learning rate, discount, exploration) rows, zipped, under the paper's comparator, tabular Q-learning by Eq. 1
# (experiments/m1-qlearning.yaml, ties broken at random). `make audit-tables-qlearning` runs it; the audit
# report judges every definition row by row.
name: tables-m1-qlearning
base: ../experiments/m1-qlearning.yaml
mode: zip
params:
  qlearning.alpha:     [0.4, 0.3, 0.2, 0.1, 0.01]
  qlearning.gamma:     [0.4, 0.5, 0.6, 0.7, 0.8]
  exploration.initial: [0.5, 0.6, 0.7, 0.8, 0.85]
seeds: 10
paper:
  - {convergence_episode: 640, max_steps: 108, min_steps: 18}
  - {convergence_episode: 590, max_steps: 138, min_steps: 17}
  - {convergence_episode: null, max_steps: 315, min_steps: 16}
  - {convergence_episode: null, max_steps: 305, min_steps: 18}
  - {convergence_episode: null, max_steps: 510, min_steps: 15}
