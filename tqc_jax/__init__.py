"""tqc-jax: Truncated Quantile Critics + HER in JAX for massively parallel MJX environments."""

from envs._platform import configure_cpu_xla_flags as _configure

_configure()

from tqc_jax.config import (  # noqa: E402
    BufferConfig,
    ConfigError,
    HerConfig,
    LoopConfig,
    NormalizerConfig,
    TQCConfig,
    TrainConfig,
)
from tqc_jax.tqc import TQC, Batch, TQCState  # noqa: E402

__version__ = "0.1.0"
__all__ = [
    "TQC",
    "TQCState",
    "Batch",
    "TQCConfig",
    "BufferConfig",
    "HerConfig",
    "NormalizerConfig",
    "LoopConfig",
    "TrainConfig",
    "ConfigError",
]
from tqc_jax.policy import export_policy, load_policy  # noqa: E402
