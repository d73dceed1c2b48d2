# Moving obstacles and unseen maps: unseen maps. Three learners (the paper's best variant, PPO, MaskablePPO) train on a distribution of
# maps (env.kwargs.map random:HxW:0.25, a fresh solvable map at every reset from the run's seed) of 9x9 or of
# 11x11, with the 5x5 egocentric window, 15,000 environment steps, 10 seeds; each final policy is then judged on
# M1, M2 and 20 held-out random maps (the configs' evaluation: section). `make dynamic` runs it.
name: dynamic-generalise
mode: configs
configs:
  - ../experiments/dynamic/generalise-best-9x9.yaml
  - ../experiments/dynamic/generalise-best-11x11.yaml
  - ../experiments/dynamic/generalise-ppo-9x9.yaml
  - ../experiments/dynamic/generalise-ppo-11x11.yaml
  - ../experiments/dynamic/generalise-maskable-ppo-9x9.yaml
  - ../experiments/dynamic/generalise-maskable-ppo-11x11.yaml
seeds: 10
