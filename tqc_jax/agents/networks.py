"""The networks an agent is built from, made by a factory the agent names (as Brax passes a `network_factory`).

A network factory is a function `factory(cfg, action_size, n_critics, critic_outputs) -> Networks`: `cfg` is the
agent's config, the critics are an ensemble of `n_critics` with `critic_outputs` outputs each. What it returns
has (`Networks`):

* ``actor`` and ``critic``: flax modules, ``actor.init(key, obs)`` / ``critic.init(key, obs, action)`` at (1, D)
  and (1, A) inputs; how the agent calls them is the agent's business;
* ``inference(actor_params, obs) -> action``: the deterministic action (..., A) in [-1, 1] at normalised
  observations (..., D), the action the agent's ``act(..., deterministic=True)`` takes and the policy export runs;
* ``export_actor(actor_params) -> ActorExport``: what `tqc_jax.run.policy.export_policy` writes: the actor's
  params (to ``actor.npz``, by path) and its entry of ``config.json`` (``"actor"``), whose ``"kind"`` names the
  NumPy runner of `tqc_jax.run.policy.numpy_policy` (absent: ``"tanh_gaussian_mlp"``, the built-in actor, the
  only kind that loader runs; an export of another kind loads its params with
  `tqc_jax.run.policy.read_actor_params`, to be run by the factory's ``inference``).

`tanh_gaussian_networks` is the built-in factory (TQC, SAC, TD3, DDPG): a `TanhGaussianActor` whose tanh(mean)
is the deterministic action, and `make_critic_ensemble`'s vmapped critics.
"""

from __future__ import annotations

from typing import Any, Dict, NamedTuple, Protocol

import flax.linen as nn
import jax

from tqc_jax.core.networks import TanhGaussianActor, deterministic_action, make_critic_ensemble

TANH_GAUSSIAN_MLP = "tanh_gaussian_mlp"
"""The kind of the built-in actor's export (its config.json entry carries no "kind": that is the default)."""


class ActorExport(NamedTuple):
    """What the policy export writes for an actor: its params (a nested dict, flattened by path into actor.npz)
    and its config.json entry (what a loader needs to run it; "kind" names the runner)."""

    params: Any
    actor: Dict[str, Any]


class Networks(Protocol):
    """What a network factory returns; see the module docstring."""

    actor: nn.Module
    critic: nn.Module

    def inference(self, actor_params, obs: jax.Array) -> jax.Array: ...

    def export_actor(self, actor_params) -> ActorExport: ...


class TanhGaussianNetworks(NamedTuple):
    """The built-in networks: a `TanhGaussianActor` and a critic ensemble."""

    actor: TanhGaussianActor
    critic: nn.Module

    def inference(self, actor_params, obs: jax.Array) -> jax.Array:
        """tanh(mean) of the actor at normalised observations."""
        return deterministic_action(self.actor.apply(actor_params, obs)[0])

    def export_actor(self, actor_params) -> ActorExport:
        """The actor's params and today's config.json entry of a TanhGaussianActor MLP (no "kind": the default)."""
        a = self.actor
        layers = [f"params/MLP_0/Dense_{i}" for i in range(len(a.hidden) + 1)]
        return ActorExport(actor_params, {
            "hidden": [int(h) for h in a.hidden], "activation": a.act, "layers": layers,
            "log_std_min": float(a.log_std_min), "log_std_max": float(a.log_std_max),
            "deterministic_action": "tanh(mean)", "compute_dtype": str(a.compute_dtype),
        })


def tanh_gaussian_networks(cfg, action_size: int, n_critics: int, critic_outputs: int) -> TanhGaussianNetworks:
    """The built-in network factory, from the fields of `tqc_jax.agents.config_base.AgentCommon` and the log-std
    bounds (`log_std_min`, `log_std_max`)."""
    actor = TanhGaussianActor(action_size, tuple(cfg.actor_hidden), cfg.activation, cfg.log_std_min, cfg.log_std_max,
                              cfg.compute_dtype)
    critic = make_critic_ensemble(n_critics, critic_outputs, tuple(cfg.critic_hidden), cfg.activation,
                                  cfg.critic_layer_norm, cfg.compute_dtype)
    return TanhGaussianNetworks(actor, critic)
