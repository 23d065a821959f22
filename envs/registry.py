"""Name -> env factory. Modules are imported lazily so that `envs.make("hopper")` never builds Fetch.

`playground:<Task>` names MuJoCo Playground's DM Control Suite tasks (envs/playground.py); they are listed
when the optional package is installed, and `make` says how to install it when it is not.
"""

from __future__ import annotations

import difflib
import importlib
import inspect
from typing import Callable, Dict, Tuple

from envs import playground
from envs.core import Env
from tqc_platform.errors import InputTypeError, InputValueError, type_name
from tqc_platform.startup import timed_span

# name -> (module, factory, fixed kwargs). Factories take the env's overrides as keyword arguments.
_REGISTRY: Dict[str, Tuple[str, str, dict]] = {}


def register(env_name: str, module: str, factory: str, **fixed) -> None:
    _REGISTRY[env_name] = (module, factory, fixed)


for _name in (
    "inverted_pendulum",
    "inverted_double_pendulum",
    "reacher",
    "halfcheetah",
    "hopper",
    "walker2d",
    "ant",
    "humanoid",
    "pusher",
    "swimmer",
):
    register(_name, "envs.locomotion", "make_brax_task", name=_name)

# The goal-conditioned families: name prefix, module, factory, the factory's keyword for the variant, variants;
# each variant sparse (the name as it is) and dense (the name + "Dense").
for _prefix, _module, _factory, _key, _variants in (
    ("Fetch", "envs.fetch", "make_fetch", "task", ("Reach", "Push", "Slide", "PickAndPlace")),
    ("PointMaze_", "envs.point_maze", "make_point_maze", "maze", ("UMaze", "Open", "Medium", "Large")),
):
    for _variant in _variants:
        for _reward in ("sparse", "dense"):
            register(f"{_prefix}{_variant}{'Dense' if _reward == 'dense' else ''}", _module, _factory,
                     **{_key: _variant, "reward_type": _reward})

register("RiskyPointMaze", "envs.risky_maze", "make_risky_maze")


def list_envs() -> list[str]:
    """Every env name; the `playground:` ones only when MuJoCo Playground is installed (it is not imported)."""
    return sorted([*_REGISTRY, *playground.listed_names()])


def _factory(name: str) -> Tuple[Callable[..., Env], dict]:
    if name.startswith(playground.PREFIX):
        task = name[len(playground.PREFIX):]
        playground.check_task(task)  # raises the install hint, or the close matches
        return playground.make_playground, {"task": task}
    if name not in _REGISTRY:
        close = difflib.get_close_matches(name, list_envs(), n=3)
        if name in playground.DM_CONTROL_ENVS and not playground.is_installed():
            close = [f"{playground.PREFIX}{name} (needs {playground.INSTALL})"]
        hint = f" Did you mean {', '.join(close)}?" if close else ""
        raise InputValueError(f"unknown env {name!r}.{hint} Valid names: {', '.join(list_envs())}")
    module, factory, fixed = _REGISTRY[name]
    return getattr(importlib.import_module(module), factory), fixed


def override_names(name: str) -> list[str]:
    """The keyword overrides `make(name, ...)` accepts."""
    fn, fixed = _factory(name)
    names = getattr(fn, "override_names", None)
    if names is not None:
        return sorted(names(**fixed))
    params = inspect.signature(fn).parameters
    return sorted(p for p in params if p not in fixed and params[p].kind is not inspect.Parameter.VAR_KEYWORD)


def make(name: str, **overrides) -> Env:
    """Builds the raw env `name` (no vmap, no auto-reset). A name that is not a str raises `InputTypeError`
    (also a TypeError); unknown names or overrides, and override values the env refuses (`substeps=7`), raise an
    `InputValueError` (a ValueError: bad input, one line)."""
    if not isinstance(name, str):
        raise InputTypeError(f"envs.make: the env name must be a str (one of envs.list_envs()), got {type_name(name)}")
    fn, fixed = _factory(name)
    valid = override_names(name)
    bad = sorted(set(overrides) - set(valid))
    if bad:
        raise InputValueError(f"env {name!r} has no override {', '.join(map(repr, bad))}; valid overrides: {', '.join(valid)}")
    with timed_span("env build"):  # after the env's module import (`_factory`): the build alone
        if not overrides:
            return fn(**fixed)
        try:
            return fn(**fixed, **overrides)
        except ValueError as e:  # the env's one-line check of an override's value (its traceback stays chained)
            if isinstance(e, InputValueError):
                raise
            raise InputValueError(f"env {name!r}: {e}") from e
