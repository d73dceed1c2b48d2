# The cross-check: cross-check on M1: the harness's tabular Q-learning on the seeds its independent reference
# (tests/reference/qlearning.py) runs too; `make crosscheck` compares the two (results/crosscheck.md).
name: crosscheck-m1-qlearning
mode: configs
configs:
  - ../experiments/m1-qlearning.yaml
seeds: 30
