"""The one table of algorithms: name -> (config class, agent class).

Config validation (`tqc_jax.config.TrainConfig`, `config.from_dict`, `config.agent_config_for`), the
CLI's `--algo` choices (`tqc_jax.cli.main`), the loop (`tqc_jax.training.loop.make_agent`), the experiment grid
and the checkpoints all read this table. Adding an algorithm is one module or folder (a config dataclass deriving
from `tqc_jax.agents.config_base.AgentCommon` and an agent class with the `tqc_jax.agents.protocol.Agent`
methods) and one line: an entry of `BUILTIN` below, or a call `register("name", MyConfig, MyAgent)` before the
run is built (`tests/test_agents.py` registers a toy agent defined in the test file and trains it through the CLI).

Every entry names classes. The config classes are imported here (they are plain Python); an agent class may be
given by a loader, a function of no arguments that imports it with an ordinary `import` statement and returns
it, so that this module (and so `tqc_jax.config`, which reads it) imports no JAX until an agent is built.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, Tuple, Union

from tqc_jax.agents.sac.config import SACConfig
from tqc_jax.agents.td3.config import DDPGConfig, TD3Config
from tqc_jax.agents.tqc.config import TQCConfig

AgentRef = Union[type, Callable[[], type]]
"""An agent class, or a loader: a function of no arguments returning it (called once, on first use)."""


def load_tqc() -> type:
    from tqc_jax.agents.tqc.agent import TQC

    return TQC


def load_sac() -> type:
    from tqc_jax.agents.sac.agent import SAC

    return SAC


def load_td3() -> type:
    from tqc_jax.agents.td3.agent import TD3

    return TD3


def load_ddpg() -> type:
    from tqc_jax.agents.td3.agent import DDPG

    return DDPG


BUILTIN: Dict[str, Tuple[type, AgentRef]] = {
    "tqc": (TQCConfig, load_tqc),
    "sac": (SACConfig, load_sac),
    "td3": (TD3Config, load_td3),
    "ddpg": (DDPGConfig, load_ddpg),
}


class UnknownAlgoError(KeyError):
    """An algorithm name that is not registered. `str()` is one line listing the registered names."""

    def __str__(self) -> str:
        return str(self.args[0])


@dataclass
class Entry:
    """One algorithm: its config class and its agent class (or the loader that imports it)."""

    name: str
    config: type
    agent: AgentRef

    def agent_class(self) -> type:
        if not isinstance(self.agent, type):
            self.agent = self.agent()
        return self.agent


_REGISTRY: Dict[str, Entry] = {name: Entry(name, c, a) for name, (c, a) in BUILTIN.items()}


def register(name: str, config: type, agent: AgentRef) -> None:
    """Adds algorithm `name` (or replaces the entry of that name): `config` is its frozen config dataclass,
    `agent` its agent class (or a loader returning it), called as
    `agent(config_instance, obs_size, action_size, axis_name=None)`."""
    if not isinstance(name, str) or not name.isidentifier() or name != name.lower():
        raise ValueError(f"an algorithm name must be a lower-case identifier, got {name!r}")
    if not isinstance(config, type) or not callable(agent):
        raise ValueError(f"register({name!r}, ...) takes a config class and an agent class (or a loader), "
                         f"got {config!r} and {agent!r}")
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
    return entry(name).config


def agent_class(name: str) -> type:
    """The agent class of algorithm `name` (importing its module); `UnknownAlgoError` if not registered."""
    return entry(name).agent_class()
