"""The base of the agents with a tanh-Gaussian actor, critics with Polyak targets and a learned
temperature (TQC, SAC): their state, `init`, `act` and the whole update step except the critic's target,
the critic's loss and the actor's objective, which each subclass defines.

The step follows the authors' code of TQC (bayesgroup/tqc_pytorch): the critic, actor and temperature
losses are all computed from the parameters at the start of the step; then each is stepped with its own
Adam, and the target critics move toward the new critics by Polyak averaging.
"""

from __future__ import annotations

from typing import Any, Dict

import jax
import jax.numpy as jnp
import optax
from flax import struct

from tqc_jax.core import losses
from tqc_jax.agents.common import ActorCritic, Batch, mean_over_devices, optimiser_step, own_copy, polyak
from tqc_jax.core.networks import deterministic_action, sample_action
from tqc_jax.core.normalizer import RunningNorm


class GaussianAgentState(struct.PyTreeNode):
    """The state of an agent with a tanh-Gaussian actor, critics with targets and a learned temperature."""

    actor_params: Any
    critic_params: Any
    target_critic_params: Any
    log_alpha: jax.Array
    actor_opt: Any
    critic_opt: Any
    alpha_opt: Any
    obs_norm: RunningNorm
    step: jax.Array


class GaussianAgent(ActorCritic):
    """Holds the static parts (modules, optimisers, config); every method is a pure function of its arguments.

    A subclass sets `state_class` and `critic_outputs(cfg)` (outputs per critic) and defines `critic_target`,
    `critic_loss` and `actor_objective`; the config needs `n_critics` and the fields of
    `tqc_jax.config.GaussianActorCommon`."""

    METRICS = ("critic_loss", "actor_loss", "alpha_loss", "alpha", "entropy", "q_mean", "target_mean")
    HPARAMS = ActorCritic.HPARAMS + ("alpha_lr",)
    state_class = GaussianAgentState

    def __init__(self, cfg, obs_size: int, action_size: int, axis_name: str | None = None):
        super().__init__(cfg, obs_size, action_size, cfg.n_critics, self.critic_outputs(cfg), axis_name)
        self.target_entropy = float(-action_size if cfg.target_entropy is None else cfg.target_entropy)

    def make_optimisers(self) -> None:
        super().make_optimisers()
        self.alpha_tx = optax.adam(self.hparam("alpha_lr"))

    @staticmethod
    def critic_outputs(cfg) -> int:
        """Outputs per critic (atoms for TQC, 1 for SAC)."""
        raise NotImplementedError

    # ----------------------------------------------------------------------------------------- init
    def init(self, key: jax.Array, obs_norm: RunningNorm | None = None):
        actor_params, critic_params = self.init_params(key)
        log_alpha = jnp.asarray(jnp.log(self.cfg.init_alpha), jnp.float32)
        if obs_norm is None:
            obs_norm = RunningNorm.create(self.obs_size, enabled=False)
        return self.state_class(
            actor_params=actor_params,
            critic_params=critic_params,
            target_critic_params=own_copy(critic_params),
            log_alpha=log_alpha,
            actor_opt=self.actor_tx.init(actor_params),
            critic_opt=self.critic_tx.init(critic_params),
            alpha_opt=self.alpha_tx.init(log_alpha),
            obs_norm=obs_norm,
            step=jnp.zeros((), jnp.int32),
        )

    # ---------------------------------------------------------------------------------------- acting
    def act(self, state, obs: jax.Array, key: jax.Array | None = None, deterministic: bool = False):
        """Actions for raw (un-normalised) flat observations (..., D). Stochastic unless `deterministic`."""
        mean, log_std = self.actor.apply(state.actor_params, state.obs_norm.normalize(obs))
        if deterministic:
            return deterministic_action(mean)
        return sample_action(mean, log_std, key)[0]

    def sample(self, state, obs: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(a ~ pi(.|s), log pi(a|s)) for raw flat observations (..., D): actions (..., A), log-densities (...)."""
        mean, log_std = self.actor.apply(state.actor_params, state.obs_norm.normalize(obs))
        return sample_action(mean, log_std, key)

    # ------------------------------------------------------------------------------- what differs
    def critic_target(self, state, batch: Batch, next_obs, next_action, next_log_prob, alpha) -> jax.Array:
        """The critic's regression target from the target critics at (s', a' ~ pi) (normalised s')."""
        raise NotImplementedError

    def critic_loss(self, critic_params, obs, action, target) -> tuple[jax.Array, jax.Array]:
        """(loss, the critics' predictions) at normalised `obs` and the batch's actions."""
        raise NotImplementedError

    def actor_objective(self, critic_params, obs, action, log_prob, alpha) -> jax.Array:
        """The actor's loss for reparameterised actions a ~ pi(.|s) and their log-densities (normalised `obs`)."""
        raise NotImplementedError

    def target_mean(self, target: jax.Array) -> jax.Array:
        """The "target_mean" metric: the mean of the critic's target (TQC with a bound d: of its kept atoms)."""
        return jnp.mean(target)

    # ---------------------------------------------------------------------------------------- update
    def update(self, state, batch: Batch, key: jax.Array) -> tuple[Any, Dict[str, jax.Array]]:
        k_next, k_pi = jax.random.split(key)
        obs = state.obs_norm.normalize(batch.obs)
        next_obs = state.obs_norm.normalize(batch.next_obs)
        alpha = jnp.exp(state.log_alpha)

        mean_n, log_std_n = self.actor.apply(state.actor_params, next_obs)
        next_action, next_log_prob = sample_action(mean_n, log_std_n, k_next)
        target = self.critic_target(state, batch, next_obs, next_action, next_log_prob, alpha)

        def critic_loss_fn(params):
            return self.critic_loss(params, obs, batch.action, target)

        def actor_loss_fn(params):
            mean, log_std = self.actor.apply(params, obs)
            action, log_prob = sample_action(mean, log_std, k_pi)
            return self.actor_objective(state.critic_params, obs, action, log_prob, alpha), log_prob

        (critic_loss, pred), critic_grads = jax.value_and_grad(critic_loss_fn, has_aux=True)(state.critic_params)
        (actor_loss, log_prob), actor_grads = jax.value_and_grad(actor_loss_fn, has_aux=True)(state.actor_params)
        alpha_loss, alpha_grad = jax.value_and_grad(losses.temperature_loss)(
            state.log_alpha, log_prob, self.target_entropy
        )
        critic_grads, actor_grads, alpha_grad = mean_over_devices((critic_grads, actor_grads, alpha_grad), self.axis_name)

        critic_params, critic_opt = optimiser_step(self.critic_tx, critic_grads, state.critic_opt, state.critic_params)
        actor_params, actor_opt = optimiser_step(self.actor_tx, actor_grads, state.actor_opt, state.actor_params)
        log_alpha, alpha_opt = optimiser_step(self.alpha_tx, alpha_grad, state.alpha_opt, state.log_alpha)
        target_params = polyak(critic_params, state.target_critic_params, *self.polyak_rates())

        metrics = {"critic_loss": critic_loss, "actor_loss": actor_loss, "alpha_loss": alpha_loss, "alpha": alpha,
                   "entropy": -jnp.mean(log_prob), "q_mean": jnp.mean(pred), "target_mean": self.target_mean(target)}
        metrics = mean_over_devices(metrics, self.axis_name)
        new_state = state.replace(
            actor_params=actor_params,
            critic_params=critic_params,
            target_critic_params=target_params,
            log_alpha=log_alpha,
            actor_opt=actor_opt,
            critic_opt=critic_opt,
            alpha_opt=alpha_opt,
            step=state.step + 1,
        )
        return new_state, metrics
