"""The environment interface every task in `envs` implements.

A raw env is a single, un-batched, never-auto-resetting MDP with pure functions:

* ``reset(key) -> State`` and ``step(state, action) -> State`` (actions in [-1, 1]^action_size),
* ``action_size``, ``observation_size`` (an int, or a dict of ints for goal envs), ``episode_length``
  (the time limit the original task uses; applied by `envs.wrappers.TimeLimit`, not by the raw env).

`State.terminated` is the MDP's own termination (a fall, reaching a goal in a non-continuing task).
`State.truncated` is always 0 in a raw env; the time-limit wrapper sets it. The two are never mixed:
the learner bootstraps through truncation, never through termination.

Goal-conditioned envs (`GoalEnv`) return ``obs`` as a dict with ``observation``, ``achieved_goal`` and
``desired_goal``, report ``info["is_success"]`` (1.0/0.0) every step and expose a pure, vmappable
``compute_reward(achieved_goal, desired_goal)`` so HER can recompute rewards for relabeled goals.
"""

from __future__ import annotations

import abc
from typing import Any, Dict, Mapping, Union

import jax
import jax.numpy as jnp
from flax import struct

Obs = Union[jax.Array, Dict[str, jax.Array]]
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


@struct.dataclass
class State:
    """One env's state. All leaves are arrays, so `State` is a pytree that can be vmapped and scanned."""

    data: Any
    obs: Obs
    reward: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    info: Dict[str, Any] = struct.field(default_factory=dict)


def make_state(data: Any, obs: Obs, reward=0.0, terminated=0.0, info: Mapping[str, Any] | None = None) -> State:
    """Builds a raw-env State with float32 reward/flags and truncated = 0."""
    return State(
        data=data,
        obs=obs,
        reward=jnp.asarray(reward, jnp.float32),
        terminated=jnp.asarray(terminated, jnp.float32),
        truncated=jnp.zeros((), jnp.float32),
        info=dict(info or {}),
    )


class Env(abc.ABC):
    """Base class of raw envs. Subclasses set `name`, `episode_length` and implement the methods."""

    name: str = "env"
    episode_length: int = 1000

    @abc.abstractmethod
    def reset(self, key: jax.Array) -> State: ...

    @abc.abstractmethod
    def step(self, state: State, action: jax.Array) -> State: ...

    @property
    @abc.abstractmethod
    def action_size(self) -> int: ...

    @property
    def observation_size(self) -> Union[int, Dict[str, int]]:
        obs = jax.eval_shape(self.reset, jax.random.PRNGKey(0)).obs
        return jax.tree_util.tree_map(lambda x: int(x.shape[-1]) if x.ndim else 1, obs)

    @property
    def is_goal_env(self) -> bool:
        return False

    @property
    def unwrapped(self) -> "Env":
        return self

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, episode_length={self.episode_length})"


class GoalEnv(Env):
    """A goal-conditioned env: dict observations, `is_success` in info, and a pure reward rule."""

    @property
    def is_goal_env(self) -> bool:
        return True

    @abc.abstractmethod
    def compute_reward(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        """Reward for reaching `achieved_goal` when `desired_goal` was asked. Pure; broadcasts over leading axes."""

    def compute_success(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        """1.0 where the goal counts as reached. Pure; broadcasts over leading axes."""
        raise NotImplementedError

    def compute_terminated(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        """Termination for a relabeled goal (HER). Zero for continuing tasks (the default)."""
        return jnp.zeros(jnp.broadcast_shapes(achieved_goal.shape[:-1], desired_goal.shape[:-1]), jnp.float32)


class Wrapper(Env):
    """Forwards everything it does not override to the wrapped env."""

    def __init__(self, env: Env):
        self.env = env

    def reset(self, key: jax.Array) -> State:
        return self.env.reset(key)

    def step(self, state: State, action: jax.Array) -> State:
        return self.env.step(state, action)

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def observation_size(self):
        return self.env.observation_size

    @property
    def is_goal_env(self) -> bool:
        return self.env.is_goal_env

    @property
    def unwrapped(self) -> Env:
        return self.env.unwrapped

    @property
    def name(self) -> str:  # type: ignore[override]
        return self.env.name

    @property
    def episode_length(self) -> int:  # type: ignore[override]
        return self.env.episode_length

    def __getattr__(self, item):
        # Only called when normal lookup fails: reach through to the wrapped env (compute_reward, ...).
        if item == "env":
            raise AttributeError(item)
        return getattr(self.env, item)
