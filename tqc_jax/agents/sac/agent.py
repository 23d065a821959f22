"""SAC (Haarnoja et al. 2018) on the same networks, buffer, HER, loop, CLI and checkpoints as TQC.

y = r + gamma (1 - terminated) (min_i Q'_i(s', a') - alpha log pi(a'|s')), a' ~ pi; the critics regress
on y (`losses.mse_critic_loss`); actor loss alpha log pi - min_i Q_i; automatic alpha toward the entropy
target. The scalar critics are TQC's vmapped ensemble with one output each; the step is `GaussianAgent`'s.
"""

from __future__ import annotations

from typing import Dict

import jax
import jax.numpy as jnp

from tqc_jax.agents.networks import tanh_gaussian_networks
from tqc_jax.core import losses
from tqc_jax.agents.common import bootstrap_discount, scalar_q
from tqc_jax.agents.gaussian import GaussianAgent, GaussianAgentState


class SACState(GaussianAgentState):
    """SAC's state: the fields of `GaussianAgentState` (its critics output one value each)."""


class SAC(GaussianAgent):
    """SAC; see the module docstring. `cfg` is a `tqc_jax.agents.sac.config.SACConfig`."""

    state_class = SACState
    network_factory = staticmethod(tanh_gaussian_networks)  # a TanhGaussianActor and one-output critics

    @staticmethod
    def critic_outputs(cfg) -> int:
        return 1

    def q_values(self, critic_params, obs, action) -> jax.Array:
        """(B, C) scalar Q values of normalised inputs."""
        return scalar_q(self.critic, critic_params, obs, action)

    def q_estimates(self, state, obs, action) -> Dict[str, jax.Array]:
        """Q(s, a) of raw observations, (B,): the mean and the min over the critics."""
        q = self.q_values(state.critic_params, state.obs_norm.normalize(obs), action)
        return {"mean": jnp.mean(q, axis=-1), "min": jnp.min(q, axis=-1)}

    def critic_target(self, state, batch, next_obs, next_action, next_log_prob, alpha):
        next_q = self.q_values(state.target_critic_params, next_obs, next_action)
        return losses.min_q_target(batch.reward, batch.terminated, next_q, next_log_prob, alpha,
                                   bootstrap_discount(batch, self.hparam("gamma")))

    def critic_loss(self, critic_params, obs, action, target):
        q = self.q_values(critic_params, obs, action)
        return losses.mse_critic_loss(q, target), q

    def actor_objective(self, critic_params, obs, action, log_prob, alpha):
        q = jnp.min(self.q_values(critic_params, obs, action), axis=-1)
        return jnp.mean(alpha * log_prob - q)
