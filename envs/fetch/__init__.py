"""Gymnasium-Robotics ``Fetch*-v4`` tasks as MJX goal envs (see `envs.fetch.env` and docs/ENV_FETCH.md)."""

from envs.fetch.env import FetchEnv, make_fetch, mat2euler
from envs.fetch.model import TASKS

__all__ = ["FetchEnv", "make_fetch", "mat2euler", "TASKS"]
