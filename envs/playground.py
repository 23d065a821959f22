"""MuJoCo Playground's DM Control Suite behind the project's env interface: `envs.make("playground:CheetahRun")`.

The raw Playground env (`mujoco_playground.dm_control_suite.load`) is used without any Playground or Brax
wrapper: our `TimeLimit` and `VectorEnv` add the time limit and auto-reset, so termination (Playground's
`done`; in the DM Control tasks only a NaN in qpos/qvel) and truncation stay apart, and the true final
observation of every episode is kept. Three choices differ from a plain `dm_control_suite.load(name)`:

* ``impl="jax"``: MJX's JAX implementation. Playground 0.2.0 defaults its DM Control configs to
  ``impl="warp"`` (MuJoCo Warp, which needs the warp-lang package and an NVIDIA GPU); the JAX
  implementation runs on a CPU and on any GPU without warp. ``impl="warp"`` can still be passed.
* ``episode_length`` (the Playground config's, usually 1000) counts env steps of ``ctrl_dt``, as in
  Playground's own training wrapper (Brax's ``EpisodeWrapper``). Our time limit counts agent steps, so it
  is ``ceil(episode_length / action_repeat)``: with the defaults, 1000 agent steps.
* ``action_repeat`` (the Playground config's, 1 for every DM Control task) is applied here: one agent step
  runs the Playground step that many times with the same action and returns the summed reward. Playground's
  env ignores the field itself (its RL configs pass it to the training wrapper). A termination inside the
  repeat ends it there: later repeats neither move the state nor add reward.

Every top-level field of the task's Playground config except the pixel-observation ones (``vision``,
``vision_config``) is an override: ``envs.make("playground:CheetahRun", action_repeat=2, impl="warp")``.

Importing this module imports nothing of Playground; `listed_names()` only checks that the package is
installed, so `import envs` and `envs.list_envs()` stay fast.
"""

from __future__ import annotations

import difflib
import importlib.util
import math

import jax
import jax.numpy as jnp

from envs.core import Env, State, make_state
from tqc_platform.errors import InputValueError
from tqc_platform import import_mjx

PREFIX = "playground:"
INSTALL = 'pip install -e ".[playground]"'

# The DM Control Suite tasks of playground 0.2.0 (`mujoco_playground.dm_control_suite.ALL_ENVS`) that load
# with our pins, listed here so that `envs.list_envs()` needs no import of Playground.
# tests/test_playground.py checks the list against the installed package; `make` accepts whatever the
# installed package has.
DM_CONTROL_ENVS = (
    "AcrobotSwingup", "AcrobotSwingupSparse", "BallInCup", "CartpoleBalance", "CartpoleBalanceSparse",
    "CartpoleSwingup", "CartpoleSwingupSparse", "CheetahRun", "FingerSpin", "FingerTurnEasy", "FingerTurnHard",
    "FishSwim", "HopperHop", "HopperStand", "HumanoidRun", "HumanoidStand", "HumanoidWalk", "PendulumSwingup",
    "PointMass", "SwimmerSwimmer6", "WalkerRun", "WalkerStand", "WalkerWalk",
)
# Playground 0.2.0's Reacher tasks build their model with `MjSpec.find_body`, which mujoco 3.11 (our pin) no
# longer has: they are not listed, and `make` says why they fail.
NOT_LOADING = ("ReacherEasy", "ReacherHard")
# Config fields that are not overrides: pixel observations need Playground's batch renderer (MuJoCo Warp).
EXCLUDED_FIELDS = ("vision", "vision_config")


class PlaygroundNotInstalledError(ImportError, InputValueError):
    """`mujoco_playground` is missing. Bad input too, so the CLI reports it as one line like any bad env."""


def is_installed() -> bool:
    """Whether `mujoco_playground` can be imported (checked without importing it)."""
    try:
        return importlib.util.find_spec("mujoco_playground") is not None
    except (ImportError, ValueError):
        return False


def listed_names() -> list[str]:
    """`playground:<Task>` for each DM Control task when Playground is installed, else nothing."""
    return [PREFIX + n for n in DM_CONTROL_ENVS] if is_installed() else []


def dm_control_suite():
    """Playground's `dm_control_suite` module; raises a one-line error saying how to install it."""
    if not is_installed():
        raise PlaygroundNotInstalledError(
            f"MuJoCo Playground (package mujoco_playground) is not installed; install it with {INSTALL}")
    try:
        import_mjx()  # Playground imports mujoco.mjx: without warp-lang's "Failed to import" lines
        from mujoco_playground import dm_control_suite as suite
    except ImportError as e:
        if (e.name or "").startswith("mujoco_playground"):
            raise PlaygroundNotInstalledError(
                f"MuJoCo Playground (package mujoco_playground) is not installed; install it with {INSTALL}") from None
        raise PlaygroundNotInstalledError(
            f"MuJoCo Playground is installed but its import failed ({e}); {INSTALL} installs its dependencies") from None
    return suite


