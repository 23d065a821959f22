"""The agents: one module per algorithm, one protocol, one registry.

* `protocol.Agent`: the methods the loop, evaluation, checkpoints and the policy export call, with shapes;
* `registry`: name -> (config class, agent class), read by config validation, the CLI, the loop and the
  checkpoints; `register("name", MyConfig, MyAgent)` adds an algorithm;
* `common`: what every agent shares (`Batch`, `scan_updates`, `mean_over_devices`, the optimiser step);
* `gaussian.GaussianAgent`: the tanh-Gaussian actor, temperature and update step of TQC and SAC;
* `tqc.TQC`, `sac.SAC`, `td3.TD3` / `td3.DDPG`.

Importing this package (and `registry`, `protocol`) does not import JAX; the agent modules do.
"""

from tqc_jax.agents.protocol import Agent
from tqc_jax.agents.registry import agent_class, config_class, names, register, unregister

__all__ = ["Agent", "agent_class", "config_class", "names", "register", "unregister"]
