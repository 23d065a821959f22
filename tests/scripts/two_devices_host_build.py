"""On two CPU devices, the Fetch env's MJX model and template data built on another device than the target
(`envs.fetch.env.device_model_and_data` with the host device taken to be device 1) are MJX's own
``put_model(m)`` / ``make_data(m)`` on device 0, leaf for leaf (bits, dtype, weak type, device, committed), and
their eager JAX ops ran on device 1: doing MJX's plain build on device 0 afterwards compiles them again, while a
second host build compiles nothing. Prints OK (tests/test_fetch_positions.py runs it)."""

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import envs  # noqa: F401  (the CPU XLA flag)
import jax
import numpy as np
from mujoco import mjx

from envs.fetch import env as fetch_env
from envs.fetch import model as fm
from compiles import count_compiles


def leaves(tree):
    return jax.tree_util.tree_flatten_with_path(tree)[0]


def main():
    dev0, dev1 = jax.devices()[:2]
    fetch_env.host_device = lambda: dev1  # the "host" is another device than MJX's default (device 0)
    m = fm.mjx_model("Push", fetch_env.DEFAULT_SOLVER_ITERATIONS, fetch_env.DEFAULT_LS_ITERATIONS)
    (model, data), first = count_compiles(lambda: fetch_env.device_model_and_data(m))
    _, again = count_compiles(lambda: fetch_env.device_model_and_data(m))
    (ref_model, ref_data), plain = count_compiles(lambda: (mjx.put_model(m), mjx.make_data(m)))
    assert first > 0 and again == 0 and plain > 0, (first, again, plain)  # the eager ops ran on device 1
    for got, want in ((model, ref_model), (data, ref_data)):
        assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
        for (path, a), (_, b) in zip(leaves(got), leaves(want)):
            name = jax.tree_util.keystr(path)
            assert isinstance(a, jax.Array) == isinstance(b, jax.Array), name
            if isinstance(b, jax.Array):
                assert a.devices() == b.devices() == {dev0}, name
                assert a.committed == b.committed and a.weak_type == b.weak_type, name
            assert np.asarray(a).dtype == np.asarray(b).dtype, name
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=name)
    print(f"compiles: host build {first}, again {again}, MJX's plain build after it {plain}")
    print("OK")


if __name__ == "__main__":
    main()
