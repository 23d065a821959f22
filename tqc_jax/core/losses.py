"""TQC's losses as pure functions (Kuznetsov et al., 2020; conventions of the authors' code).

Shapes: B batch, C critics, N atoms per critic, M = C (N - d) kept target atoms.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from tqc_jax.core.options import TRUNCATIONS


def huber(delta: jax.Array, kappa: float = 1.0) -> jax.Array:
    """Huber function with threshold kappa: delta^2/2 for |delta| <= kappa, kappa (|delta| - kappa/2) beyond.

    Not divided by kappa (with the default kappa = 1 this is the authors' and sb3-contrib's function)."""
    a = jnp.abs(delta)
    return jnp.where(a <= kappa, 0.5 * delta**2, kappa * (a - 0.5 * kappa))


def quantile_midpoints(n: int, dtype=jnp.float32) -> jax.Array:
    """tau_j = (j + 1/2) / N for j = 0..N-1."""
    return (jnp.arange(n, dtype=dtype) + 0.5) / n


def quantile_huber_loss(pred: jax.Array, target: jax.Array, kappa: float = 1.0) -> jax.Array:
    """Quantile Huber loss between predicted atoms `pred` (B, C, N) and target samples `target` (B, M).

    delta = target - pred for every (batch, critic, quantile, target) quadruple; each term is
    |tau_j - 1{delta < 0}| * huber(delta, kappa), and the loss is the **mean over all quadruples**.
    The target is treated as a constant (no gradient flows into it).
    """
    if pred.ndim != 3 or target.ndim != 2 or pred.shape[0] != target.shape[0]:
        raise ValueError(f"quantile_huber_loss wants pred (B, C, N) and target (B, M); got {pred.shape} and {target.shape}")
    target = jax.lax.stop_gradient(target)
    tau = quantile_midpoints(pred.shape[-1], pred.dtype)
    delta = target[:, None, None, :] - pred[:, :, :, None]  # (B, C, N, M)
    weight = jnp.abs(tau[None, None, :, None] - (delta < 0).astype(pred.dtype))
    return jnp.mean(weight * huber(delta, kappa))


def truncated_target_atoms(next_atoms: jax.Array, drop_per_critic: int, method: str = "sort") -> jax.Array:
    """Pool the atoms of all critics and drop the largest `drop_per_critic * C`.

    next_atoms (B, C, N) -> (B, C * (N - d)), ascending. `method`: "sort" sorts the pooled atoms and slices;
    "top_k" takes the C * (N - d) smallest with `jax.lax.top_k` of the negated atoms (no full sort; the
    same values in the same ascending order, since -(-x) == x exactly in floating point). The quantile loss
    is a mean over every (pred, target) pair, so it would not depend on the kept atoms' order anyway.
    """
    b, c, n = next_atoms.shape
    if not 0 <= drop_per_critic < n:
        raise ValueError(f"drop_per_critic must be in [0, {n}) for {n} atoms per critic, got {drop_per_critic}")
    if method not in TRUNCATIONS:
        raise ValueError(f"truncation method must be one of {', '.join(TRUNCATIONS)}, got {method!r}")
    pooled = next_atoms.reshape(b, c * n)
    kept = c * (n - drop_per_critic)
    if method == "top_k":
        return -jax.lax.top_k(-pooled, kept)[0]
    return jnp.sort(pooled, axis=-1)[:, :kept]


def truncation_mask(n_critics: int, n_atoms: int, drop_per_critic) -> jax.Array:
    """(C N,) bool: True for the C (N - d) smallest of the C N sorted pooled atoms, the ones
    `truncated_target_atoms` keeps. `drop_per_critic` may be a traced integer (a hyperparameter that varies over
    the runs of one vmapped program): the mask has the same shape for every d, the slice does not."""
    return jnp.arange(n_critics * n_atoms) < n_critics * (n_atoms - drop_per_critic)


def sorted_pooled_atoms(next_atoms: jax.Array) -> jax.Array:
    """next_atoms (B, C, N) -> all C N atoms of all critics, sorted ascending: (B, C N). With
    `truncation_mask` this is `truncated_target_atoms` as a mask: the kept atoms are the same values at the
    same positions, the dropped ones stay in place (to be masked out of the loss and the statistics)."""
    b, c, n = next_atoms.shape
    return jnp.sort(next_atoms.reshape(b, c * n), axis=-1)


def masked_quantile_huber_loss(pred: jax.Array, target: jax.Array, mask: jax.Array, kappa: float = 1.0) -> jax.Array:
    """`quantile_huber_loss` over the target atoms where `mask` (M,) is True: the mean over every (batch, critic,
    quantile, kept target) quadruple. With the mask of `truncation_mask` and the target of `sorted_pooled_atoms`
    it is the loss of the sliced target, up to float rounding (a sum over M masked terms instead of the kept
    ones: the same terms, summed in another order)."""
    if pred.ndim != 3 or target.ndim != 2 or pred.shape[0] != target.shape[0] or mask.shape != target.shape[-1:]:
        raise ValueError(f"masked_quantile_huber_loss wants pred (B, C, N), target (B, M) and mask (M,); got "
                         f"{pred.shape}, {target.shape} and {mask.shape}")
    target = jax.lax.stop_gradient(target)
    tau = quantile_midpoints(pred.shape[-1], pred.dtype)
    delta = target[:, None, None, :] - pred[:, :, :, None]  # (B, C, N, M)
    weight = jnp.abs(tau[None, None, :, None] - (delta < 0).astype(pred.dtype))
    terms = jnp.where(mask[None, None, None, :], weight * huber(delta, kappa), 0.0)
    count = pred.shape[0] * pred.shape[1] * pred.shape[2] * jnp.sum(mask)
    return jnp.sum(terms) / count.astype(pred.dtype)


def masked_mean(x: jax.Array, mask: jax.Array) -> jax.Array:
    """The mean of x (B, M) over the entries where `mask` (M,) is True."""
    return jnp.sum(jnp.where(mask, x, 0.0)) / (x.shape[0] * jnp.sum(mask)).astype(x.dtype)


def soft_truncation_weights(n_critics: int, n_atoms: int, drop_per_critic) -> jax.Array:
    """(C N,) float32 weights of the C N sorted pooled atoms for a fractional d (TQC's adaptive d,
    `tqc_jax.agents.tqc.adaptive`): w_j = clip(C (N - d) - j, 0, 1). The C (N - d) smallest atoms keep weight 1,
    the next one the fractional part, the rest 0: the number of atoms kept, sum(w) = C (N - d), moves linearly in
    d. Where C d is an integer (so at every integer d) the weights are exactly 0 and 1, `truncation_mask` as
    floats. `drop_per_critic` may be traced; it must lie in [0, N)."""
    kept = n_critics * (n_atoms - jnp.asarray(drop_per_critic, jnp.float32))
    return jnp.clip(kept - jnp.arange(n_critics * n_atoms, dtype=jnp.float32), 0.0, 1.0)


def weighted_quantile_huber_loss(pred: jax.Array, target: jax.Array, weights: jax.Array,
                                 kappa: float = 1.0) -> jax.Array:
    """`quantile_huber_loss` with target atom j weighted by `weights[j]` (M,): the sum of weight * term over every
    (batch, critic, quantile, target) quadruple divided by B C N sum(weights). With 0/1 weights (C d an integer in
    `soft_truncation_weights`) this is `masked_quantile_huber_loss` with the mask `weights > 0`, bit for bit:
    each term times 1.0 or 0.0 is the term or 0.0, summed in the same order, over the same count."""
    if pred.ndim != 3 or target.ndim != 2 or pred.shape[0] != target.shape[0] or weights.shape != target.shape[-1:]:
        raise ValueError(f"weighted_quantile_huber_loss wants pred (B, C, N), target (B, M) and weights (M,); got "
                         f"{pred.shape}, {target.shape} and {weights.shape}")
    target = jax.lax.stop_gradient(target)
    weights = jax.lax.stop_gradient(weights).astype(pred.dtype)
    tau = quantile_midpoints(pred.shape[-1], pred.dtype)
    delta = target[:, None, None, :] - pred[:, :, :, None]  # (B, C, N, M)
    weight = jnp.abs(tau[None, None, :, None] - (delta < 0).astype(pred.dtype))
    terms = weight * huber(delta, kappa) * weights[None, None, None, :]
    count = pred.shape[0] * pred.shape[1] * pred.shape[2] * jnp.sum(weights)
    return jnp.sum(terms) / count


def weighted_mean(x: jax.Array, weights: jax.Array) -> jax.Array:
    """The mean of x (B, M) with entry j weighted by `weights[j]` (M,): sum(w x) / (B sum(w)). With 0/1 weights
    and finite x this is `masked_mean` with the mask `weights > 0`, bit for bit."""
    return jnp.sum(x * weights) / (x.shape[0] * jnp.sum(weights))


def critic_target(
    reward: jax.Array,
    terminated: jax.Array,
    kept_atoms: jax.Array,
    next_log_prob: jax.Array,
    alpha: jax.Array,
    gamma,
) -> jax.Array:
    """y = r + gamma * (1 - terminated) * (z - alpha * log pi(a'|s')) for every kept atom z: (B, M).

    `gamma`: a float, or (B,) one discount per sample (gamma**k of an n-step return). Truncation (a time
    limit) is *not* an argument: the target bootstraps through it."""
    not_done = 1.0 - terminated
    return jax.lax.stop_gradient(
        reward[:, None] + (gamma * not_done)[:, None] * (kept_atoms - alpha * next_log_prob[:, None])
    )


def cvar(atoms: jax.Array, alpha: float) -> jax.Array:
    """CVaR_alpha of the pooled atoms: the mean of the smallest k = max(1, round(alpha * C * N)) atoms of all
    critics together (sorted), atoms (B, C, N) -> (B,).

    Each atom is a quantile at level (j + 1/2) / N of its critic, so the pooled, sorted atoms approximate the
    return's quantile function and this is the mean of its lower alpha tail (the expected return in the worst
    alpha fraction of outcomes). alpha = 1 is the mean of all atoms. `round` is Python's (halves to even).
    `alpha` is a static Python number in (0, 1]; anything else raises ValueError naming it.
    """
    ok = isinstance(alpha, (int, float)) and not isinstance(alpha, bool) and 0.0 < alpha <= 1.0
    if not ok:
        raise ValueError(f"cvar alpha must be a number in (0, 1], got {alpha!r}")
    if atoms.ndim != 3:
        raise ValueError(f"cvar wants atoms (B, C, N); got shape {atoms.shape}")
    b, c, n = atoms.shape
    k = max(1, round(alpha * c * n))
    pooled = jnp.sort(atoms.reshape(b, c * n), axis=-1)
    return jnp.mean(pooled[:, :k], axis=-1)


def actor_loss(alpha: jax.Array, log_prob: jax.Array, atoms: jax.Array, drop_per_critic: int = 0,
               truncation: str = "sort", risk_alpha: float = 1.0) -> jax.Array:
    """alpha * log pi(a|s) - Q(s, a), averaged over the batch, a ~ pi freshly sampled.

    Q is the mean of **all** atoms of all current critics (`drop_per_critic=0`, the authors' code). With
    `drop_per_critic=d > 0` the actor sees the same truncated pool as the target (the largest d*C atoms
    dropped, by `truncation`), a variant of this project. With `risk_alpha < 1` Q is `cvar(atoms, risk_alpha)`
    instead, the mean of the lowest risk_alpha fraction of the pooled atoms (a risk-averse actor); it does not
    combine with `drop_per_critic > 0` (ValueError). atoms (B, C, N), log_prob (B,).
    """
    if risk_alpha != 1.0:
        if drop_per_critic:
            raise ValueError(f"actor_loss: risk_alpha={risk_alpha!r} < 1 does not combine with "
                             f"drop_per_critic={drop_per_critic}; use one of them")
        q = cvar(atoms, risk_alpha)
    elif drop_per_critic:
        q = jnp.mean(truncated_target_atoms(atoms, drop_per_critic, truncation), axis=-1)
    else:
        q = jnp.mean(atoms, axis=(1, 2))
    return jnp.mean(jax.lax.stop_gradient(alpha) * log_prob - q)


def temperature_loss(log_alpha: jax.Array, log_prob: jax.Array, target_entropy: float) -> jax.Array:
    """-log(alpha) * mean(log pi + target_entropy): alpha grows while the entropy is below target."""
    return -log_alpha * jnp.mean(jax.lax.stop_gradient(log_prob + target_entropy))


# --------------------------------------------------------------------------------------------------
# Baselines (SAC, TD3, DDPG): scalar critics. q has shape (B, C) for C critics.


def min_q_target(
    reward: jax.Array,
    terminated: jax.Array,
    next_q: jax.Array,
    next_log_prob: jax.Array | None,
    alpha: jax.Array | float,
    gamma,
) -> jax.Array:
    """Clipped double-Q target y = r + gamma (1 - terminated) (min_i Q_i(s', a') - alpha log pi(a'|s')): (B,).
    `gamma`: a float, or (B,) one discount per sample (gamma**k of an n-step return).

    SAC passes the sampled a' and its log-density; TD3 passes the smoothed target action and
    `next_log_prob=None`; DDPG passes its single critic (C = 1, the min is the identity)."""
    soft = jnp.min(next_q, axis=-1)
    if next_log_prob is not None:
        soft = soft - alpha * next_log_prob
    return jax.lax.stop_gradient(reward + gamma * (1.0 - terminated) * soft)


def mse_critic_loss(q: jax.Array, target: jax.Array) -> jax.Array:
    """Sum over critics of 0.5 * mean over the batch of (Q_i - y)^2 (the sb3 / authors' SAC convention). q (B, C)."""
    target = jax.lax.stop_gradient(target)
    return 0.5 * jnp.sum(jnp.mean((q - target[:, None]) ** 2, axis=0))


def smoothed_target_action(target_action: jax.Array, noise: jax.Array, noise_clip: float) -> jax.Array:
    """TD3's target policy smoothing: clip(a' + clip(noise, -c, c), -1, 1)."""
    return jnp.clip(target_action + jnp.clip(noise, -noise_clip, noise_clip), -1.0, 1.0)
