# Moving obstacles and unseen maps: the learners of the state-of-the-art comparison (sweeps/sota-m2.yaml) on M2 with two moving
# obstacles (GridNav-Dynamic-M2-v0: the patrols of envs/maps/m2-dynamic.txt), every learner under the budget of
# 15,000 environment steps, 10 seeds. Tabular Q-learning applies: the patrols repeat every episode, so its state
# (the robot's cell x the movers' phase, info["phase"]) holds them. A2C and masked Q-learning of the state-of-the-art comparison are left
# out to keep `make dynamic` near an hour on 2 cores.
# `make dynamic` runs it; `harness analyze dynamic` reads the runs and writes results/dynamic.md.
name: dynamic-m2
mode: configs
configs:
  - ../experiments/m2.yaml                       # the paper's literal setting (Table 2)
  - ../experiments/m2-best.yaml                  # our best variant of the paper's learner
  - ../experiments/sota/m2-dqn-sb3.yaml          # SB3 DQN, its defaults
  - ../experiments/sota/m2-qrdqn.yaml
  - ../experiments/sota/m2-ppo.yaml
  - ../experiments/sota/m2-maskable-ppo.yaml
  - ../experiments/m2-qlearning.yaml             # the paper's comparator
seeds: 10
set:
  env.id: GridNav-Dynamic-M2-v0
  budget.episodes: null
  budget.timesteps: 15000
  early_stop: false
