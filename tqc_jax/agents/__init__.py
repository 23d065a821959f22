"""The agents: one folder per algorithm, one protocol, one registry.

* `protocol.Agent`: the methods the loop, evaluation, checkpoints and the policy export call, with shapes;
* `registry`: name -> (config class, agent class), read by config validation, the CLI, the loop and the
  checkpoints; `register("name", MyConfig, MyAgent)` adds an algorithm;
* `config_base`: `ConfigError`, the validators and the config bases every agent's config derives from;
* `networks`: the network factories (`tanh_gaussian_networks`, the built-in one) and what they declare for the
  policy export;
* `common`: what every agent shares (`Batch`, `scan_updates`, `mean_over_devices`, the optimiser step,
  `ActorCritic`);
* `gaussian.GaussianAgent`: the tanh-Gaussian actor, temperature and update step of TQC and SAC;
* one folder per built-in algorithm, each its `config` (JAX-free) and its `agent`: `tqc/` (`TQC`), `sac/`
  (`SAC`), `td3/` (`TD3` and `DDPG`).

May import: `tqc_jax.core`, `tqc_platform`, JAX, flax and optax. Importing this package (and `registry`,
`protocol`, `config_base` and the folders' `config` modules) does not import JAX; the agent modules do.
"""

from tqc_jax.agents.protocol import Agent
from tqc_jax.agents.registry import agent_class, config_class, names, register, unregister

__all__ = ["Agent", "agent_class", "config_class", "names", "register", "unregister"]
