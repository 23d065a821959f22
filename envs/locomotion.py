"""Brax's MJX-backed MuJoCo tasks behind the project's env interface.

The raw Brax env is used without any Brax wrapper: our `TimeLimit` and `VectorEnv` add the time limit
and auto-reset, so termination (`brax State.done`, e.g. a hopper falling) and truncation stay apart.

`physics` (an override, `TrainConfig.physics`, `--physics`) picks the MJX solver options of hopper, walker2d and
halfcheetah (docs/ENV_LOCOMOTION.md). Brax sets cheap ones for ant and humanoid only (Newton, 1 iteration, 4
line-search iterations, Euler damping off); these three keep their XML's 4 iterations and MuJoCo's 50 line-search
iterations. Every option keeps the task's timestep and frames per env step (hopper, walker2d: 4 x 0.002 s;
halfcheetah: 5 x 0.01 s), so an env step spans the same time:

| physics | hopper | walker2d | halfcheetah |
|---|---|---|---|
| default | Newton, 4 iterations, 50 line-search iterations, Euler damping on (Brax's) | the same | the same |
| playground | 4 iterations, 10 line-search, Euler damping off | 2, 5, off | 4, 8, off |
| cheap | 1 iteration, 4 line-search, Euler damping off (Brax's ant) | the same | the same |

"playground" takes MuJoCo Playground's per-task XML values for its DM Control hopper, walker and cheetah (its own
models, with other timesteps), "cheap" Brax's ant choice. Each sets exactly `sys.opt.iterations`,
`sys.opt.ls_iterations` and the Euler-damping bit of `sys.opt.disableflags` (the solver stays Newton, MuJoCo's
default); nothing else of the model changes.
"""

from __future__ import annotations

import inspect
import warnings
from typing import Dict, NamedTuple

import jax
import jax.numpy as jnp

from envs.core import Env, State, make_state
from tqc_platform import import_mjx
from tqc_platform.errors import InputValueError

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


class Solver(NamedTuple):
    """The MJX solver options a `physics` value sets on a task's model."""

    iterations: int
    ls_iterations: int
    eulerdamp: bool
    """False sets the Euler-damping bit of opt.disableflags (implicit joint damping off)."""


PHYSICS = ("default", "playground", "cheap")
"""The `physics` values; "default" leaves Brax's model as it is."""

PHYSICS_OPTIONS: Dict[str, Dict[str, Solver]] = {
    "playground": {"hopper": Solver(4, 10, False), "walker2d": Solver(2, 5, False),
                   "halfcheetah": Solver(4, 8, False)},
    "cheap": {task: Solver(1, 4, False) for task in ("hopper", "walker2d", "halfcheetah")},
}
"""physics value -> task -> the solver options it sets (the table of this module's docstring)."""

PHYSICS_TASKS = ("halfcheetah", "hopper", "walker2d")
"""The tasks with options other than "default"."""


def check_physics(name: str, physics: str) -> None:
    """Raises `InputValueError` (one line) unless `physics` is a value and env `name` offers it."""
    if physics not in PHYSICS:
        raise InputValueError(f"physics={physics!r} is not one of {', '.join(PHYSICS)}")
    if physics != "default" and name not in PHYSICS_TASKS:
        raise InputValueError(f"physics={physics!r} is offered for {', '.join(PHYSICS_TASKS)} only, not {name!r} "
                              "(envs/locomotion.py)")


def with_physics(sys, name: str, physics: str):
    """Brax's MJX model `sys` of task `name` with the solver options of `physics` ("default": `sys` itself)."""
    check_physics(name, physics)
    if physics == "default":
        return sys
    from mujoco import mjx

    solver = PHYSICS_OPTIONS[physics][name]
    flags = int(sys.opt.disableflags)
    flags = flags & ~int(mjx.DisableBit.EULERDAMP) if solver.eulerdamp else flags | int(mjx.DisableBit.EULERDAMP)
    return sys.tree_replace({"opt.iterations": solver.iterations, "opt.ls_iterations": solver.ls_iterations,
                             "opt.disableflags": mjx.DisableBit(flags)})


def _brax_class(brax_name: str):
    import_mjx()  # brax imports mujoco.mjx: without warp-lang's "Failed to import" lines
    from brax import envs as brax_envs

    return brax_envs._envs[brax_name]


def brax_override_names(name: str) -> list[str]:
    params = inspect.signature(_brax_class(BRAX_TASKS[name]).__init__).parameters
    return sorted(p for p in params if p not in ("self", "kwargs"))


class BraxTask(Env):
    """A Brax `PipelineEnv` (MJX backend by default); its own brax State is kept in `State.data`."""

    def __init__(self, name: str, episode_length: int = 1000, backend: str = "mjx", physics: str = "default",
                 **brax_kwargs):
        import_mjx()  # brax imports mujoco.mjx: without warp-lang's "Failed to import" lines
        from brax import envs as brax_envs

        check_physics(name, physics)
        if physics != "default" and backend != "mjx":
            raise InputValueError(f"physics={physics!r} sets MJX solver options: only with backend='mjx', not {backend!r}")
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*not actively being maintained.*")
            self._env = brax_envs.get_environment(BRAX_TASKS[name], backend=backend, **brax_kwargs)
        self._env.sys = with_physics(self._env.sys, name, physics)  # the pipeline steps self.sys (brax PipelineEnv)
        self.physics = physics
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
    return sorted({"episode_length", "backend", "physics", *brax_override_names(name)})


make_brax_task.override_names = _override_names
