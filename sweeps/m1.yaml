# The paper's Table 3 (trend analysis on M1): five (learning rate, discount, exploration) rows, zipped.
# `paper` is what the paper reports for each row ("No convergence" as null), printed beside our medians.
name: sweep-m1
base: ../experiments/m1.yaml
mode: zip
engine: batched  # many runs per worker process (the batched engine; results/engines.md: the same runs as --engine sb3)
params:
  dqn.learning_rate:   [0.4, 0.3, 0.2, 0.1, 0.01]
  dqn.gamma:           [0.4, 0.5, 0.6, 0.7, 0.8]
  exploration.initial: [0.5, 0.6, 0.7, 0.8, 0.85]
seeds: 5
paper:
  - {convergence_episode: 640, max_steps: 108, min_steps: 18}
  - {convergence_episode: 590, max_steps: 138, min_steps: 17}
  - {convergence_episode: null, max_steps: 315, min_steps: 16}
  - {convergence_episode: null, max_steps: 305, min_steps: 18}
  - {convergence_episode: null, max_steps: 510, min_steps: 15}
