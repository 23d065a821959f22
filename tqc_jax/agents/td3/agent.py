"""TD3 (Fujimoto et al. 2018) and DDPG (Lillicrap et al. 2016) on the same networks, buffer, HER, loop, CLI
and checkpoints as TQC.

* TD3: a' = clip(mu'(s') + clip(N(0, sigma), -c, c), -1, 1), y = r + gamma (1 - terminated) min_i Q'_i(s', a');
  the critics step on (Q_i - y)^2; every `policy_delay` steps the actor steps on -Q_1(s, mu(s)) of the critics
  *after* this step's critic update (as in the authors' code: the critic's optimiser step comes first), and
  the target actor and critics move toward the new networks by Polyak averaging.
* DDPG: one critic, no target smoothing and no delay: y = r + gamma (1 - terminated) Q'(s', mu'(s')).

The actor is the built-in network factory's `TanhGaussianActor` (`tqc_jax.agents.networks`) with tanh(mean) as
the deterministic action (its log-std head is unused), so policy export and `load_policy` work unchanged;
exploration adds N(0, exploration_noise).
"""

from __future__ import annotations

from typing import Any, Dict

import jax
import jax.numpy as jnp
from flax import struct

from tqc_jax.agents.networks import tanh_gaussian_networks
from tqc_jax.core import losses
from tqc_jax.agents.common import (ActorCritic, Batch, bootstrap_discount, mean_over_devices, optimiser_step, own_copy,
                                   polyak, scalar_q)
from tqc_jax.core.normalizer import RunningNorm


class DeterministicState(struct.PyTreeNode):
    actor_params: Any
    target_actor_params: Any
    critic_params: Any
    target_critic_params: Any
    actor_opt: Any
    critic_opt: Any
    obs_norm: RunningNorm
    step: jax.Array


class TD3(ActorCritic):
    """TD3; `cfg` is a `tqc_jax.agents.td3.config.TD3Config`. DDPG is the special case of one critic, no smoothing
    and no delay (`DDPG` overrides `n_critics`, `smoothing` and `delay`)."""

    METRICS = ("critic_loss", "actor_loss", "q_mean", "target_mean")
    network_factory = staticmethod(tanh_gaussian_networks)  # tanh(mean) of a TanhGaussianActor is mu(s)

    def __init__(self, cfg, obs_size: int, action_size: int, axis_name: str | None = None):
        super().__init__(cfg, obs_size, action_size, self.n_critics(cfg), 1, axis_name)

    def n_critics(self, cfg) -> int:
        return cfg.n_critics

    def smoothing(self) -> tuple[float, float]:
        """(std, clip) of the target policy smoothing noise."""
        return self.cfg.target_noise, self.cfg.target_noise_clip

    def delay(self) -> int:
        return self.cfg.policy_delay

    def init(self, key, obs_norm: RunningNorm | None = None) -> DeterministicState:
        actor_params, critic_params = self.init_params(key)
        return DeterministicState(
            actor_params=actor_params, target_actor_params=own_copy(actor_params), critic_params=critic_params,
            target_critic_params=own_copy(critic_params), actor_opt=self.actor_tx.init(actor_params),
            critic_opt=self.critic_tx.init(critic_params),
            obs_norm=obs_norm if obs_norm is not None else RunningNorm.create(self.obs_size, enabled=False),
            step=jnp.zeros((), jnp.int32),
        )

    def mu(self, actor_params, obs) -> jax.Array:
        """The deterministic action tanh(mean) at normalised `obs`."""
        return jnp.tanh(self.actor.apply(actor_params, obs)[0])

    def q_values(self, critic_params, obs, action) -> jax.Array:
        """(B, C) scalar Q values of normalised inputs."""
        return scalar_q(self.critic, critic_params, obs, action)

    def q_estimates(self, state, obs, action) -> Dict[str, jax.Array]:
        """Q(s, a) of raw observations, (B,): the mean and the min over the critics."""
        q = self.q_values(state.critic_params, state.obs_norm.normalize(obs), action)
        return {"mean": jnp.mean(q, axis=-1), "min": jnp.min(q, axis=-1)}

    def act(self, state, obs, key=None, deterministic: bool = False):
        a = self.mu(state.actor_params, state.obs_norm.normalize(obs))
        if deterministic:
            return a
        return jnp.clip(a + self.cfg.exploration_noise * jax.random.normal(key, a.shape), -1.0, 1.0)

    def actor_loss(self, actor_params, critic_params, obs) -> jax.Array:
        """-mean Q_1(s, mu(s)) at normalised `obs`."""
        return -jnp.mean(self.q_values(critic_params, obs, self.mu(actor_params, obs))[:, 0])

    def update(self, state: DeterministicState, batch: Batch, key):
        cfg = self.cfg
        obs, next_obs = state.obs_norm.normalize(batch.obs), state.obs_norm.normalize(batch.next_obs)
        sigma, clip = self.smoothing()
        next_a = self.mu(state.target_actor_params, next_obs)
        if sigma > 0:
            next_a = losses.smoothed_target_action(next_a, sigma * jax.random.normal(key, next_a.shape), clip)
        next_q = self.q_values(state.target_critic_params, next_obs, next_a)
        target = losses.min_q_target(batch.reward, batch.terminated, next_q, None, 0.0,
                                     bootstrap_discount(batch, self.hparam("gamma")))

        def critic_loss_fn(p):
            q = self.q_values(p, obs, batch.action)
            return losses.mse_critic_loss(q, target), q

        (c_loss, q), c_grads = jax.value_and_grad(critic_loss_fn, has_aux=True)(state.critic_params)
        c_grads = mean_over_devices(c_grads, self.axis_name)
        critic_params, critic_opt = optimiser_step(self.critic_tx, c_grads, state.critic_opt, state.critic_params)
        # The actor's objective reads the critic just updated.
        a_loss, a_grads = jax.value_and_grad(self.actor_loss)(state.actor_params, critic_params, obs)
        a_grads = mean_over_devices(a_grads, self.axis_name)
        actor_new, actor_opt_new = optimiser_step(self.actor_tx, a_grads, state.actor_opt, state.actor_params)
        delayed = (state.step + 1) % self.delay() == 0  # actor and targets move every `policy_delay` steps

        def pick(new, old):
            return jax.tree_util.tree_map(lambda n, o: jnp.where(delayed, n, o), new, old)

        actor_params = pick(actor_new, state.actor_params)
        rates = self.polyak_rates()
        new = state.replace(
            actor_params=actor_params,
            actor_opt=pick(actor_opt_new, state.actor_opt),
            critic_params=critic_params,
            critic_opt=critic_opt,
            target_actor_params=pick(polyak(actor_params, state.target_actor_params, *rates), state.target_actor_params),
            target_critic_params=pick(polyak(critic_params, state.target_critic_params, *rates),
                                      state.target_critic_params),
            step=state.step + 1,
        )
        metrics = {"critic_loss": c_loss, "actor_loss": a_loss, "q_mean": jnp.mean(q), "target_mean": jnp.mean(target)}
        return new, mean_over_devices(metrics, self.axis_name)


class DDPG(TD3):
    """DDPG; `cfg` is a `tqc_jax.agents.td3.config.DDPGConfig`."""

    def n_critics(self, cfg) -> int:
        return 1

    def smoothing(self) -> tuple[float, float]:
        return 0.0, 0.0

    def delay(self) -> int:
        return 1
