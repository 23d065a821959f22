"""TD3 and DDPG in one folder: `config` (`TD3Config`, `DDPGConfig`, JAX-free) and `agent` (`TD3`, `DDPG`,
`DeterministicState`: the networks they name, their targets, losses and update step).

Importing this package imports only the configs; `from tqc_jax.agents.td3 import TD3` imports the agents (JAX).
"""

from tqc_jax.agents.td3.config import DDPGConfig, TD3Config

__all__ = ["TD3Config", "DDPGConfig", "TD3", "DDPG", "DeterministicState"]


def __getattr__(name):
    """The agents' names, imported on first use (so that the configs stay JAX-free)."""
    if name in ("TD3", "DDPG", "DeterministicState"):
        from tqc_jax.agents.td3 import agent

        return getattr(agent, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
