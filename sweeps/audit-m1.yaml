# The reproduction audit on M1, stage 1: one unstated choice at a time, starting from the literal setting (Table 2, as
# experiments/m1.yaml reads it), 10 seeds, the paper's 1000-episode budget. The paper reports convergence at
# episode 640 for this setting. `make audit` runs it; `harness analyze audit` reads every run's episodes.csv and
# writes results/audit.md with every convergence definition per cell.
name: audit-m1
base: ../experiments/m1.yaml
mode: cells
engine: batched  # many runs per worker process (the batched engine; results/engines.md: the same runs as --engine sb3)
seeds: 10
cells:
  - {}                                                       # the literal setting
  - {dqn.target_update_interval: 50}                         # C: not stated ("every C steps")
  - {dqn.target_update_interval: 1000}
  - {exploration.decay_per: step, exploration.decay: 0.995}  # "bring it down ... by decaying" inside the step loop
  - {exploration.decay_per: step, exploration.decay: 0.9995}
  - {exploration.decay: 0.995}                               # per episode, slower
  - {exploration.final: 0.1}                                 # the minimum: not stated
  - {dqn.learning_starts: 1000}                              # not stated
  - {dqn.train_freq_unit: episode}                           # one replay per episode (Keras-era scripts)
  - {env.max_episode_steps: 100}                             # "maximum number of steps": not stated
  - {env.kwargs.on_collision: stay, env.max_episode_steps: 100}  # the paper says collision resets; the alternative
  - {env.kwargs.encoding: binary}                            # free 1 / obstacle 0 / agent 0.5
  - {env.kwargs.encoding: onehot}                            # obstacle, goal, agent planes
  - {policy.init: glorot_uniform}                            # Keras' Dense default (Table 1 is Keras output)
  - {dqn.adam_eps: 1.0e-7}                                   # Keras' Adam epsilon
  - {dqn.loss: huber}                                        # SB3's loss instead of the paper's MSE
