"""TQC (Kuznetsov et al., 2020): an ensemble of C distributional critics with N quantile atoms each; the
critic target pools the atoms of the target critics at (s', a' ~ pi) and drops the largest d * C.

The step (`GaussianAgent.update`) follows the authors' code; what is TQC's own is below: the truncated
target, the quantile Huber loss and the actor's objective (the mean, or with `risk_alpha` < 1 the CVaR, of
the current critics' pooled atoms, minus the entropy term).
"""

from __future__ import annotations

from typing import Dict

import jax
import jax.numpy as jnp

from tqc_jax.agents.networks import tanh_gaussian_networks
from tqc_jax.core import losses
from tqc_jax.agents.common import bootstrap_discount
from tqc_jax.agents.gaussian import GaussianAgent, GaussianAgentState


class TQCState(GaussianAgentState):
    """TQC's state (its critics output N atoms each)."""


class TQC(GaussianAgent):
    """TQC; see the module docstring. `cfg` is a `tqc_jax.agents.tqc.config.TQCConfig`."""

    state_class = TQCState
    HPARAMS = GaussianAgent.HPARAMS + ("drop_per_critic",)
    INTEGER_HPARAMS = ("drop_per_critic",)
    network_factory = staticmethod(tanh_gaussian_networks)  # a TanhGaussianActor and critics of N atoms

    @staticmethod
    def critic_outputs(cfg) -> int:
        return cfg.n_quantiles

    def critic_atoms(self, state: TQCState, obs: jax.Array, action: jax.Array) -> jax.Array:
        """Current critics' atoms (n_critics, B, N) for raw observations."""
        return self.critic.apply(state.critic_params, state.obs_norm.normalize(obs), action)

    def q_estimates(self, state: TQCState, obs: jax.Array, action: jax.Array) -> Dict[str, jax.Array]:
        """Q(s, a) of raw observations, (B,): {"mean": the mean over all atoms of all critics}."""
        return {"mean": jnp.mean(self.critic_atoms(state, obs, action), axis=(0, 2))}

    def critic_target(self, state, batch, next_obs, next_action, next_log_prob, alpha):
        """Pooled atoms of the target critics at (s', a'), the largest d * C dropped: (B, C (N - d)). With d bound
        as a value (`with_hparams`), all C N sorted atoms, the dropped ones masked out by `critic_loss` and
        `target_mean` (`truncation_mask`): the shape then does not depend on d."""
        cfg = self.cfg
        next_atoms = jnp.swapaxes(self.critic.apply(state.target_critic_params, next_obs, next_action), 0, 1)
        if self.hparams is None:  # the default: the slice, d a Python number
            kept = losses.truncated_target_atoms(next_atoms, cfg.drop_per_critic, cfg.truncation)
        else:
            kept = losses.sorted_pooled_atoms(next_atoms)
        return losses.critic_target(batch.reward, batch.terminated, kept, next_log_prob, alpha,
                                    bootstrap_discount(batch, self.hparam("gamma")))

    def kept_mask(self) -> jax.Array:
        """(C N,) the target atoms kept at the bound d (`losses.truncation_mask`)."""
        return losses.truncation_mask(self.cfg.n_critics, self.cfg.n_quantiles, self.hparam("drop_per_critic"))

    def critic_loss(self, critic_params, obs, action, target):
        pred = jnp.swapaxes(self.critic.apply(critic_params, obs, action), 0, 1)  # (B, C, N)
        if self.hparams is None:
            return losses.quantile_huber_loss(pred, target, self.cfg.kappa), pred
        return losses.masked_quantile_huber_loss(pred, target, self.kept_mask(), self.cfg.kappa), pred

    def target_mean(self, target):
        return jnp.mean(target) if self.hparams is None else losses.masked_mean(target, self.kept_mask())

    def actor_objective(self, critic_params, obs, action, log_prob, alpha):
        cfg = self.cfg
        atoms = jnp.swapaxes(self.critic.apply(critic_params, obs, action), 0, 1)
        return losses.actor_loss(alpha, log_prob, atoms, cfg.actor_drop_per_critic, cfg.truncation, cfg.risk_alpha)
