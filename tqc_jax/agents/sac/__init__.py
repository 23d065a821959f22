"""SAC in one folder: `config` (`SACConfig`, JAX-free) and `agent` (`SAC`, `SACState`: the networks it names,
its clipped double-Q target and losses on `tqc_jax.agents.gaussian`'s update step).

Importing this package imports only the config; `from tqc_jax.agents.sac import SAC` imports the agent (JAX).
"""

from tqc_jax.agents.sac.config import SACConfig

__all__ = ["SACConfig", "SAC", "SACState"]


def __getattr__(name):
    """The agent's names, imported on first use (so that the config stays JAX-free)."""
    if name in ("SAC", "SACState"):
        from tqc_jax.agents.sac import agent

        return getattr(agent, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
