# The state-of-the-art comparison: the paper's learner against SB3 and sb3-contrib baselines on M1, every learner under one budget of
# 15,000 environment steps (about two thirds of the 22,225 steps the literal setting takes for the paper's 1000
# episodes on M1), 10 seeds.
# `make sota` runs it; `harness analyze sota` reads the runs and writes results/sota.md and results/sota-m1.png.
name: sota-m1
mode: configs
configs:
  - ../experiments/m1.yaml                       # the paper's literal setting (Table 2)
  - ../experiments/m1-best.yaml                  # our best variant of the paper's learner
  - ../experiments/sota/m1-dqn-sb3.yaml          # SB3 DQN, its defaults
  - ../experiments/sota/m1-qrdqn.yaml
  - ../experiments/sota/m1-ppo.yaml
  - ../experiments/sota/m1-maskable-ppo.yaml
  - ../experiments/sota/m1-a2c.yaml
  - ../experiments/m1-qlearning.yaml             # the paper's comparator
  - ../experiments/sota/m1-qlearning-masked.yaml
seeds: 10
set:
  budget.episodes: null
  budget.timesteps: 15000
  early_stop: false
