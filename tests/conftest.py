"""Shared test set-up: the toy envs are registered under names the CLI can use."""

import envs  # noqa: F401  - sets the CPU XLA flag before jax starts
from envs.registry import register

register("toy_counting", "toy_envs", "CountingEnv")
register("toy_point_goal", "toy_envs", "PointGoalEnv")
register("toy_nan", "toy_envs", "CountingEnv", nan_at=4)
