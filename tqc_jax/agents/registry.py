"""The one table of algorithms: name -> (config class, agent class).

Config validation (`tqc_jax.config.TrainConfig`, `config.from_dict`, `config.agent_config_for`), the
CLI's `--algo` choices (`tqc_jax.cli.main`), the loop (`tqc_jax.training.loop.make_agent`), the experiment grid and the
checkpoints all read this table. Adding an algorithm is one module (a config dataclass deriving from
`tqc_jax.config.AgentCommon` and an agent class with the `tqc_jax.agents.protocol.Agent` methods) and one
line: an entry of `BUILTIN` below, or a call `register("name", MyConfig, MyAgent)` before the run is built
(`tests/test_agents.py` registers a toy agent defined in the test file and trains it through the CLI).

Entries may name their classes as "module:attribute" strings, imported on first use, so this module (and
so `tqc_jax.config`, which reads it) imports neither JAX nor any agent.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Dict, Tuple, Union

ClassRef = Union[type, str]

BUILTIN: Dict[str, Tuple[str, str]] = {
    "tqc": ("tqc_jax.config:TQCConfig", "tqc_jax.agents.tqc:TQC"),
    "sac": ("tqc_jax.config:SACConfig", "tqc_jax.agents.sac:SAC"),
    "td3": ("tqc_jax.config:TD3Config", "tqc_jax.agents.td3:TD3"),
    "ddpg": ("tqc_jax.config:DDPGConfig", "tqc_jax.agents.td3:DDPG"),
}


class UnknownAlgoError(KeyError):
    """An algorithm name that is not registered. `str()` is one line listing the registered names."""

    def __str__(self) -> str:
        return str(self.args[0])


def _resolve(ref: ClassRef) -> type:
    if not isinstance(ref, str):
        return ref
    module, _, attr = ref.partition(":")
    return getattr(importlib.import_module(module), attr)


@dataclass
class Entry:
    """One algorithm: its config class and agent class (classes, or "module:attribute" strings)."""

    name: str
    config: ClassRef
    agent: ClassRef

    def config_class(self) -> type:
        self.config = _resolve(self.config)
        return self.config

    def agent_class(self) -> type:
        self.agent = _resolve(self.agent)
        return self.agent


_REGISTRY: Dict[str, Entry] = {name: Entry(name, c, a) for name, (c, a) in BUILTIN.items()}


def register(name: str, config: ClassRef, agent: ClassRef) -> None:
    """Adds algorithm `name` (or replaces the entry of that name): `config` is its frozen config dataclass,
    `agent` its agent class, called as `agent(config_instance, obs_size, action_size, axis_name=None)`."""
    if not isinstance(name, str) or not name.isidentifier() or name != name.lower():
        raise ValueError(f"an algorithm name must be a lower-case identifier, got {name!r}")
    _REGISTRY[name] = Entry(name, config, agent)


def unregister(name: str) -> None:
    """Removes a registered algorithm (tests use it to clean up after themselves)."""
    _REGISTRY.pop(name, None)


def names() -> Tuple[str, ...]:
    """The registered algorithm names, in registration order (the built-in ones first)."""
    return tuple(_REGISTRY)


def entry(name: str) -> Entry:
    if name not in _REGISTRY:
        raise UnknownAlgoError(f"unknown algo {name!r}; valid: {', '.join(_REGISTRY)}")
    return _REGISTRY[name]


def config_class(name: str) -> type:
    """The config dataclass of algorithm `name`; `UnknownAlgoError` if it is not registered."""
    return entry(name).config_class()


def agent_class(name: str) -> type:
    """The agent class of algorithm `name` (importing its module); `UnknownAlgoError` if not registered."""
    return entry(name).agent_class()
