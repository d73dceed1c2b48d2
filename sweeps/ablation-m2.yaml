# What each learning aid contributes on M2: the paper's literal setting, each aid alone, and the
# combinations, over 10 seeds, with one budget for all rows: 200 episodes or 20,000 steps, a 200-step time limit,
# stopping at convergence. "tuned learner" = learning rate 0.001 and a soft target update (tau 0.02 every step).
name: ablation-m2
base: ../experiments/m2.yaml
mode: zip
set:
  budget.episodes: 200
  budget.timesteps: 20000
  early_stop: true
  env.kwargs.max_episode_steps: 200
labels: ["literal (paper)", "masking", "shaping", "tuned learner", "masking + shaping", "masking + tuned", "shaping + tuned", "masking + shaping + tuned (m2-best)"]
params:
  #                           literal  mask   shape  tuned  m+s    m+t    s+t    m+s+t
  aids.action_masking:        [false,  true,  false, false, true,  true,  false, true]
  aids.mask_target:           [false,  true,  false, false, true,  true,  false, true]
  aids.shaping:               [false,  false, true,  false, true,  false, true,  true]
  dqn.learning_rate:          [0.01,   0.01,  0.01,  0.001, 0.01,  0.001, 0.001, 0.001]
  dqn.target_update_interval: [200,    200,   200,   1,     200,   1,     1,     1]
  dqn.tau:                    [1.0,    1.0,   1.0,   0.02,  1.0,   0.02,  0.02,  0.02]
seeds: 10
