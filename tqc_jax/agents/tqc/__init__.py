"""TQC in one folder: `config` (`TQCConfig`, JAX-free) and `agent` (`TQC`, `TQCState`: the networks it names,
its truncated target, quantile loss and actor objective on `tqc_jax.agents.gaussian`'s update step) and
`adaptive` (the adaptive d of `TQCConfig.adaptive_drop`: ACC's rule, its state and its update).

Importing this package imports only the config; `from tqc_jax.agents.tqc import TQC` imports the agent (JAX).
"""

from tqc_jax.agents.tqc.config import TQCConfig

__all__ = ["TQCConfig", "TQC", "TQCState"]


def __getattr__(name):
    """The agent's names, imported on first use (so that the config stays JAX-free)."""
    if name in ("TQC", "TQCState"):
        from tqc_jax.agents.tqc import agent

        return getattr(agent, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
