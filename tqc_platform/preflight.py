"""Checks of the process's platform before anything starts that would fail on it with a traceback, a C++ fatal
line or a segfault: each fault becomes one `PlatformError` line (an `InputError`: exit status 2 at the CLI)
that says what to do. It imports neither JAX nor the packages above it (`start_backend` imports JAX when
called).

* `check_xla_flags`: $XLA_FLAGS that the installed XLA accepts. XLA reads them when the first backend starts
  and aborts the process on an unknown flag or a value it cannot parse, so they are tried in a short probe
  process first (`make_cpu_client`, well under a second), unless every flag is one this module knows the
  installed jaxlib takes (the flags `configure_cpu_xla_flags` and `launch_local.py --cpu-devices` set) or the
  same flags passed the probe in a parent process ($TQC_JAX_XLA_FLAGS_CHECKED);
* `start_backend`: the backend $JAX_PLATFORMS asks for, started now (`jax.devices()`), so that a CUDA install
  on a machine without a GPU is named instead of ending in an AssertionError deep inside a run
  (`platform_problem`: the part of that check that needs no backend);
* `path_problem`: a path with a name longer than the filesystem takes (ENAMETOOLONG);
* `first_unwritable`: the first folder (or file) under a directory that this user cannot write;
* `port_problem`: a TCP port that another process already listens on (the coordinator of a multi-process run
  would otherwise fail inside gRPC and crash the process).
"""

from __future__ import annotations

import errno
import os
import re
import socket
import subprocess
import sys
from pathlib import Path
from typing import Iterable, Mapping, MutableMapping, Optional

from tqc_platform.errors import InputError

CHECKED_ENV = "TQC_JAX_XLA_FLAGS_CHECKED"
CUDA_HINT = ("install `.[cuda]` (CUDA 13, NVIDIA driver >= 580; `.[cuda12]`: >= 525) on a machine with an NVIDIA "
             "GPU, or unset JAX_PLATFORMS")
_PROBE = """
try:
    from jaxlib import xla_client
    start = xla_client.make_cpu_client
except (ImportError, AttributeError):
    import jax
    start = lambda: jax.devices("cpu")
start()
"""
_TRUE_FALSE = re.compile(r"^(true|false|1|0)$", re.IGNORECASE)
_INT = re.compile(r"^[0-9]+$")


class PlatformError(InputError):
    """The platform (XLA flags, backend, paths, ports) cannot run what was asked: one line saying what to do."""


# ----------------------------------------------------------------------------------------------- XLA_FLAGS
def _jaxlib_version() -> Optional[tuple]:
    from tqc_platform import _installed, _version_tuple

    v = _installed("jaxlib")
    return None if v is None else _version_tuple(v)


def known_flags_only(flags: str) -> bool:
    """Every flag of `flags` is one the installed jaxlib is known to take, with a value it parses: the device
    count of fake CPU devices (an int), and the CPU fusion flag (true/false) on the versions that know it."""
    from tqc_platform import _FLAG_KNOWN_BEFORE, _FLAG_KNOWN_FROM

    version = _jaxlib_version()
    if version is None:
        return False
    known = {"xla_force_host_platform_device_count": _INT}
    if _FLAG_KNOWN_FROM <= version < _FLAG_KNOWN_BEFORE:
        known["xla_cpu_use_fusion_emitters"] = _TRUE_FALSE
    for token in flags.split():
        name, _, value = token.lstrip("-").partition("=")
        if not token.startswith("--") or name not in known or not known[name].match(value):
            return False
    return True


def _probe_message(flags: str, stderr: str) -> str:
    version = ".".join(map(str, _jaxlib_version() or ())) or "?"
    m = re.search(r"Unknown flags? in XLA_FLAGS: (.*)", stderr)
    if m:
        return (f"XLA_FLAGS: XLA (jaxlib {version}) does not know the flag {m.group(1).strip()}; remove it from "
                "XLA_FLAGS (or unset XLA_FLAGS)")
    m = re.search(r"Couldn't interpret value (.*) for flag (\S+?)\.?$", stderr, re.MULTILINE)
    if m:
        return (f"XLA_FLAGS: {m.group(1).strip()!r} is not a valid value of --{m.group(2)} (jaxlib {version}); fix "
                "it in XLA_FLAGS (or unset XLA_FLAGS)")
    lines = [line.strip() for line in stderr.splitlines() if line.strip()]
    last = lines[-1] if lines else "no message"
    return f"XLA_FLAGS={flags!r}: XLA (jaxlib {version}) refuses them ({last[:300]}); fix or unset XLA_FLAGS"


def xla_flags_problem(environ: Optional[MutableMapping[str, str]] = None, timeout: float = 120.0) -> Optional[str]:
    """None when XLA accepts $XLA_FLAGS (unset, known flags only, or the probe process started a CPU client with
    them), else the one line saying which flag or value it refuses. A passing probe is recorded in
    $TQC_JAX_XLA_FLAGS_CHECKED, which processes started from this one inherit."""
    environ = os.environ if environ is None else environ
    flags = environ.get("XLA_FLAGS", "")
    if not flags.strip() or environ.get(CHECKED_ENV) == flags or known_flags_only(flags):
        return None
    env = dict(environ, JAX_PLATFORMS="cpu")
    try:
        p = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=timeout)
    except (subprocess.TimeoutExpired, OSError):
        return None  # no verdict: the run itself will tell
    if p.returncode == 0:
        environ[CHECKED_ENV] = flags
        return None
    return _probe_message(flags, p.stderr)


