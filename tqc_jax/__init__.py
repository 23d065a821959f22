"""tqc-jax: Truncated Quantile Critics + HER in JAX for massively parallel MJX environments.

Read this first: `tqc_jax.make_train(cfg) -> train(key)` (module `tqc_jax.train`), the whole training run
as one pure, jittable function of a `TrainConfig`, in one screen:

    carry, history = jax.jit(tqc_jax.make_train(TrainConfig(env="inverted_pendulum")))(jax.random.PRNGKey(0))

Importing the package is cheap and JAX-free: `tqc_jax.load_policy` runs an exported policy with NumPy
alone. The JAX parts (`make_train`, `TQC`, `TQCState`, `Batch`) are imported on first use. The algorithms are
the package `tqc_jax.agents` (one module each, one registry).
"""

from tqc_platform import configure_cpu_xla_flags as _configure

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
from tqc_jax.policy import export_policy, load_policy  # noqa: E402

__version__ = "0.1.0"
_LAZY = {"make_train": "tqc_jax.train", "TQC": "tqc_jax.agents.tqc", "TQCState": "tqc_jax.agents.tqc", "Batch": "tqc_jax.agents.common"}
__all__ = [
    "make_train",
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
    "export_policy",
    "load_policy",
]


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'tqc_jax' has no attribute {name!r}")
