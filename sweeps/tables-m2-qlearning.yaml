# The paper's Table 4 (M2) read with its "learning rate" as the tabular learner's alpha: the same five
# (learning rate, discount, exploration) rows, zipped, under the paper's comparator, tabular Q-learning by Eq. 1
# (experiments/m2-qlearning.yaml, ties broken at random). `make audit-tables-qlearning` runs it; the audit
# report judges every definition row by row.
name: tables-m2-qlearning
base: ../experiments/m2-qlearning.yaml
mode: zip
params:
  qlearning.alpha:     [0.02, 0.12, 0.22, 0.32, 0.42]
  qlearning.gamma:     [0.6, 0.7, 0.8, 0.85, 0.9]
  exploration.initial: [0.62, 0.72, 0.81, 0.87, 0.91]
seeds: 10
paper:
  - {convergence_episode: null, max_steps: 640, min_steps: 21}
  - {convergence_episode: null, max_steps: 710, min_steps: 20}
  - {convergence_episode: 690, max_steps: 780, min_steps: 18}
  - {convergence_episode: 670, max_steps: 620, min_steps: 19}
  - {convergence_episode: 640, max_steps: 320, min_steps: 22}
