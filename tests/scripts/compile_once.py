"""Turns the persistent compilation cache on in DIR and compiles one small function (the cache's one-second
threshold set to 0 so that it is written); prints the result. Usage: compile_once.py DIR
(tests/test_compile_cache.py runs it three times on one cache)."""

import sys

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import jax
import jax.numpy as jnp
from tqc_platform import enable_compile_cache

enable_compile_cache(sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
f = jax.jit(lambda x: jnp.tanh(x) * 3.0 + jnp.cos(x))
print(float(f(jnp.arange(4.0)).sum()))
