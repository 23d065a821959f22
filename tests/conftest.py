"""Shared test set-up: the toy envs are registered under names the CLI can use, and one persistent JAX
compilation cache serves the whole session.

The cache is a fresh temporary directory (removed at the end of the session), so nothing from ~/.cache or an
earlier session is loaded: the first compile of each program in a session is a real one, and a program compiled
again (same shapes, same config, same XLA flags) by a later test is loaded instead. It is on in this process
before anything compiles, and two variables point every JAX process the tests start at it:
`TQC_JAX_COMPILE_CACHE` (the CLI's `--compile-cache auto`, the default) and `JAX_COMPILATION_CACHE_DIR` (any
other script). `TQC_JAX_COMPILE_CACHE=off python -m pytest ...` runs every test with fresh compiles instead.
No test asserts on how long a compile takes.
"""

import os
import shutil
import tempfile

_OWNED_CACHE = None
if os.environ.get("TQC_JAX_COMPILE_CACHE") != "off":
    if os.environ.get("TQC_JAX_TEST_SESSION_CACHE"):  # a process started by the tests: its session's directory
        _cache = os.environ["TQC_JAX_TEST_SESSION_CACHE"]
    else:
        _cache = _OWNED_CACHE = tempfile.mkdtemp(prefix="tqc-jax-test-xla-")
    os.environ["TQC_JAX_TEST_SESSION_CACHE"] = os.environ["TQC_JAX_COMPILE_CACHE"] = _cache
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache

import envs  # noqa: E402, F401  - sets the CPU XLA flag before jax starts
from envs.registry import register  # noqa: E402
from tqc_platform import enable_compile_cache  # noqa: E402

register("toy_counting", "toy_envs", "CountingEnv")
register("toy_point_goal", "toy_envs", "PointGoalEnv")
register("toy_nan", "toy_envs", "CountingEnv", nan_at=4)

if os.environ.get("TQC_JAX_COMPILE_CACHE") != "off":
    enable_compile_cache(os.environ["TQC_JAX_COMPILE_CACHE"])


def pytest_sessionfinish(session, exitstatus):
    if _OWNED_CACHE is not None:
        shutil.rmtree(_OWNED_CACHE, ignore_errors=True)
