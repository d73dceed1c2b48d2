# Generalisation runs: our best variant of the paper's learner (experiments/m2-best.yaml: masks,
# masked target, shaping, soft target) trained on a fresh random map at every reset and judged on held-out maps.
# The robot sees its 5x5 egocentric window and the goal's offset (env.kwargs.view), so one network reads maps of
# any size (this file: 11x11 maps; its -9x9 twin: 9x9).
name: generalise-best-11x11
env:
  id: GridNav-v0
  kwargs: {map: "random:11x11:0.25", view: {radius: 2}, on_collision: terminate, max_episode_steps: 200}
algo: dqn
dqn: {learning_rate: 0.001, gamma: 0.95, buffer_size: 20000, batch_size: 32, train_freq: 1, gradient_steps: 1,
      learning_starts: 32, target_update_interval: 1, tau: 0.02, max_grad_norm: null, loss: mse}
policy: {net_arch: [128, 128], activation: relu}
exploration: {schedule: exponential, initial: 0.9, final: 0.01, decay: 0.99}
aids: {action_masking: true, mask_target: true, shaping: true}
budget: {episodes: null, timesteps: 15000}
evaluation:   # never trained on: M1, M2 and 20 random maps of seeds no training draw uses (10 of each size)
  maps: [m1, m2, "random:9x9:0.25:100000-100009", "random:11x11:0.25:100000-100009"]
  episodes: 1
