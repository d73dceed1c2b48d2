"""Imported by rl-baselines3-zoo's ``rl_zoo3.import_envs`` as its ``custom_envs`` when `harness.zoo.hook`'s
folder is on ``PYTHONPATH``: registers the GridNav environments."""

import envs  # noqa: F401 - registers GridNav-M1-v0, GridNav-M2-v0 ...
