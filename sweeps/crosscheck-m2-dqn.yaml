# The cross-check: cross-check on M2: the harness's DQN at the paper's final setting (Table 2) on the seeds its
# independent reference (tests/reference/dqn.py) runs too; `make crosscheck` compares the two
# (results/crosscheck.md). Fewer seeds than Q-learning's 30: a DQN run costs 100-500 s here, not 3.
name: crosscheck-m2-dqn
mode: configs
configs:
  - ../experiments/m2.yaml
seeds: 10
