# The state-of-the-art comparison: every learner of sweeps/sota-m2.yaml that has knobs, tuned by one equal search each
# (sweeps/tune-sota/, `make tune-sota`: 4 keys, 16 trials x 2 seeds on M2, seeds 100-101), under the comparison's
# budget of 15,000 environment steps and its 10 seeds.
# `make sota` runs it; `harness analyze sota` reads it beside runs/sota-m2 (learners named "<learner> (tuned)").
name: sota-tuned-m2
mode: configs
configs:
  - ../experiments/sota/tuned/m2-paper.yaml            # the paper's DQN over its own knobs
  - ../experiments/sota/tuned/m2-dqn-sb3.yaml
  - ../experiments/sota/tuned/m2-qrdqn.yaml
  - ../experiments/sota/tuned/m2-ppo.yaml
  - ../experiments/sota/tuned/m2-maskable-ppo.yaml
  - ../experiments/sota/tuned/m2-a2c.yaml
  - ../experiments/sota/tuned/m2-qlearning.yaml
  - ../experiments/sota/tuned/m2-qlearning-masked.yaml
seeds: 10
set:
  budget.episodes: null
  budget.timesteps: 15000
  early_stop: false
