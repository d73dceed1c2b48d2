# The state-of-the-art comparison: the paper's learner against SB3 and sb3-contrib baselines on M2, every learner under one budget of
# 15,000 environment steps (about two thirds of the 22,225 steps the literal setting takes for the paper's 1000
# episodes on M1), 10 seeds.
# `make sota` runs it; `harness analyze sota` reads the runs and writes results/sota.md and results/sota-m2.png.
name: sota-m2
mode: configs
configs:
  - ../experiments/m2.yaml                       # the paper's literal setting (Table 2)
  - ../experiments/m2-best.yaml                  # our best variant of the paper's learner
  - ../experiments/sota/m2-dqn-sb3.yaml          # SB3 DQN, its defaults
  - ../experiments/sota/m2-qrdqn.yaml
  - ../experiments/sota/m2-ppo.yaml
  - ../experiments/sota/m2-maskable-ppo.yaml
  - ../experiments/sota/m2-a2c.yaml
  - ../experiments/m2-qlearning.yaml             # the paper's comparator
  - ../experiments/sota/m2-qlearning-masked.yaml
seeds: 10
set:
  budget.episodes: null
  budget.timesteps: 15000
  early_stop: false
