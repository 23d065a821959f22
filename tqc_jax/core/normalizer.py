"""Running mean / standard deviation of the network inputs, updated on device.

Batches are merged with Chan et al.'s parallel update of (count, mean, M2), which is exact for any
batch sizes and, unlike running sums of x and x^2, does not lose precision as the count grows.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


class RunningNorm(struct.PyTreeNode):
    count: jax.Array  # () float32
    mean: jax.Array  # (D,)
    m2: jax.Array  # (D,) sum of squared deviations
    clip: float = struct.field(pytree_node=False, default=5.0)
    eps: float = struct.field(pytree_node=False, default=1e-2)  # floor of the std
    enabled: bool = struct.field(pytree_node=False, default=True)

    @classmethod
    def create(cls, size: int, clip: float = 5.0, eps: float = 1e-2, enabled: bool = True) -> "RunningNorm":
        return cls(
            count=jnp.zeros((), jnp.float32),
            mean=jnp.zeros((size,), jnp.float32),
            m2=jnp.zeros((size,), jnp.float32),
            clip=clip,
            eps=eps,
            enabled=enabled,
        )

    @property
    def var(self) -> jax.Array:
        return jnp.where(self.count > 0, self.m2 / jnp.maximum(self.count, 1.0), 1.0)

    @property
    def std(self) -> jax.Array:
        return jnp.maximum(jnp.sqrt(self.var), self.eps)

    def update(self, x: jax.Array, axis_name: str | None = None) -> "RunningNorm":
        """Merge the rows of `x` (..., D) into the statistics. A no-op when disabled.

        Under `shard_map` with `axis_name`, `x` is this device's share of the batch: the batch's count, mean
        and M2 are reduced over the axis first (two-pass: M2 about the global batch mean), so every device
        merges the same whole batch and the statistics stay identical on all devices."""
        if not self.enabled:
            return self
        x = x.reshape(-1, x.shape[-1]).astype(jnp.float32)
        n_b = jnp.asarray(x.shape[0], jnp.float32)
        if axis_name is None:
            mean_b = jnp.mean(x, axis=0)
            m2_b = jnp.sum((x - mean_b) ** 2, axis=0)
        else:
            n_b = jax.lax.psum(n_b, axis_name)
            mean_b = jax.lax.psum(jnp.sum(x, axis=0), axis_name) / n_b
            m2_b = jax.lax.psum(jnp.sum((x - mean_b) ** 2, axis=0), axis_name)
        total = self.count + n_b
        delta = mean_b - self.mean
        mean = self.mean + delta * (n_b / total)
        m2 = self.m2 + m2_b + delta**2 * (self.count * n_b / total)
        return self.replace(count=total, mean=mean, m2=m2)

    def normalize(self, x: jax.Array) -> jax.Array:
        if not self.enabled:
            return x
        return jnp.clip((x - self.mean) / self.std, -self.clip, self.clip)
