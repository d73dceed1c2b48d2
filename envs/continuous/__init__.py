"""The continuous-action world on the grid maps: a disc robot with unicycle or holonomic kinematics
(`envs.continuous.env`), the exact shortest path for the disc (`envs.continuous.optimum`) and an RRT* planner
(`envs.continuous.rrt_star`)."""

from envs.continuous.env import ContinuousNavEnv

__all__ = ["ContinuousNavEnv"]
