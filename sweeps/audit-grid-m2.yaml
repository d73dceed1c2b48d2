# The reproduction audit on M2, stage 2: the two unstated choices that moved convergence most in stage 1 on M1
# (results/audit.md: collision keeps the robot in place with a 100-step episode limit; learning starts after 1000
# steps), together, on both maps. On M2 the first moved convergence most too; the next ones there (per-step decay
# 0.9995, the binary encoding, one replay per episode) only lowered it. Each alone is a cell of
# sweeps/audit-m2.yaml, so this 2x2 grid needs only the combination; `harness analyze audit` pools both stages for the
# verdict on the paper's 690.
name: audit-grid-m2
base: ../experiments/m2.yaml
mode: cells
engine: batched  # many runs per worker process (the batched engine; results/engines.md: the same runs as --engine sb3)
seeds: 10
cells:
  - {env.kwargs.on_collision: stay, env.max_episode_steps: 100, dqn.learning_starts: 1000}
