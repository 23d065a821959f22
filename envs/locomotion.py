"""Brax's MJX-backed MuJoCo tasks behind the project's env interface.

The raw Brax env is used without any Brax wrapper: our `TimeLimit` and `VectorEnv` add the time limit
and auto-reset, so termination (`brax State.done`, e.g. a hopper falling) and truncation stay apart.
"""

from __future__ import annotations

import inspect
import warnings

import jax
import jax.numpy as jnp

from envs.core import Env, State, make_state
from tqc_platform import import_mjx

# Our name -> Brax's registered name.
BRAX_TASKS = {
    "inverted_pendulum": "inverted_pendulum",
    "inverted_double_pendulum": "inverted_double_pendulum",
    "reacher": "reacher",
    "halfcheetah": "halfcheetah",
    "hopper": "hopper",
    "walker2d": "walker2d",
    "ant": "ant",
    "humanoid": "humanoid",
    "pusher": "pusher",
    "swimmer": "swimmer",
}


def _brax_class(brax_name: str):
    import_mjx()  # brax imports mujoco.mjx: without warp-lang's "Failed to import" lines
    from brax import envs as brax_envs

    return brax_envs._envs[brax_name]


def brax_override_names(name: str) -> list[str]:
    params = inspect.signature(_brax_class(BRAX_TASKS[name]).__init__).parameters
    return sorted(p for p in params if p not in ("self", "kwargs"))


class BraxTask(Env):
    """A Brax `PipelineEnv` (MJX backend by default); its own brax State is kept in `State.data`."""

    def __init__(self, name: str, episode_length: int = 1000, backend: str = "mjx", **brax_kwargs):
        import_mjx()  # brax imports mujoco.mjx: without warp-lang's "Failed to import" lines
        from brax import envs as brax_envs

        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*not actively being maintained.*")
            self._env = brax_envs.get_environment(BRAX_TASKS[name], backend=backend, **brax_kwargs)
        self.name = name
        self.episode_length = int(episode_length)
        self.backend = backend

    @property
    def action_size(self) -> int:
        return int(self._env.action_size)

    @property
    def observation_size(self) -> int:
        return int(self._env.observation_size)

    @property
    def dt(self) -> float:
        return float(self._env.dt)

    @property
    def brax_env(self):
        return self._env

    def reset(self, key: jax.Array) -> State:
        bs = self._env.reset(key)
        return make_state(bs, bs.obs, reward=0.0, terminated=bs.done)

    def step(self, state: State, action: jax.Array) -> State:
        bs = self._env.step(state.data, jnp.clip(action, -1.0, 1.0))
        return make_state(bs, bs.obs, reward=bs.reward, terminated=bs.done, info=state.info)


def make_brax_task(name: str, **overrides) -> BraxTask:
    return BraxTask(name, **overrides)


def _override_names(name: str) -> list[str]:
    return sorted({"episode_length", "backend", *brax_override_names(name)})


make_brax_task.override_names = _override_names
