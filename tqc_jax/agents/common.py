"""What every agent shares: the `Batch` of network inputs, the G-update scan, the device average, the
optimiser step, the scalar-critic read-out, and `ActorCritic`, the static parts of an agent with a
`TanhGaussianActor` and a critic ensemble (TQC, SAC, TD3, DDPG)."""

from __future__ import annotations

from typing import Dict, NamedTuple, Optional, Tuple

import jax
import jax.numpy as jnp
import optax

from tqc_jax.core.networks import TanhGaussianActor, make_critic_ensemble


class Batch(NamedTuple):
    """Flat network inputs. obs/next_obs (B, D), action (B, A), reward/terminated (B,).

    `discount`: None (one-step transitions: the critic target bootstraps with the agent's gamma), or (B,) the
    factor of each sample's bootstrapped value, gamma**k for an n-step return of k steps (`bootstrap_discount`;
    a replay buffer with `buffer.n_step` > 1 sets it)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    terminated: jax.Array
    next_obs: jax.Array
    discount: Optional[jax.Array] = None


def bootstrap_discount(batch: Batch, gamma):
    """The factor of the bootstrapped value in a critic target: `gamma`, or the batch's per-sample discount."""
    return gamma if batch.discount is None else batch.discount


def mean_over_devices(tree, axis_name: str | None):
    """`lax.pmean` of every leaf over the data-parallel mesh axis; the identity when `axis_name` is None.

    Each device's loss is a mean over its equal share of the batch, so the mean of the devices' gradients is
    the gradient of the loss over the whole (global) batch."""
    return tree if axis_name is None else jax.lax.pmean(tree, axis_name)


def scan_updates(update, state, batches: Batch, key: jax.Array):
    """`lax.scan` of `update(state, batch, key)` over the leading axis of `batches`; metrics averaged."""
    g = batches.reward.shape[0]

    def body(s, xs):
        b, k = xs
        return update(s, b, k)

    state, metrics = jax.lax.scan(body, state, (batches, jax.random.split(key, g)))
    return state, jax.tree_util.tree_map(jnp.mean, metrics)


def optimiser_step(tx: optax.GradientTransformation, grads, opt_state, params):
    """(new params, new optimiser state) after one step of `tx` on `grads`."""
    updates, opt_state = tx.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state


def own_copy(tree):
    """A copy of every leaf in its own buffer: the loop donates the whole state, so a target network must
    not share its initial buffers with the network it tracks."""
    return jax.tree_util.tree_map(jnp.copy, tree)


def scalar_q(critic, critic_params, obs: jax.Array, action: jax.Array) -> jax.Array:
    """(B, C) Q values of an ensemble of C one-output critics (`networks.make_critic_ensemble(C, 1, ...)`)
    at normalised inputs."""
    return jnp.swapaxes(critic.apply(critic_params, obs, action)[..., 0], 0, 1)


class ActorCritic:
    """The static parts (config, sizes, modules, optimisers) of an agent with a `TanhGaussianActor` (whose
    tanh(mean) is the deterministic action the policy export writes) and an ensemble of `n_critics` critics
    with `critic_outputs` outputs each, both trained with Adam. A subclass lists its metric names in `METRICS`
    and defines `init`, `act`, `update` and `q_estimates` (`tqc_jax.agents.protocol.Agent`)."""

    METRICS: Tuple[str, ...] = ()

    def __init__(self, cfg, obs_size: int, action_size: int, n_critics: int, critic_outputs: int,
                 axis_name: str | None = None):
        self.cfg = cfg
        self.axis_name = axis_name  # set under shard_map: gradients and metrics are averaged over this axis
        self.obs_size = int(obs_size)
        self.action_size = int(action_size)
        self.actor = TanhGaussianActor(
            action_size, tuple(cfg.actor_hidden), cfg.activation, cfg.log_std_min, cfg.log_std_max, cfg.compute_dtype
        )
        self.critic = make_critic_ensemble(
            n_critics, critic_outputs, tuple(cfg.critic_hidden), cfg.activation, cfg.critic_layer_norm,
            cfg.compute_dtype,
        )
        self.actor_tx = optax.adam(cfg.actor_lr)
        self.critic_tx = optax.adam(cfg.critic_lr)

    def init_params(self, key: jax.Array):
        """(actor params, critic params), initialised from `key` at inputs of this agent's sizes."""
        k_actor, k_critic = jax.random.split(key)
        obs = jnp.zeros((1, self.obs_size), jnp.float32)
        act = jnp.zeros((1, self.action_size), jnp.float32)
        return self.actor.init(k_actor, obs), self.critic.init(k_critic, obs, act)

    def update_many(self, state, batches: Batch, key: jax.Array):
        """G sequential `update`s over batches stacked on a leading axis (G, B, ...), one `lax.scan`.

        Returns the final state and the metrics averaged over the G updates."""
        return scan_updates(self.update, state, batches, key)

    def metric_shapes(self) -> Dict[str, jax.ShapeDtypeStruct]:
        return {k: jax.ShapeDtypeStruct((), jnp.float32) for k in self.METRICS}
