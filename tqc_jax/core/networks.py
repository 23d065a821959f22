"""Actor and critic networks.

* `TanhGaussianActor`: MLP -> (mean, log_std), log_std clamped; actions a = tanh(u), u ~ N(mean, std),
  with the exact log-density of the squashed sample (change of variables through tanh).
* `QuantileCritic`: MLP on [obs, action] -> N quantile atoms.
* `CriticEnsemble`: `nn.vmap` of one `QuantileCritic` over a leading parameter axis. The number of
  critics is the size of that axis and nothing else; `apply` returns `(n_critics, batch, n_quantiles)`.

`compute_dtype` ("float32" or "bfloat16") is what the MLPs compute in; params are always float32
(`param_dtype`) and every module returns float32, so losses and targets are computed in float32.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from tqc_jax.core.options import ACTIVATIONS, COMPUTE_DTYPES

_ACTIVATIONS: dict[str, Callable] = {"relu": nn.relu, "elu": nn.elu, "gelu": nn.gelu, "silu": nn.silu, "tanh": jnp.tanh}
assert tuple(_ACTIVATIONS) == ACTIVATIONS, "networks and config must name the same activations"


def module_dtype(compute_dtype: str):
    """flax's `dtype=` for a compute dtype name: None (the module default, float32 here) or jnp.bfloat16."""
    if compute_dtype not in COMPUTE_DTYPES:
        raise ValueError(f"unknown compute dtype {compute_dtype!r}; valid: {', '.join(COMPUTE_DTYPES)}")
    return None if compute_dtype == "float32" else jnp.bfloat16


def to_float32(x: jax.Array) -> jax.Array:
    return x if x.dtype == jnp.float32 else x.astype(jnp.float32)


def activation(name: str) -> Callable:
    if name not in _ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; valid: {', '.join(sorted(_ACTIVATIONS))}")
    return _ACTIVATIONS[name]


class MLP(nn.Module):
    hidden: Sequence[int]
    out: int
    act: str = "relu"
    layer_norm: bool = False
    compute_dtype: str = "float32"

    @nn.compact
    def __call__(self, x):
        f = activation(self.act)
        dtype = module_dtype(self.compute_dtype)
        for h in self.hidden:
            x = nn.Dense(h, dtype=dtype, param_dtype=jnp.float32)(x)
            if self.layer_norm:
                x = nn.LayerNorm(dtype=dtype, param_dtype=jnp.float32)(x)
            x = f(x)
        return to_float32(nn.Dense(self.out, dtype=dtype, param_dtype=jnp.float32)(x))


def tanh_log_det(u: jax.Array) -> jax.Array:
    """log|d tanh(u)/du| = log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), summed over the last axis.

    The softplus form is exact and stays finite for large |u| (1 - tanh^2 underflows to 0 in float32)."""
    return jnp.sum(2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u)), axis=-1)


def gaussian_log_prob(u: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    z = (u - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * math.log(2.0 * math.pi), axis=-1)


class TanhGaussianActor(nn.Module):
    action_size: int
    hidden: Sequence[int] = (256, 256)
    act: str = "relu"
    log_std_min: float = -20.0
    log_std_max: float = 2.0
    compute_dtype: str = "float32"

    @nn.compact
    def __call__(self, obs):
        out = MLP(self.hidden, 2 * self.action_size, self.act, compute_dtype=self.compute_dtype)(obs)
        mean, log_std = jnp.split(out, 2, axis=-1)
        log_std = jnp.clip(log_std, self.log_std_min, self.log_std_max)
        return mean, log_std


def sample_action(mean: jax.Array, log_std: jax.Array, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Reparameterised sample a = tanh(mean + std * eps) and its exact log-density log pi(a|s)."""
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
    log_prob = gaussian_log_prob(u, mean, log_std) - tanh_log_det(u)
    return jnp.tanh(u), log_prob


def deterministic_action(mean: jax.Array) -> jax.Array:
    return jnp.tanh(mean)


class QuantileCritic(nn.Module):
    n_quantiles: int
    hidden: Sequence[int] = (256, 256)
    act: str = "relu"
    layer_norm: bool = False
    compute_dtype: str = "float32"

    @nn.compact
    def __call__(self, obs, action):
        return MLP(self.hidden, self.n_quantiles, self.act, self.layer_norm, self.compute_dtype)(
            jnp.concatenate([obs, action], axis=-1))


def make_critic_ensemble(
    n_critics: int, n_quantiles: int, hidden: Sequence[int] = (256, 256), act: str = "relu", layer_norm: bool = False,
    compute_dtype: str = "float32",
) -> nn.Module:
    """One `QuantileCritic` vmapped over a leading params axis of size `n_critics` (independent inits)."""
    ensemble = nn.vmap(
        QuantileCritic,
        variable_axes={"params": 0},
        split_rngs={"params": True},
        in_axes=None,
        out_axes=0,
        axis_size=n_critics,
    )
    return ensemble(n_quantiles=n_quantiles, hidden=tuple(hidden), act=act, layer_norm=layer_norm,
                    compute_dtype=compute_dtype)


def ensemble_size(critic_params) -> int:
    """Number of critics, read from the leading axis of the ensemble params."""
    return int(jax.tree_util.tree_leaves(critic_params)[0].shape[0])
