"""TQC's d adapted during training: the rule of Dorka et al.'s adaptively calibrated critics (ACC, "Adaptively
Calibrated Critic Estimates for Deep Reinforcement Learning", 2021; their TQC code, Nicolinho/ACC), on device.

d (beta in the paper) is a continuous number of atoms dropped per critic in [0, d_max]. The critics' target
keeps the C (N - d) smallest of the C N sorted pooled atoms, the last one fractionally
(`losses.soft_truncation_weights`; ACC rounds C d to whole atoms instead: the two agree wherever C d is an
integer). d moves by the gap between the critics' Q and discounted Monte-Carlo returns G of the training
episodes' own state-action pairs (`tqc_jax.training.returns`, tracked by the loop as the envs step):

    g     = mean over the pairs finished since the last update of (Q(s, a) - G)
    scale = |g| at the first update, then (1 - rate) scale + rate |g|        (rate: `drop_gap_rate`)
    d     = clip(d + lr g / (scale + 1e-8), 0, d_max)                         (lr: `drop_lr`)

That is ACC's update: their SGD step on the loss d (G - Q) / scale with the running mean of |mean G - mean Q|
updated first (Q too high: d grows, more of the top is dropped; too low: d shrinks). Q is the mean of all atoms of
the current critics (as ACC, the actor's Q), at the time the pair finishes. G sums rewards only (no entropy
terms), as ACC's; where a pair's tail is owed (time limit, horizon) G adds gamma^k times the current critics'
mean atom at (s_T, a ~ pi(s_T)). An update is made once at least `drop_every` env steps (all envs) have passed
since the last one and pairs have finished since (ACC: every 1000 env steps, after an episode ended), and only
once the updates have started (after `learning_starts`; ACC waits 25,000 env steps, 20,000 after its learning
starts: not copied). ACC uses the pairs of the last ~5000 transitions at every update (overlapping windows);
here each finished pair counts once, in the next update.

Under data parallelism the sums over the pairs are summed over the devices, so every device makes the same
update; the state (`DropCalibration`) lives in the agent state, so checkpoints keep it and a resumed run goes on
from it.
"""

from __future__ import annotations

from typing import Dict, Optional

import jax
import jax.numpy as jnp
from flax import struct

EPS = 1e-8  # ACC's guard of the normaliser
METRICS = ("drop_per_critic_adaptive", "q_mc_gap", "q_mc_gap_scale", "q_mc_pairs")


class DropCalibration(struct.PyTreeNode):
    """The adaptive d and its bookkeeping, every leaf a () scalar."""

    drop: jax.Array  # float32: d, atoms dropped per critic
    gap_scale: jax.Array  # float32: the running mean of |g|
    updates: jax.Array  # int32: the updates of d so far
    gap: jax.Array  # float32: g of the latest update (0 before the first)
    pairs: jax.Array  # float32: the pairs that g of the latest update averaged
    gap_sum: jax.Array  # float32: sum of Q - G over the pairs finished since the latest update
    gap_count: jax.Array  # float32: how many
    last_update: jax.Array  # int32: the env step of the latest update (0 before the first)

    @classmethod
    def create(cls, drop: float) -> "DropCalibration":
        f, i = (lambda v: jnp.asarray(v, jnp.float32)), (lambda v: jnp.asarray(v, jnp.int32))  # noqa: E731
        return cls(drop=f(drop), gap_scale=f(0.0), updates=i(0), gap=f(0.0), pairs=f(0.0), gap_sum=f(0.0),
                   gap_count=f(0.0), last_update=i(0))

    def metrics(self) -> Dict[str, jax.Array]:
        """The values logged with every update (`METRICS`)."""
        return dict(zip(METRICS, (self.drop, self.gap, self.gap_scale, self.pairs)))


def accumulate(cal: DropCalibration, gaps: jax.Array, weight: jax.Array,
               axis_name: Optional[str] = None) -> DropCalibration:
    """The finished pairs' Q - G (`gaps`, where `weight` is 1) added to the sums since the latest update; summed
    over the data-parallel axis `axis_name` too (None: one device)."""
    total = jnp.sum(jnp.where(weight > 0, gaps, 0.0))
    count = jnp.sum(weight)
    if axis_name is not None:
        total, count = jax.lax.psum((total, count), axis_name)
    return cal.replace(gap_sum=cal.gap_sum + total, gap_count=cal.gap_count + count)


def update(cal: DropCalibration, lr, rate, drop_max) -> DropCalibration:
    """ACC's update of d from the pairs summed since the latest one (see the module docstring), the sums reset.
    Call it only where `gap_count` > 0."""
    g = cal.gap_sum / cal.gap_count
    scale = jnp.where(cal.updates == 0, jnp.abs(g), (1.0 - rate) * cal.gap_scale + rate * jnp.abs(g))
    drop = jnp.clip(cal.drop + lr * g / (scale + EPS), 0.0, drop_max)
    return cal.replace(drop=drop, gap_scale=scale, updates=cal.updates + 1, gap=g, pairs=cal.gap_count,
                       gap_sum=jnp.zeros_like(cal.gap_sum), gap_count=jnp.zeros_like(cal.gap_count))


def step(cal: DropCalibration, gaps, weight, learning, env_steps, cfg, axis_name: Optional[str] = None):
    """One vector step: while `learning`, the finished pairs accumulated, and d updated where `cfg.drop_every` env
    steps have passed since the latest update (`env_steps`: the run's env steps now) and pairs are summed. `cfg`:
    the `TQCConfig` (drop_lr, drop_gap_rate, drop_max, drop_every)."""
    summed = accumulate(cal, gaps, weight, axis_name)
    due = (env_steps - cal.last_update >= cfg.drop_every) & (summed.gap_count > 0)
    safe = summed.replace(gap_count=jnp.where(due, summed.gap_count, 1.0))  # no 0/0 in the branch not taken
    updated = update(safe, cfg.drop_lr, cfg.drop_gap_rate, cfg.drop_max).replace(
        last_update=jnp.asarray(env_steps, jnp.int32))
    new = jax.tree_util.tree_map(lambda u, s: jnp.where(due, u, s), updated, summed)
    return jax.tree_util.tree_map(lambda n, o: jnp.where(learning, n, o), new, cal)
