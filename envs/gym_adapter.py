"""Describes an ordinary Gymnasium env to the trainer, for the host-env path (`tqc_jax.training.host_loop`).

The simulator runs on the host (any Gymnasium env, e.g. gymnasium-robotics `FetchReach-v4` or
`HalfCheetah-v5`); `GymSpec` only carries what the device side needs: the observation layout (for the
replay buffer and the networks), the action size, and for goal envs a pure JAX `compute_reward` so
HER can relabel on the device. `reset` returns zeros of the right shapes (used for shape inference
only); `step` is never called.
"""

from __future__ import annotations

from typing import Callable, Optional

import jax.numpy as jnp
import numpy as np

from envs.core import GOAL_KEYS, GoalEnv, make_state
from tqc_platform.errors import InputValueError


class GymSpec(GoalEnv):
    def __init__(self, name: str, observation_space, action_space, episode_length: int,
                 compute_reward: Optional[Callable] = None, compute_success: Optional[Callable] = None):
        import gymnasium as gym

        if not isinstance(action_space, gym.spaces.Box) or len(action_space.shape) != 1:
            raise InputValueError(f"{name}: the host-env path needs a 1-D Box action space, got {action_space}")
        if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
            raise InputValueError(f"{name}: the action space must be bounded to rescale [-1, 1] actions, got {action_space}")
        self.name = name
        self.episode_length = int(episode_length)
        self.action_low = np.asarray(action_space.low, np.float32)
        self.action_high = np.asarray(action_space.high, np.float32)
        self._action_size = int(action_space.shape[0])
        if isinstance(observation_space, gym.spaces.Dict):
            missing = [k for k in GOAL_KEYS if k not in observation_space.spaces]
            if missing:
                raise InputValueError(f"{name}: a dict observation needs keys {GOAL_KEYS}; missing {missing}")
            self._obs_shapes = {k: tuple(observation_space[k].shape) for k in GOAL_KEYS}
            self._goal = True
        elif isinstance(observation_space, gym.spaces.Box):
            self._obs_shapes = tuple(observation_space.shape)
            self._goal = False
        else:
            raise InputValueError(f"{name}: unsupported observation space {observation_space}")
        self._compute_reward = compute_reward
        self._compute_success = compute_success
        if self._goal and compute_reward is None:
            raise InputValueError(
                f"{name}: a goal env needs a pure JAX compute_reward(achieved_goal, desired_goal) for HER "
                "(known for Fetch*-v4 and PointMaze_*-v3; pass one, or disable HER with --her.strategy none)"
            )

    @property
    def is_goal_env(self) -> bool:
        return self._goal

    @property
    def action_size(self) -> int:
        return self._action_size

    def reset(self, key):
        if self._goal:
            obs = {k: jnp.zeros(s, jnp.float32) for k, s in self._obs_shapes.items()}
            return make_state(None, obs, info={"is_success": jnp.zeros((), jnp.float32)})
        return make_state(None, jnp.zeros(self._obs_shapes, jnp.float32))

    def step(self, state, action):
        raise NotImplementedError("GymSpec describes a host env; it is stepped by tqc_jax.training.host_loop, not on the device")

    def compute_reward(self, achieved_goal, desired_goal):
        return self._compute_reward(achieved_goal, desired_goal)

    def compute_success(self, achieved_goal, desired_goal):
        if self._compute_success is None:
            raise NotImplementedError
        return self._compute_success(achieved_goal, desired_goal)

    def to_env_action(self, action: np.ndarray) -> np.ndarray:
        """[-1, 1] -> the Box bounds."""
        a = np.clip(np.asarray(action, np.float32), -1.0, 1.0)
        return self.action_low + (a + 1.0) * 0.5 * (self.action_high - self.action_low)


# Gymnasium id prefix -> our env whose pure compute_reward is identical (same thresholds and reward types).
_KNOWN_GOAL_REWARDS = {f"Fetch{t}{d}-v4": f"Fetch{t}{d}" for t in ("Reach", "Push", "Slide", "PickAndPlace") for d in ("", "Dense")}
_KNOWN_GOAL_REWARDS.update({f"PointMaze_{m}{d}-v3": f"PointMaze_{m}{d}" for m in ("UMaze", "Open", "Medium", "Large") for d in ("", "Dense")})


def known_goal_reward(gym_id: str):
    """(compute_reward, compute_success) of our env that matches `gym_id`, or (None, None)."""
    name = _KNOWN_GOAL_REWARDS.get(gym_id)
    if name is None:
        return None, None
    from envs.registry import make

    env = make(name)
    return env.compute_reward, env.compute_success