def check_xla_flags(environ: Optional[MutableMapping[str, str]] = None) -> None:
    """Raises `PlatformError` when XLA would abort the process on $XLA_FLAGS (`xla_flags_problem`). Call it
    before anything starts a JAX backend."""
    problem = xla_flags_problem(environ)
    if problem:
        raise PlatformError(problem)


# ------------------------------------------------------------------------------------------------ backend
def backend_message(platforms: str, error: BaseException) -> str:
    """The one line for a backend that did not start under JAX_PLATFORMS=`platforms` (`error`: what JAX raised)."""
    from tqc_platform import _ACCELERATOR_PLUGINS, _installed

    detail = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    detail = re.sub(r"\s*\(set JAX_PLATFORMS='' to automatically choose an available backend\)", "", detail)
    asked = [p.strip().lower() for p in platforms.split(",") if p.strip()]
    if any(p in ("cuda", "gpu") for p in asked):
        plugin = [d for d in _ACCELERATOR_PLUGINS if "cuda" in d and _installed(d)]
        why = f"{plugin[0]} is installed, but {detail}" if plugin else "no CUDA plugin of jax is installed"
        return f"JAX found no CUDA device (JAX_PLATFORMS={platforms}; {why}): {CUDA_HINT}"
    if asked:
        return f"JAX could not start JAX_PLATFORMS={platforms} ({detail}): unset JAX_PLATFORMS or name a backend " \
               "this machine has (cpu; cuda with `.[cuda]` and an NVIDIA GPU)"
    return f"JAX could not start a backend ({detail})"


def platform_problem(environ: Optional[Mapping[str, str]] = None) -> Optional[str]:
    """The fault `start_backend` would find that shows without starting a backend (JAX_PLATFORMS asks for CUDA and
    no CUDA plugin of jax is installed), or None: for a process that must not start its backend yet."""
    from tqc_platform import _ACCELERATOR_PLUGINS, _installed

    environ = os.environ if environ is None else environ
    platforms = environ.get("JAX_PLATFORMS", "")
    asked = [p.strip().lower() for p in platforms.split(",") if p.strip()]
    if asked and all(p in ("cuda", "gpu") for p in asked) and not any(
            "cuda" in d and _installed(d) for d in _ACCELERATOR_PLUGINS):
        return backend_message(platforms, AssertionError())
    return None


def start_backend(environ: Optional[Mapping[str, str]] = None) -> None:
    """Starts JAX's backend now (`jax.devices()`); a failure raises `PlatformError` saying what to do."""
    environ = os.environ if environ is None else environ
    import jax

    try:
        jax.devices()
    except Exception as e:  # noqa: BLE001 - jax raises an AssertionError for an uninstalled cuda, RuntimeError else
        raise PlatformError(backend_message(environ.get("JAX_PLATFORMS", ""), e)) from None


# ------------------------------------------------------------------------------------------------- paths
def _name_max(path: Path) -> int:
    for parent in [path, *path.parents]:
        try:
            return os.pathconf(parent, "PC_NAME_MAX")
        except (OSError, ValueError, AttributeError):
            continue
    return 255


def path_problem(path) -> Optional[str]:
    """Why `path` cannot be created on this filesystem (a name over its NAME_MAX bytes, the whole over
    PATH_MAX), or None."""
    path = Path(os.path.abspath(os.path.expanduser(str(path))))
    limit = _name_max(path)
    for part in path.parts:
        size = len(os.fsencode(part))
        if size > limit:
            return f"the name {part[:20]}... is {size} bytes long, more than the {limit} the filesystem allows"
    size = len(os.fsencode(str(path)))
    if size >= 4096:
        return f"the path is {size} bytes long, more than the 4095 the OS allows"
    return None


def first_unwritable(root, skip: Iterable[str] = ()) -> Optional[Path]:
    """The first folder under `root` (itself included) that this user cannot write into, or file it cannot
    write, skipping the files below the top-level folders named in `skip` (their folders still count)."""
    root = Path(root)
    skip = set(skip)
    for folder, dirs, files in os.walk(root):
        here = Path(folder)
        if not os.access(here, os.W_OK | os.X_OK):
            return here
        if here != root and here.relative_to(root).parts[0] in skip:
            continue
        for name in files:
            f = here / name
            if f.is_file() and not f.is_symlink() and not os.access(f, os.W_OK):
                return f
    return None


# ------------------------------------------------------------------------------------------------- ports
def port_problem(port: int) -> Optional[str]:
    """Why a server cannot listen on TCP `port` of every interface here (gRPC binds [::]:port), or None. A port
    outside 0-65535 is named as such (`socket.bind` raises OverflowError for it, not an OSError)."""
    if not 0 <= port <= 65535:
        return f"port {port} is outside 0-65535 (a TCP port is 16 bits)"
    for family, address in ((socket.AF_INET6, ("::", port)), (socket.AF_INET, ("0.0.0.0", port))):
        try:
            s = socket.socket(family, socket.SOCK_STREAM)
        except OSError:
            continue  # no IPv6 here: try IPv4
        try:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as gRPC does: TIME_WAIT is no conflict
            if family == socket.AF_INET6:
                s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 0)
            s.bind(address)
            return None
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                return f"port {port} is in use (another process listens on it)"
            if e.errno == errno.EACCES:
                return f"port {port} needs privileges to listen on (ports below 1024)"
            if family == socket.AF_INET6:
                continue
            return f"cannot listen on port {port} ({e.strerror or e})"
        finally:
            s.close()
    return None


__all__ = ["PlatformError", "CHECKED_ENV", "CUDA_HINT", "known_flags_only", "xla_flags_problem", "check_xla_flags",
           "backend_message", "platform_problem", "start_backend", "path_problem", "first_unwritable", "port_problem"]
