"""Process-level set-up that both `envs` and `tqc_jax` need, below both (it imports neither, nor JAX).

* `configure_cpu_xla_flags`: the one XLA flag that makes MJX usable on the CPU, only where it is safe;
* `import_mjx`: imports `mujoco.mjx` without its "Failed to import warp" lines (MJX then uses its JAX
  implementation, which is what we want; every other line it prints is kept);
* `enable_compile_cache`: JAX's persistent compilation cache in a directory, so a second run of the same
  program on the same machine loads its executables instead of compiling them; an entry JAX cannot read
  (truncated, torn) is deleted and written again by the compilation that follows, with one warning line
  (`repair_unreadable_cache_entries`);
* `configure_cpu_collectives`: cross-process collectives for the CPU backend (gloo), which a multi-process
  run on CPUs needs (`tqc_jax.training.processes`; GPUs reduce through NCCL regardless);
* `host_device`: the host's CPU device, where a run's set-up (an MJX model, its template data) can be built
  before one transfer to the accelerator: the eager JAX ops inside MJX's `put_model` / `make_data` then
  compile for XLA:CPU (~10 ms each) instead of the accelerator (0.1-1 s each on a GPU);
* `startup.CLOCK`: the phases from the process's start to its run's start (printed among the run's start
  lines; `tqc_platform.startup`);
* `package_versions`: the installed versions of what a run depends on (written into checkpoints, exported
  policies, run summaries and benchmark results).

The CPU flag:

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

from tqc_platform import startup  # first: its clock's "python" mark is the project's first import

import importlib.metadata as md
import os
import re
import sys
from typing import Dict, Mapping, Optional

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


VERSIONED_PACKAGES = ("tqc-jax", "jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "numpy", "mujoco", "mujoco-mjx",
                      "brax")


def package_versions() -> Dict[str, Optional[str]]:
    """Python's and the installed versions of the packages a run depends on (None where one is not installed)."""
    out: Dict[str, Optional[str]] = {"python": sys.version.split()[0]}
    out.update({name: _installed(name) for name in VERSIONED_PACKAGES})
    return out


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


# ------------------------------------------------------------------------------------------ host device
def host_device():
    """The host's CPU device (the first of JAX's CPU backend), or None where JAX has none (``JAX_PLATFORMS``
    without cpu). On a CPU-only machine it is the default device, so work placed on it is placed as before."""
    import jax

    try:
        return jax.local_devices(backend="cpu")[0]
    except RuntimeError:  # no CPU backend
        return None


# ------------------------------------------------------------------------------------------ MJX import
_WARP_LINES = ("Failed to import warp", "Failed to import mujoco_warp")


def import_mjx():
    """`import mujoco.mjx`, dropping the lines MuJoCo prints when the optional warp-lang package is absent.

    Idempotent; returns the module."""
    import sys

    if "mujoco.mjx" in sys.modules:
        return sys.modules["mujoco.mjx"]
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), startup.timed_span("mujoco.mjx import"):
        import mujoco.mjx as mjx
    kept = [line for line in buf.getvalue().splitlines() if not line.startswith(_WARP_LINES)]
    if kept:
        print("\n".join(kept))
    return mjx


# ---------------------------------------------------------------------------------- compilation cache
def resolve_compile_cache(value: str, environ: Optional[Mapping[str, str]] = None) -> Optional[str]:
    """The cache directory a `--compile-cache` value asks for, or None (off).

    "auto": $TQC_JAX_COMPILE_CACHE if set (where "off" turns it off), else $XDG_CACHE_HOME/tqc-jax/xla, else
    ~/.cache/tqc-jax/xla; "off": no persistent cache; anything else: that directory."""
    environ = os.environ if environ is None else environ
    if value == "off":
        return None
    if value != "auto":
        return value
    env = environ.get("TQC_JAX_COMPILE_CACHE")
    if env:
        return None if env == "off" else env
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "tqc-jax", "xla")


def enable_compile_cache(path: str) -> str:
    """Turns on JAX's persistent compilation cache in `path` (created if needed) for every program that takes
    longer than a second to compile. Returns the absolute path. Raises ValueError naming `path` when it cannot
    be used (not a directory, not writable)."""
    import jax

    path = os.path.abspath(os.path.expanduser(path))
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        raise ValueError(f"--compile-cache {path}: cannot create it ({e.strerror or e})") from None
    if not os.path.isdir(path) or not os.access(path, os.W_OK):
        raise ValueError(f"--compile-cache {path}: not a writable directory")
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    repair_unreadable_cache_entries(path)
    return path


