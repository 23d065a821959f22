"""Typed, frozen configuration, one dataclass per concern (`schema`), parsed by `tyro` in the scripts, and the
tuned starting configuration of each env (`presets`). `from tqc_jax.config import TrainConfig` works as before:
this face hands on the names of `schema`, and the agents' configs (`TQCConfig`, `SACConfig`, `TD3Config`,
`DDPGConfig`, defined in their folders under `tqc_jax.agents`) with their bases and `ConfigError`
(`tqc_jax.agents.config_base`).

May import: `tqc_jax.agents.registry`, `tqc_jax.agents.config_base` and the agents' `config` modules (all
plain Python), `tqc_jax.core.options` and `tqc_platform`; no JAX.
"""

from tqc_jax.agents.config_base import AgentCommon, ConfigError, DeterministicActorCommon, GaussianActorCommon
from tqc_jax.agents.sac.config import SACConfig
from tqc_jax.agents.td3.config import DDPGConfig, TD3Config
from tqc_jax.agents.tqc.config import TQCConfig
from tqc_jax.config.schema import (
    MAX_SEED,
    BufferConfig,
    CheckpointConfig,
    HerConfig,
    LogConfig,
    LoopConfig,
    NormalizerConfig,
    Physics,
    TrainConfig,
    agent_config_for,
    algo_config_class,
    from_dict,
    to_dict,
)

__all__ = [
    "MAX_SEED", "AgentCommon", "BufferConfig", "CheckpointConfig", "ConfigError", "DDPGConfig",
    "DeterministicActorCommon", "GaussianActorCommon", "HerConfig", "LogConfig", "LoopConfig", "NormalizerConfig",
    "Physics", "SACConfig", "TD3Config", "TQCConfig", "TrainConfig", "agent_config_for", "algo_config_class", "from_dict",
    "to_dict",
]
