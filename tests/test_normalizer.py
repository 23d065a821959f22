import jax.numpy as jnp
import numpy as np

from tqc_jax.core.normalizer import RunningNorm


def test_running_stats_match_numpy_over_uneven_batches():
    rng = np.random.default_rng(0)
    chunks = [rng.normal(3.0, 2.0, size=(n, 4)) * np.array([1, 10, 0.1, 1]) for n in (1, 7, 256, 3, 1000)]
    norm = RunningNorm.create(4, clip=100.0, eps=1e-8)
    for c in chunks:
        norm = norm.update(jnp.asarray(c, jnp.float32))
    allx = np.concatenate(chunks)
    assert float(norm.count) == len(allx)
    np.testing.assert_allclose(norm.mean, allx.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(norm.var, allx.var(0), rtol=1e-4)
    x = rng.normal(size=(5, 4))
    np.testing.assert_allclose(norm.normalize(jnp.asarray(x, jnp.float32)), (x - allx.mean(0)) / allx.std(0), rtol=1e-3, atol=1e-4)


def test_clip_eps_and_disabled():
    norm = RunningNorm.create(2, clip=5.0, eps=0.01).update(jnp.array([[1.0, 0.0], [1.0, 2.0]]))
    # dim 0 has zero variance -> std floored at eps = 0.01; (3 - 1) / 0.01 = 200 -> clipped to 5
    # dim 1: mean 1, std 1 -> (3 - 1) / 1 = 2
    np.testing.assert_allclose(norm.normalize(jnp.array([3.0, 3.0])), [5.0, 2.0])
    off = RunningNorm.create(2, enabled=False)
    assert off.update(jnp.ones((3, 2))) is off
    np.testing.assert_array_equal(off.normalize(jnp.array([7.0, -9.0])), [7.0, -9.0])


def test_leading_axes_are_flattened():
    x = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    norm = RunningNorm.create(4).update(jnp.asarray(x))
    np.testing.assert_allclose(norm.mean, x.reshape(-1, 4).mean(0))