# An entry JAX cannot read (truncated by a run that hit a file-size limit or a full disk, or torn by a kill:
# JAX writes entries in place, not atomically) is warned about on every later read and never replaced (JAX's
# cache skips writing a key whose file exists). So the entry is deleted when JAX says it could not read it;
# the compilation that follows writes it again.
CACHE_READ_WARNING = "Error reading persistent compilation cache entry for '"
_REPAIRED_DIRS: Dict[str, bool] = {}


def repair_unreadable_cache_entries(path: str) -> None:
    """From now on, an entry of the compilation cache in `path` that JAX warns it could not read is deleted
    (so that the compilation JAX then does writes it again), with one warning line on stderr in place of
    JAX's; other warnings are shown as before. Idempotent."""
    import warnings

    _REPAIRED_DIRS[path] = True
    warnings.filterwarnings("always", message=re.escape(CACHE_READ_WARNING))  # each one reaches the hook
    if getattr(warnings.showwarning, "_tqc_cache_repair", False):
        return
    shown = warnings.showwarning

    def showwarning(message, category, filename, lineno, file=None, line=None):
        text = str(message)
        if not text.startswith(CACHE_READ_WARNING) or not _REPAIRED_DIRS:
            return shown(message, category, filename, lineno, file, line)
        name = text[len(CACHE_READ_WARNING):].split("'", 1)[0]
        why = text.split("': ", 1)[1] if "': " in text else "unreadable"
        for cache_dir in list(_REPAIRED_DIRS):
            removed = remove_cache_entries(cache_dir, name)
            if removed:
                print(f"warning: compilation cache {cache_dir}: could not read {', '.join(removed)} ({why[:200]}); "
                      "deleted it, so this compilation writes it again", file=sys.stderr, flush=True)
                return None
        return shown(message, category, filename, lineno, file, line)

    showwarning._tqc_cache_repair = True  # type: ignore[attr-defined]
    warnings.showwarning = showwarning


def cache_entry_readable(data: bytes) -> bool:
    """Whether a cache entry's bytes decompress as JAX compresses them (zstandard where installed, else zlib)."""
    try:
        from jax._src import compilation_cache  # the function JAX reads its entries with

        compilation_cache.decompress_executable(data)
        return True
    except ImportError:
        pass
    except Exception:  # noqa: BLE001 - any failure to decompress is an unreadable entry
        return False
    import zlib

    try:
        zlib.decompress(data)
        return True
    except zlib.error:
        return False


def remove_cache_entries(cache_dir: str, name: str) -> list:
    """Deletes the unreadable entries JAX's warning names: the entry of key `name`, or (a module name) those of
    that module that do not decompress, or all of that module's when each decompresses (the failure came
    later, in deserialising: which of them failed cannot be told). Returns the file names deleted."""
    try:
        files = os.listdir(cache_dir)
    except OSError:
        return []
    if f"{name}-cache" in files:
        candidates = [f"{name}-cache"]
    else:
        candidates = [f for f in files if f.startswith(f"{name}-") and f.endswith("-cache")]
    bad = []
    for f in candidates:
        try:
            with open(os.path.join(cache_dir, f), "rb") as fh:
                if not cache_entry_readable(fh.read()):
                    bad.append(f)
        except OSError:
            pass
    removed = []
    for f in bad or candidates:
        for victim in (f, f[: -len("-cache")] + "-atime"):
            try:
                os.unlink(os.path.join(cache_dir, victim))
                if victim == f:
                    removed.append(f)
            except FileNotFoundError:
                pass
            except OSError:
                break
    return removed


# ------------------------------------------------------------------------------------ CPU collectives
CPU_COLLECTIVES_ENV = "JAX_CPU_COLLECTIVES_IMPLEMENTATION"


def configure_cpu_collectives(environ: Optional[Mapping[str, str]] = None) -> Optional[str]:
    """Makes the CPU backend reduce across processes through gloo, before `jax.distributed.initialize`.

    Without cross-process CPU collectives a jitted program over several processes' CPU devices fails when it
    first reduces. jax 0.10 already defaults to gloo; older versions default to none (or have only the boolean
    ``jax_cpu_enable_gloo_collectives``), and an option a version lacks is left alone. A choice the user made
    through ``$JAX_CPU_COLLECTIVES_IMPLEMENTATION`` (e.g. mpi) is kept. Returns the implementation in use (None
    where this jax has no such option)."""
    import jax

    environ = os.environ if environ is None else environ
    name = "jax_cpu_collectives_implementation"
    if hasattr(jax.config, name):
        if CPU_COLLECTIVES_ENV not in environ and getattr(jax.config, name) in (None, "", "none"):
            jax.config.update(name, "gloo")
        return getattr(jax.config, name)
    if hasattr(jax.config, "jax_cpu_enable_gloo_collectives"):  # pragma: no cover - jax < 0.4.33
        jax.config.update("jax_cpu_enable_gloo_collectives", True)
        return "gloo"
    return None  # pragma: no cover
