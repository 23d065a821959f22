"""Comparing two different compiled programs that compute the same numbers (docs/EXACT_AND_CLOSE.md).

Exact float equality is asserted only where the same program runs on the same inputs. Two different programs
(one jitted whole run against chunk by chunk, a value given at run time against a constant, vmapped against
alone, shard_map on one device against plain jit, an in-program evaluation against a separate rollout) may
fuse, contract (FMA) and vectorise their float32 arithmetic differently, and the vector width is the CPU's
(AVX-512, AVX2, SSE4.2: a sum in another order). There integer and boolean leaves (keys, counters, indices,
episode ids) are still compared exactly: integer arithmetic is exact in any program. Float leaves are compared
to a tolerance whose reason is given here or at the call.
"""

from __future__ import annotations

from typing import Any, Mapping

import jax
import numpy as np

# Two programs of the same short training run (a few hundred env steps, ~100 updates, tests/tiny.py sizes).
# Measured on test_make_train's run compiled for SSE4.2 and for AVX2 (one machine, two builds of the same
# program: the widest difference between compilations we can produce here): the parameters differ by at most
# 3.6e-7 absolute, the normaliser's m2 (~150) by 1.5e-5 absolute (1e-7 relative), the metrics by 6e-8. Two
# programs built for one CPU differ less. These bounds leave a margin of ~30x (atol) and ~1000x (rtol).
RUN = dict(rtol=1e-4, atol=1e-5)


def leaves(tree: Any) -> list:
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(jax.device_get(tree))]


def assert_close(x, y, rtol: float, atol: float, what: str = "") -> None:
    """One array: exactly if it is not floating point (int, bool, uint32 keys), else to rtol/atol."""
    x, y = np.asarray(x), np.asarray(y)
    assert x.shape == y.shape and x.dtype == y.dtype, (what, x.shape, y.shape, x.dtype, y.dtype)
    if np.issubdtype(x.dtype, np.floating):
        np.testing.assert_allclose(x, y, rtol=rtol, atol=atol, err_msg=what)
    else:
        np.testing.assert_array_equal(x, y, err_msg=what)


def assert_trees_close(a: Any, b: Any, rtol: float, atol: float) -> None:
    """The same tree structure; every leaf by `assert_close`, named by its path when it fails."""
    a, b = jax.device_get(a), jax.device_get(b)
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
    for (path, x), y in zip(jax.tree_util.tree_flatten_with_path(a)[0], jax.tree_util.tree_leaves(b)):
        assert_close(x, y, rtol, atol, jax.tree_util.keystr(path))


def assert_metrics_close(a: Mapping[str, Any], b: Mapping[str, Any], rtol: float, atol: float,
                         what: str = "") -> None:
    """Two dicts of scalar metrics: the same keys, each value to rtol/atol (NaN equal to NaN)."""
    assert sorted(a) == sorted(b), (what, sorted(a), sorted(b))
    for k in a:
        np.testing.assert_allclose(np.float64(a[k]), np.float64(b[k]), rtol=rtol, atol=atol, err_msg=f"{what} {k}")
