"""tqc-jax: Truncated Quantile Critics + HER in JAX for massively parallel MJX environments.

Read this first: `tqc_jax.make_train(cfg) -> train(key)` (module `tqc_jax.training.make_train`), the whole
training run as one pure, jittable function of a `TrainConfig`, in one screen:

    carry, history = jax.jit(tqc_jax.make_train(TrainConfig(env="inverted_pendulum")))(jax.random.PRNGKey(0))

Importing the package is cheap and JAX-free: `tqc_jax.load_policy` runs an exported policy with NumPy
alone. The JAX parts (`make_train`, `TQC`, `TQCState`, `Batch`) are imported on first use. The algorithms are
the package `tqc_jax.agents` (one folder each, one registry).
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
from tqc_jax.run.policy import export_policy, load_policy  # noqa: E402

__version__ = "0.3.0"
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
    """The JAX parts, imported on first use (so that `import tqc_jax` stays JAX-free)."""
    if name == "make_train":
        from tqc_jax.training.make_train import make_train

        return make_train
    if name in ("TQC", "TQCState"):
        from tqc_jax.agents.tqc import agent

        return getattr(agent, name)
    if name == "Batch":
        from tqc_jax.agents.common import Batch

        return Batch
    raise AttributeError(f"module 'tqc_jax' has no attribute {name!r}")
