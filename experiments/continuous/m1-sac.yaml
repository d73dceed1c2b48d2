# SAC (SB3) on the continuous-action M1: a disc robot of radius 0.25 with unicycle kinematics and lidar,
# the paper's sparse +1/-1/0 reward with potential shaping on the straight-line distance to the goal
# (envs.wrappers.PotentialShaping; the reported reward stays the paper's). SAC's library defaults otherwise.
name: m1-sac
seed: 0
env:
  id: GridNav-Continuous-M1-v0
  kwargs: {kinematics: unicycle, observation: lidar, radius: 0.25, on_collision: terminate, max_episode_steps: 300}
algo: sac
sac: {learning_starts: 500, buffer_size: 100000}
policy: {net_arch: [256, 256], activation: relu}
aids: {shaping: true}
budget: {episodes: null, timesteps: 30000}
