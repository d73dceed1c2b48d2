# The voxel world M2-3D (envs/maps/m2-3d.txt) with its two movers (the patrol lines of the map file): the
# paper's DQN (literal and best variant), tabular Q-learning, PPO and MaskablePPO, 10 seeds under one budget of
# 15,000 environment steps. `make world3d` runs it; `harness analyze dynamic` writes results/world3d.md.
name: world3d-m2-dynamic
mode: configs
configs:
  - ../experiments/world3d/m2-3d-paper.yaml          # the paper's literal setting (Table 2)
  - ../experiments/world3d/m2-3d-best.yaml           # our best variant of the paper's learner
  - ../experiments/world3d/m2-3d-qlearning.yaml      # the paper's comparator
  - ../experiments/world3d/m2-3d-ppo.yaml
  - ../experiments/world3d/m2-3d-maskable-ppo.yaml
seeds: 10
set:
  env.kwargs.n_movers: 2
  budget.episodes: null
  budget.timesteps: 15000
  early_stop: false
