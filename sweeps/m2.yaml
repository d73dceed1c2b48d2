# The paper's Table 4 (trend analysis on M2): five (learning rate, discount, exploration) rows, zipped.
# The paper prints the columns as discount, convergence, exploration, learning rate, max and min steps.
name: sweep-m2
base: ../experiments/m2.yaml
mode: zip
engine: batched  # many runs per worker process (the batched engine; results/engines.md: the same runs as --engine sb3)
params:
  dqn.learning_rate:   [0.02, 0.12, 0.22, 0.32, 0.42]
  dqn.gamma:           [0.6, 0.7, 0.8, 0.85, 0.9]
  exploration.initial: [0.62, 0.72, 0.81, 0.87, 0.91]
seeds: 5
paper:
  - {convergence_episode: null, max_steps: 640, min_steps: 21}
  - {convergence_episode: null, max_steps: 710, min_steps: 20}
  - {convergence_episode: 690, max_steps: 780, min_steps: 18}
  - {convergence_episode: 670, max_steps: 620, min_steps: 19}
  - {convergence_episode: 640, max_steps: 320, min_steps: 22}