def check_task(task: str) -> None:
    """Raises a one-line ValueError with close matches unless `task` is a DM Control task of the installed Playground."""
    names = tuple(dm_control_suite().ALL_ENVS)
    if task in names:
        return
    close = difflib.get_close_matches(task, names, n=3, cutoff=0.5)
    hint = f" Did you mean {', '.join(PREFIX + c for c in close)}?" if close else ""
    valid = sorted(n for n in names if n not in NOT_LOADING)
    raise InputValueError(f"unknown Playground env {PREFIX + task!r} (only the DM Control Suite is wrapped).{hint} "
                     f"Valid names: {', '.join(PREFIX + n for n in valid)}")


class PlaygroundTask(Env):
    """A raw Playground `MjxEnv`; its own Playground State is kept in `State.data`.

    `env` is a Playground env instance (`make_playground` loads one by name and passes its config's
    `episode_length` and `action_repeat`). Both are in Playground's units (see the module docstring).
    """

    def __init__(self, env, name: str, episode_length: int = 1000, action_repeat: int = 1):
        for field, v in (("episode_length", episode_length), ("action_repeat", action_repeat)):
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ValueError(f"{name}: {field} must be a positive int, got {v!r}")
        self._env = env
        self.name = name
        self.action_repeat = action_repeat
        self.playground_episode_length = episode_length
        self.episode_length = math.ceil(episode_length / action_repeat)

    @property
    def action_size(self) -> int:
        return int(self._env.action_size)

    @property
    def observation_size(self) -> int:
        size = self._env.observation_size
        if not isinstance(size, int):
            raise ValueError(f"{self.name}: dict (pixel) observations are not supported, got sizes {size}")
        return int(size)

    @property
    def dt(self) -> float:
        """Seconds of simulated time per agent step."""
        return float(self._env.dt) * self.action_repeat

    @property
    def playground_env(self):
        return self._env

    def reset(self, key: jax.Array) -> State:
        ps = self._env.reset(key)
        return make_state(ps, ps.obs, reward=0.0, terminated=ps.done)

    def step(self, state: State, action: jax.Array) -> State:
        action = jnp.clip(action, -1.0, 1.0)
        if self.action_repeat == 1:
            ps = self._env.step(state.data, action)
            return make_state(ps, ps.obs, reward=ps.reward, terminated=ps.done, info=state.info)

        def repeat(carry, _):
            ps, total, done = carry
            nxt = self._env.step(ps, action)
            ps = jax.tree_util.tree_map(lambda old, new: jnp.where(done, old, new), ps, nxt)
            total = total + jnp.where(done, 0.0, nxt.reward)
            return (ps, total, jnp.maximum(done, nxt.done > 0)), None

        start = (state.data, jnp.zeros((), jnp.float32), jnp.zeros((), bool))
        (ps, total, done), _ = jax.lax.scan(repeat, start, None, length=self.action_repeat)
        return make_state(ps, ps.obs, reward=total, terminated=done, info=state.info)


def config_fields(task: str) -> list[str]:
    """The Playground config fields `make_playground(task, ...)` accepts as overrides."""
    check_task(task)
    cfg = dm_control_suite().get_default_config(task)
    return sorted(k for k in cfg.keys() if k not in EXCLUDED_FIELDS)


def make_playground(task: str, **overrides) -> PlaygroundTask:
    """Loads the DM Control task `task` (no prefix) with `impl="jax"` unless overridden; see the module docstring."""
    suite = dm_control_suite()
    valid = config_fields(task)
    bad = sorted(set(overrides) - set(valid))
    if bad:
        raise InputValueError(f"env {PREFIX + task!r} has no override {', '.join(map(repr, bad))}; valid overrides: {', '.join(valid)}")
    config = suite.get_default_config(task)
    config.update_from_flattened_dict({"impl": "jax", **overrides})
    try:
        env = suite.load(task, config=config)
    except AttributeError as e:  # an API the installed mujoco no longer has (NOT_LOADING)
        import importlib.metadata as md

        raise InputValueError(f"env {PREFIX + task!r} does not load with mujoco {md.version('mujoco')} and playground "
                         f"{md.version('playground')} ({e})") from None
    return PlaygroundTask(env, PREFIX + task, episode_length=int(config.episode_length),
                          action_repeat=int(config.action_repeat))


def _override_names(task: str) -> list[str]:
    return config_fields(task)


make_playground.override_names = _override_names
