# Robustness of experiments/m2-best.yaml: procedural maps (envs.random_map, obstacle density 0.25)
# of 9x9 to 21x21, ten maps per size (map seed k), one training seed each; up to 300 episodes, stopping at
# convergence. Grid mode over one key: one cell per map.
name: robust
base: ../experiments/m2-best.yaml
mode: grid
set:
  env.id: GridNav-v0
  budget.episodes: 300
  early_stop: true
params:
  env.kwargs.map:
    - random:9x9:0.25:0
    - random:9x9:0.25:1
    - random:9x9:0.25:2
    - random:9x9:0.25:3
    - random:9x9:0.25:4
    - random:9x9:0.25:5
    - random:9x9:0.25:6
    - random:9x9:0.25:7
    - random:9x9:0.25:8
    - random:9x9:0.25:9
    - random:13x13:0.25:0
    - random:13x13:0.25:1
    - random:13x13:0.25:2
    - random:13x13:0.25:3
    - random:13x13:0.25:4
    - random:13x13:0.25:5
    - random:13x13:0.25:6
    - random:13x13:0.25:7
    - random:13x13:0.25:8
    - random:13x13:0.25:9
    - random:17x17:0.25:0
    - random:17x17:0.25:1
    - random:17x17:0.25:2
    - random:17x17:0.25:3
    - random:17x17:0.25:4
    - random:17x17:0.25:5
    - random:17x17:0.25:6
    - random:17x17:0.25:7
    - random:17x17:0.25:8
    - random:17x17:0.25:9
    - random:21x21:0.25:0
    - random:21x21:0.25:1
    - random:21x21:0.25:2
    - random:21x21:0.25:3
    - random:21x21:0.25:4
    - random:21x21:0.25:5
    - random:21x21:0.25:6
    - random:21x21:0.25:7
    - random:21x21:0.25:8
    - random:21x21:0.25:9
seeds: 1
