"""What every agent shares: the `Batch` of network inputs, the G-update scan, the device average, the
optimiser step, the scalar-critic read-out, and `ActorCritic`, the static parts of an agent with an actor and a
critic ensemble made by the network factory it names (`tqc_jax.agents.networks`; TQC, SAC, TD3, DDPG), and the
Polyak step of its targets.

Hyperparameters as values: an `ActorCritic` reads its learning rates, tau and gamma (and what a subclass adds to
`HPARAMS`, e.g. TQC's d) through `hparam(name)`: from its config (Python numbers, compiled in as constants: the
default) or, in the copy `with_hparams(values)` returns, from `values`, arrays that may be traced, so that runs
that differ only in these values train as one vmapped program (`tqc_jax.training.programs.HParamTrainer`).
`hparam_values(cfg)` is the host-side pytree of a config's values (float32, int32 for counts)."""

from __future__ import annotations

import copy
from typing import Any, Dict, Mapping, NamedTuple, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from tqc_jax.agents.networks import tanh_gaussian_networks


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


def polyak(new, old, tau, keep):
    """tau * new + keep * old, leaf by leaf, with keep = 1 - tau given (optax's `incremental_update` with
    step size tau computes the same from Python numbers; given as a value, 1 - tau is rounded once, on the host,
    exactly as the constant is)."""
    return jax.tree_util.tree_map(lambda n, o: tau * n + keep * o, new, old)


def scalar_q(critic, critic_params, obs: jax.Array, action: jax.Array) -> jax.Array:
    """(B, C) Q values of an ensemble of C one-output critics (`networks.make_critic_ensemble(C, 1, ...)`)
    at normalised inputs."""
    return jnp.swapaxes(critic.apply(critic_params, obs, action)[..., 0], 0, 1)


class ActorCritic:
    """The static parts (config, sizes, networks, optimisers) of an agent with an actor and an ensemble of
    `n_critics` critics with `critic_outputs` outputs each, both trained with Adam.

    The networks come from the factory the agent names, `network_factory` (a class attribute, or the constructor
    argument of that name): `network_factory(cfg, action_size, n_critics, critic_outputs)` returns a
    `tqc_jax.agents.networks.Networks` (actor, critic, the deterministic `inference` the policy export runs, and
    what the export writes); the built-in one is `tanh_gaussian_networks` (a `TanhGaussianActor` whose tanh(mean)
    is the deterministic action). A subclass lists its metric names in `METRICS` and defines `init`, `act`,
    `update` and `q_estimates` (`tqc_jax.agents.protocol.Agent`).

    `HPARAMS` names the config fields that may vary over the runs of one vmapped program (see the module
    docstring); a subclass adds its own and reads every one of them through `hparam`."""

    METRICS: Tuple[str, ...] = ()
    HPARAMS: Tuple[str, ...] = ("actor_lr", "critic_lr", "tau", "gamma")
    INTEGER_HPARAMS: Tuple[str, ...] = ()  # those of `HPARAMS` that are counts (int32 values)
    network_factory = staticmethod(tanh_gaussian_networks)
    hparams: Mapping[str, Any] | None = None  # set in the copy `with_hparams` returns

    def __init__(self, cfg, obs_size: int, action_size: int, n_critics: int, critic_outputs: int,
                 axis_name: str | None = None, network_factory=None):
        self.cfg = cfg
        self.axis_name = axis_name  # set under shard_map: gradients and metrics are averaged over this axis
        self.obs_size = int(obs_size)
        self.action_size = int(action_size)
        factory = self.network_factory if network_factory is None else network_factory
        self.networks = factory(cfg, self.action_size, n_critics, critic_outputs)
        self.actor = self.networks.actor
        self.critic = self.networks.critic
        self.make_optimisers()

    # ------------------------------------------------------------------------------- hyperparameters
    def make_optimisers(self) -> None:
        """The Adam optimisers at this agent's learning rates (`hparam`). A subclass with more adds its own."""
        self.actor_tx = optax.adam(self.hparam("actor_lr"))
        self.critic_tx = optax.adam(self.hparam("critic_lr"))

    def hparam(self, name: str):
        """The value of hyperparameter `name`: the bound value (`with_hparams`) or the config's number."""
        return getattr(self.cfg, name) if self.hparams is None else self.hparams[name]

    def polyak_rates(self):
        """(tau, 1 - tau) of the target networks' Polyak step, 1 - tau computed on the host either way."""
        if self.hparams is None:
            return self.cfg.tau, 1.0 - self.cfg.tau
        return self.hparams["tau"], self.hparams["keep"]

    @classmethod
    def hparam_values(cls, cfg) -> Dict[str, np.ndarray]:
        """The `HPARAMS` of `cfg` as host arrays, float32 (int32 for integer fields), plus "keep" = 1 - tau
        (rounded once from the Python number, as the constant of the default path is)."""
        values = {n: np.asarray(getattr(cfg, n), np.int32 if n in cls.INTEGER_HPARAMS else np.float32)
                  for n in cls.HPARAMS}
        values["keep"] = np.asarray(1.0 - cfg.tau, np.float32)
        return values

    def check_hparam_settings(self, values) -> None:
        """Raises `tqc_platform.errors.InputValueError` where the settings `values` (a list of `hparam_values`
        pytrees, one per setting of one vmapped program) vary a value this agent cannot take as one; every value
        can here."""

    def with_hparams(self, values: Mapping[str, Any]) -> "ActorCritic":
        """A copy of this agent that reads its `HPARAMS` from `values` (arrays, traced where they vary over
        vmapped runs; the keys of `hparam_values`), its optimisers rebuilt at those learning rates. Adam's state
        does not depend on the learning rate, so the agent state (and a checkpoint of it) is the same."""
        missing = sorted((set(self.HPARAMS) | {"keep"}) - set(values))
        if missing:
            raise ValueError(f"with_hparams: values for {', '.join(missing)} are missing (got {sorted(values)})")
        bound = copy.copy(self)
        bound.hparams = dict(values)
        bound.make_optimisers()
        return bound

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
