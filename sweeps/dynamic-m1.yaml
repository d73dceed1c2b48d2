# Moving obstacles and unseen maps: the learners of the state-of-the-art comparison (sweeps/sota-m1.yaml) on M1 with two moving
# obstacles (GridNav-Dynamic-M1-v0: the patrols of envs/maps/m1-dynamic.txt), every learner under the budget of
# 15,000 environment steps, 10 seeds. Tabular Q-learning applies: the patrols repeat every episode, so its state
# (the robot's cell x the movers' phase, info["phase"]) holds them. A2C and masked Q-learning of the state-of-the-art comparison are left
# out to keep `make dynamic` near an hour on 2 cores.
# `make dynamic` runs it; `harness analyze dynamic` reads the runs and writes results/dynamic.md.
name: dynamic-m1
mode: configs
configs:
  - ../experiments/m1.yaml                       # the paper's literal setting (Table 2)
  - ../experiments/m1-best.yaml                  # our best variant of the paper's learner
  - ../experiments/sota/m1-dqn-sb3.yaml          # SB3 DQN, its defaults
  - ../experiments/sota/m1-qrdqn.yaml
  - ../experiments/sota/m1-ppo.yaml
  - ../experiments/sota/m1-maskable-ppo.yaml
  - ../experiments/m1-qlearning.yaml             # the paper's comparator
seeds: 10
set:
  env.id: GridNav-Dynamic-M1-v0
  budget.episodes: null
  budget.timesteps: 15000
  early_stop: false
