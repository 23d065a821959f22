"""Typed, frozen configuration, one dataclass per concern (`schema`), parsed by `tyro` in the scripts, and the
tuned starting configuration of each env (`presets`). `from tqc_jax.config import TrainConfig` works as before:
this face hands on the names of `schema`.

May import: `tqc_jax.agents.registry` (to validate `algo`), `tqc_jax.core.options` and `tqc_platform`; no JAX.
"""

from tqc_jax.config.schema import (
    MAX_SEED,
    AgentCommon,
    BufferConfig,
    CheckpointConfig,
    ConfigError,
    DDPGConfig,
    DeterministicActorCommon,
    GaussianActorCommon,
    HerConfig,
    LogConfig,
    LoopConfig,
    NormalizerConfig,
    SACConfig,
    TD3Config,
    TQCConfig,
    TrainConfig,
    agent_config_for,
    algo_config_class,
    from_dict,
    to_dict,
)

__all__ = [
    "MAX_SEED", "AgentCommon", "BufferConfig", "CheckpointConfig", "ConfigError", "DDPGConfig",
    "DeterministicActorCommon", "GaussianActorCommon", "HerConfig", "LogConfig", "LoopConfig", "NormalizerConfig",
    "SACConfig", "TD3Config", "TQCConfig", "TrainConfig", "agent_config_for", "algo_config_class", "from_dict",
    "to_dict",
]
