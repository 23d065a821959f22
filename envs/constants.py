"""Constants an env computes once with its own jitted code (e.g. the Fetch envs' setup state through the
position stage): `env_constant(fn, arg, key)` is ``fn(arg)`` as concrete arrays, also when first asked
for inside a trace (`jax.eval_shape`, `jax.jit`), where the caller bakes them into its program.

How it is computed, fastest first:

* from disk, when JAX's persistent compilation cache is on (``jax_compilation_cache_dir``, which
  ``--compile-cache`` sets): ``<that dir>/env-constants/<sha256>.npz``, keyed by `fn`'s source, `key` (the caller's
  bytes: the model and the input state), the jax/jaxlib/mujoco/mujoco-mjx versions and the backend and device
  kind (whose rounding the values carry). A file that does not match `arg`'s leaves is recomputed;
* else as ONE compiled program (`jax.jit(fn).lower(arg).compile()`), run on `arg`. A compiled executable
  called on concrete arrays runs at once, inside a trace too. Calling ``jax.jit(fn)`` under
  ``jax.ensure_compile_time_eval`` instead (what the Fetch envs did before) evaluates ``fn`` primitive
  by primitive, compiling hundreds of small programs: 43-57 s of a FetchPush run's start on a 2-core CPU,
  against ~25 s for the one program and ~0 s from the file (benchmarks/startup.py, docs/BENCHMARKS.md).
  Both give the same bits on the CPU (checked on FetchPush's 84 leaves, 2026-12-22).

`fn(arg)` must have `arg`'s tree structure, shapes and dtypes (the file holds the leaves only).
"""

from __future__ import annotations

import hashlib
import os
import time
from typing import Any, Callable, Optional

import jax
import numpy as np

from tqc_platform.startup import CLOCK, timed_span

CACHE_SUBDIR = "env-constants"
_VERSIONED = ("jax", "jaxlib", "mujoco", "mujoco-mjx")


def cache_dir() -> Optional[str]:
    """Where env constants are kept: below JAX's persistent compilation cache, or None when it is off."""
    base = jax.config.jax_compilation_cache_dir
    return os.path.join(base, CACHE_SUBDIR) if base else None


def cache_key(fn: Callable, key: bytes) -> str:
    """sha256 of `fn`'s source, the caller's `key`, the versions its values depend on and the device that
    computes them."""
    import inspect

    from tqc_platform import package_versions

    versions = package_versions()
    device = jax.devices()[0]
    try:
        source = inspect.getsource(fn)
    except (OSError, TypeError):  # no source (a builtin, an interactive definition): its name only
        source = ""
    h = hashlib.sha256(f"{getattr(fn, '__qualname__', fn)!r}\n{source}".encode())
    h.update(key)
    h.update(repr([(n, versions.get(n)) for n in _VERSIONED]).encode())
    h.update(f"{device.platform}|{getattr(device, 'device_kind', '')}".encode())
    return h.hexdigest()


def array_bytes(tree: Any) -> bytes:
    """The bytes of every array leaf of `tree`, with shapes and dtypes (for `key`)."""
    parts = []
    for leaf in jax.tree_util.tree_leaves(tree):
        a = np.asarray(leaf)
        parts.append(f"{a.dtype}{a.shape}".encode() + a.tobytes())
    return b"|".join(parts)


def model_bytes(model) -> bytes:
    """A compiled `mujoco.MjModel` as its MJB bytes (for `key`: every field of the model, the edits included)."""
    import mujoco

    buf = np.empty(mujoco.mj_sizeModel(model), np.uint8)
    mujoco.mj_saveModel(model, None, buf)
    return buf.tobytes()


def compute(fn: Callable[[Any], Any], arg: Any) -> Any:
    """fn(arg) by one compiled program, as concrete arrays (inside a trace too)."""
    with jax.ensure_compile_time_eval():
        return jax.jit(fn).lower(arg).compile()(arg)


def load(path: str, arg: Any) -> Optional[Any]:
    """The constant stored at `path` in `arg`'s structure, or None if absent or not shaped like `arg`."""
    leaves, treedef = jax.tree_util.tree_flatten(arg)
    try:
        with np.load(path) as f:
            stored = [f[f"a{i}"] for i in range(len(leaves))] if len(f.files) == len(leaves) else None
    except (OSError, ValueError, KeyError):
        return None
    if stored is None or any(s.shape != np.shape(x) or s.dtype != getattr(x, "dtype", np.asarray(x).dtype) for s, x in zip(stored, leaves)):
        return None
    with jax.ensure_compile_time_eval():
        return jax.tree_util.tree_unflatten(treedef, jax.device_put(stored))


def save(path: str, value: Any) -> None:
    """Writes `value`'s leaves to `path` atomically (a concurrent reader sees the old file or the new one)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = f"{path}.tmp-{os.getpid()}.npz"
    np.savez(tmp, **{f"a{i}": np.asarray(x) for i, x in enumerate(jax.tree_util.tree_leaves(value))})
    os.replace(tmp, path)


def env_constant(fn: Callable[[Any], Any], arg: Any, key: Optional[bytes] = None) -> Any:
    """fn(arg) as concrete arrays: from the disk cache when it is on and `key` is given, else by one compiled
    program (then stored there). See the module docstring."""
    where = cache_dir() if key is not None else None
    path = os.path.join(where, cache_key(fn, key) + ".npz") if where else None
    if path is not None:
        start = time.time()
        value = load(path, arg)
        if value is not None:
            CLOCK.span("env constants from disk", start, time.time() - start)
            return value
    with timed_span("env constants"):
        value = compute(fn, arg)
    if path is not None:
        try:
            save(path, value)
        except OSError:  # a read-only cache: computing it again next time is all that is lost
            pass
    return value


__all__ = ["env_constant", "cache_dir", "cache_key", "array_bytes", "model_bytes", "compute"]
