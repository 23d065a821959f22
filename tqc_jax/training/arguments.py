"""The types of the Python API's arguments, checked before anything uses them: a wrong one raises
`tqc_platform.errors.InputTypeError` (also a `TypeError`) saying what was expected, instead of an
`AttributeError` from deep inside the loop."""

from __future__ import annotations

from tqc_jax.config import TrainConfig
from tqc_platform.errors import InputTypeError, type_name

ENV_METHODS = ("reset", "step")


def check_train_arguments(where: str, cfg, env=None, agent_factory=None) -> None:
    """`cfg` a `TrainConfig`, `env` None or an env object (`envs.make(name)`: `reset`, `step`, `action_size`),
    `agent_factory` None or a callable; `where` (e.g. "make_train") starts the message."""
    if not isinstance(cfg, TrainConfig):
        hint = "; tqc_jax.config.from_dict(d) builds one from a dict such as config.json's \"train\"" if isinstance(cfg, dict) else ""
        raise InputTypeError(f"{where}: cfg must be a tqc_jax.TrainConfig, e.g. TrainConfig(env=\"FetchPush\"); got "
                             f"{type_name(cfg)}{hint}")
    if env is not None and not (all(callable(getattr(env, m, None)) for m in ENV_METHODS)
                                and hasattr(env, "action_size")):
        hint = f"; to train on an env by name set cfg.env={env!r}" if isinstance(env, str) else ""
        raise InputTypeError(f"{where}: env must be None (the env of cfg.env) or an env object such as "
                             f"envs.make(name), got {type_name(env)}{hint}")
    if agent_factory is not None and not callable(agent_factory):
        raise InputTypeError(f"{where}: agent_factory must be None (the agent of cfg.algo) or a callable, got "
                             f"{type_name(agent_factory)}")


__all__ = ["check_train_arguments"]
