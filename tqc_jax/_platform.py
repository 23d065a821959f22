"""Sets the one XLA flag that makes MJX usable on the CPU, only where it is safe.

jax 0.10.x's XLA CPU backend is pathologically slow on MJX code (a vmapped `mjx.step` at batch 64 is
slower than at batch 1) unless `--xla_cpu_use_fusion_emitters=false` is passed. jax 0.11 removed the
flag, and XLA aborts the whole process on an unknown flag. So the flag is set only when

* the user has not set ``XLA_FLAGS`` themselves (we never edit their flags),
* the installed jaxlib is a version that knows the flag (0.5 <= version < 0.11), and
* the backend will be the CPU: ``JAX_PLATFORMS`` asks for cpu only, or no accelerator plugin is installed.

XLA reads ``XLA_FLAGS`` when the first backend starts, so this must run before any computation; it runs
when ``envs`` or ``tqc_jax`` is imported.
"""

from __future__ import annotations

import importlib.metadata as md
import os
import re
from typing import Mapping, Optional

CPU_FUSION_FLAG = "--xla_cpu_use_fusion_emitters=false"
# First and first-not jaxlib versions whose XLA knows the flag.
_FLAG_KNOWN_FROM = (0, 5)
_FLAG_KNOWN_BEFORE = (0, 11)
_ACCELERATOR_PLUGINS = (
    "jax-cuda12-plugin",
    "jax-cuda13-plugin",
    "jax-rocm60-plugin",
    "jax-rocm7-plugin",
    "libtpu",
    "libtpu-nightly",
    "jax-metal",
)


def _version_tuple(version: str) -> tuple[int, ...]:
    parts = []
    for piece in version.split(".")[:3]:
        m = re.match(r"\d+", piece)
        if not m:
            break
        parts.append(int(m.group()))
    return tuple(parts)


def _installed(dist: str) -> Optional[str]:
    try:
        return md.version(dist)
    except md.PackageNotFoundError:
        return None


def should_set_cpu_flag(
    environ: Mapping[str, str],
    jaxlib_version: Optional[str],
    accelerator_plugin_installed: bool,
) -> bool:
    """Pure decision rule (tested): True when the CPU fusion flag should be added to XLA_FLAGS."""
    if "XLA_FLAGS" in environ:
        return False
    if jaxlib_version is None:
        return False
    v = _version_tuple(jaxlib_version)
    if not (_FLAG_KNOWN_FROM <= v < _FLAG_KNOWN_BEFORE):
        return False
    platforms = [p.strip().lower() for p in environ.get("JAX_PLATFORMS", "").split(",") if p.strip()]
    if platforms:
        return platforms == ["cpu"]
    return not accelerator_plugin_installed


def configure_cpu_xla_flags(environ: Optional[dict] = None) -> bool:
    """Adds the CPU fusion flag to ``environ`` (default ``os.environ``) when `should_set_cpu_flag` says so.

    Returns whether it was set. Idempotent.
    """
    environ = os.environ if environ is None else environ
    plugin = any(_installed(d) for d in _ACCELERATOR_PLUGINS)
    if should_set_cpu_flag(environ, _installed("jaxlib"), plugin):
        environ["XLA_FLAGS"] = CPU_FUSION_FLAG
        environ.setdefault("TQC_JAX_SET_XLA_FLAGS", "1")
        return True
    return False
