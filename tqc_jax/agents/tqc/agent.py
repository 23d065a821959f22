"""TQC (Kuznetsov et al., 2020): an ensemble of C distributional critics with N quantile atoms each; the
critic target pools the atoms of the target critics at (s', a' ~ pi) and drops the largest d * C.

The step (`GaussianAgent.update`) follows the authors' code; what is TQC's own is below: the truncated
target, the quantile Huber loss and the actor's objective (the mean, or with `risk_alpha` < 1 the CVaR, of
the current critics' pooled atoms, minus the entropy term). With `adaptive_drop` d is a continuous value in
the state, moved by the loop's Monte-Carlo returns (`tqc_jax.agents.tqc.adaptive`, `return_request`, `calibrate`).
"""

from __future__ import annotations

import copy
from typing import Any, Dict, Optional

import jax
import jax.numpy as jnp
from flax import struct

from tqc_jax.agents.networks import tanh_gaussian_networks
from tqc_jax.agents.protocol import ReturnRequest
from tqc_jax.agents.tqc import adaptive
from tqc_jax.core import losses
from tqc_jax.agents.common import bootstrap_discount
from tqc_jax.agents.gaussian import GaussianAgent, GaussianAgentState
from tqc_platform.errors import InputValueError


class TQCState(GaussianAgentState):
    """TQC's state (its critics output N atoms each). `calibration`: the adaptive d (`adaptive.DropCalibration`)
    with `adaptive_drop`, else None (no leaves: the state of fixed d is unchanged)."""

    calibration: Any = struct.field(default=None)


class TQC(GaussianAgent):
    """TQC; see the module docstring. `cfg` is a `tqc_jax.agents.tqc.config.TQCConfig`."""

    state_class = TQCState
    HPARAMS = GaussianAgent.HPARAMS + ("drop_per_critic",)
    INTEGER_HPARAMS = ("drop_per_critic",)
    network_factory = staticmethod(tanh_gaussian_networks)  # a TanhGaussianActor and critics of N atoms

    kept_weights: Optional[jax.Array] = None  # the adaptive d's target weights, bound by `update`

    @staticmethod
    def critic_outputs(cfg) -> int:
        return cfg.n_quantiles

    def init(self, key: jax.Array, obs_norm=None) -> TQCState:
        state = super().init(key, obs_norm)
        if not self.cfg.adaptive_drop:
            return state
        start = self.cfg.drop_per_critic if self.cfg.drop_init is None else self.cfg.drop_init
        return state.replace(calibration=adaptive.DropCalibration.create(start))

    def metric_shapes(self) -> Dict[str, jax.ShapeDtypeStruct]:
        names = self.METRICS + (adaptive.METRICS if self.cfg.adaptive_drop else ())
        return {k: jax.ShapeDtypeStruct((), jnp.float32) for k in names}

    def check_hparam_settings(self, values) -> None:
        """The adaptive d starts from the config's value, so the settings of one program may not vary d."""
        ds = sorted({int(v["drop_per_critic"]) for v in values})
        if self.cfg.adaptive_drop and len(ds) > 1:
            raise InputValueError(f"drop_per_critic as a vmapped value ({', '.join(map(str, ds))}) with "
                                  f"--agent.adaptive-drop: the adaptive d starts from the config's; train each start "
                                  f"as its own program")

    # ------------------------------------------------------------------------------------ adaptive d
    def return_request(self) -> Optional[ReturnRequest]:
        """With `adaptive_drop`, the loop tracks Monte-Carlo returns of `drop_pairs` pairs per env, `drop_horizon`
        rewards at most (`tqc_jax.training.returns`); None otherwise."""
        cfg = self.cfg
        return ReturnRequest(cfg.drop_pairs, cfg.drop_horizon, self.hparam("gamma")) if cfg.adaptive_drop else None

    def calibrate(self, state: TQCState, finished, key: jax.Array, learning, env_steps) -> adaptive.DropCalibration:
        """The adaptive d after the pairs `finished` at this vector step (`returns.FinishedPairs`): their gaps
        Q - G with Q and the bootstrapped tails from the current critics (`adaptive.step`)."""
        e, k, d = finished.obs.shape
        q = self.q_estimates(state, finished.obs.reshape(e * k, d), finished.action.reshape(e * k, -1))["mean"]
        tail_action, _ = self.sample(state, finished.tail_obs, key)
        tail = self.q_estimates(state, finished.tail_obs, tail_action)["mean"]
        gaps = q.reshape(e, k) - (finished.ret + finished.tail_discount * tail[:, None])
        return adaptive.step(state.calibration, gaps, finished.weight, learning, env_steps, self.cfg, self.axis_name)

    def update(self, state: TQCState, batch, key: jax.Array):
        """`GaussianAgent.update`; with the adaptive d, its target weights bound from the state for this step and
        its values among the metrics."""
        if state.calibration is None:
            return super().update(state, batch, key)
        bound = copy.copy(self)
        bound.kept_weights = losses.soft_truncation_weights(self.cfg.n_critics, self.cfg.n_quantiles,
                                                            state.calibration.drop)
        new_state, metrics = GaussianAgent.update(bound, state, batch, key)
        return new_state, dict(metrics, **state.calibration.metrics())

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
        if self.hparams is None and self.kept_weights is None:  # the default: the slice, d a Python number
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
        if self.kept_weights is not None:
            return losses.weighted_quantile_huber_loss(pred, target, self.kept_weights, self.cfg.kappa), pred
        if self.hparams is None:
            return losses.quantile_huber_loss(pred, target, self.cfg.kappa), pred
        return losses.masked_quantile_huber_loss(pred, target, self.kept_mask(), self.cfg.kappa), pred

    def target_mean(self, target):
        if self.kept_weights is not None:
            return losses.weighted_mean(target, self.kept_weights)
        return jnp.mean(target) if self.hparams is None else losses.masked_mean(target, self.kept_mask())

    def actor_objective(self, critic_params, obs, action, log_prob, alpha):
        cfg = self.cfg
        atoms = jnp.swapaxes(self.critic.apply(critic_params, obs, action), 0, 1)
        return losses.actor_loss(alpha, log_prob, atoms, cfg.actor_drop_per_critic, cfg.truncation, cfg.risk_alpha)
