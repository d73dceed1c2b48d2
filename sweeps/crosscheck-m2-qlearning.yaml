# The cross-check: cross-check on M2: the harness's tabular Q-learning on the seeds its independent reference
# (tests/reference/qlearning.py) runs too; `make crosscheck` compares the two (results/crosscheck.md).
name: crosscheck-m2-qlearning
mode: configs
configs:
  - ../experiments/m2-qlearning.yaml
seeds: 30
