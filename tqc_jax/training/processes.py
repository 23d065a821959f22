"""Runs of several processes through `jax.distributed` (one per host, or several on one machine).

Every process runs the same command (`scripts/train.py ... --distributed`, docs/MULTIHOST.md).
`jax.distributed.initialize` connects them through process 0's coordinator; `jax.devices()` then lists every
process's devices, and a jitted program over a mesh of them (`tqc_jax.training.parallel.DataParallelTrainer`) runs on
all of them at once, each process feeding and reading its own devices. So every process must take the same
decisions in the same order: the same program, the same chunks, the same evaluations and checkpoints.
This module holds what makes that so:

* `initialize`: checks the settings, then `jax.distributed.initialize` with a bounded wait for the other
  processes (`timeout_s`: a coordinator that never answers, or a process that never comes, ends this
  process with one line and exit status 2 after it);
* `agree(fn)`: runs a step that may fail on one process only (a bad flag, a file another host cannot see,
  a damaged checkpoint shard) and makes the failure every process's: all raise, none waits forever in the
  next collective for one that has quit; `check_same` compares the run's settings across processes (one
  line naming the first difference); `any_process(flag)`: a stop one process decides (Ctrl-C,
  --max-minutes, a SIGTERM, a hook) is taken by all;
* `allgather_json`: small JSON values from every process (through `multihost_utils.process_allgather`);
* `local_devices_first`: MJX's `put_model` (mujoco 3.x) puts a model on `jax.devices()[0]`, which in a
  multi-process run is process 0's device; envs built inside it get this process's first device instead;
* `is_primary` (process 0: the one that writes the run's files) and `process_index` / `process_count`.

With one process every function here is trivial (no collective, no patching), so the single-process paths
are untouched. Host reads of replicated values (metrics, the step counter, the agent) need nothing: JAX
reads a fully replicated array from this process's copy. Only sharded values (env states, replay buffer)
cannot be read whole on one host; `tqc_jax.run.checkpoint` writes and verifies them shard by shard.
"""

from __future__ import annotations

import contextlib
import json
from typing import Any, Callable, Iterator, List, Mapping, Optional, TypeVar

from tqc_platform.errors import InputError

T = TypeVar("T")
DEFAULT_TIMEOUT_S = 300  # jax.distributed.initialize's own default
_ALL_PROCESSES = "_tqc_all_processes"  # set on an error every process raised (see `raised_everywhere`)


class DistributedError(InputError):
    """A multi-process run cannot start or go on (settings, coordinator, another process's failure): one line."""


# ------------------------------------------------------------------------------------------ processes
def _initialized() -> bool:
    """Whether `jax.distributed` is set up (asked without starting a backend; older JAX: the backend's view)."""
    import jax

    initialized = getattr(jax.distributed, "is_initialized", None)
    return jax.process_count() > 1 if initialized is None else bool(initialized())


def process_count() -> int:
    import jax

    return jax.process_count() if _initialized() else 1


def process_index() -> int:
    import jax

    return jax.process_index() if _initialized() else 0


def is_primary() -> bool:
    """Whether this process writes the run's files (process 0, or the only one)."""
    return process_index() == 0


def initialize(coordinator_address: Optional[str] = None, num_processes: Optional[int] = None,
               process_id: Optional[int] = None, timeout_s: int = DEFAULT_TIMEOUT_S) -> None:
    """`jax.distributed.initialize` with the given settings; those left None come from the cluster environment
    (SLURM, Open MPI, Kubernetes, ...) as JAX detects it. Must run before anything uses a JAX backend.

    Raises `DistributedError` (one line) for a bad setting or a cluster JAX cannot find. Waits at most
    `timeout_s` seconds for the coordinator and every other process: when they have not all connected by
    then, this process prints one line saying which (the coordinator did not answer, or not every process
    joined) and exits with status 2 (`EXIT_BAD_INPUT`) from a watchdog thread. (JAX's own time-out would
    abort the process from C++ with a fatal log and a stack trace, which Python cannot catch, so JAX's is set
    a minute later than the watchdog's.)"""
    if num_processes is not None and num_processes < 1:
        raise DistributedError(f"--num-processes must be a positive integer, got {num_processes}")
    if process_id is not None and (process_id < 0 or (num_processes is not None and process_id >= num_processes)):
        raise DistributedError(f"--process-id must be in [0, {num_processes}), got {process_id}"
                               if num_processes is not None else f"--process-id must be non-negative, got {process_id}")
    if not (isinstance(timeout_s, int) and not isinstance(timeout_s, bool) and timeout_s > 0):
        raise DistributedError(f"--distributed-timeout must be a positive number of seconds, got {timeout_s!r}")
    if coordinator_address is not None and not _valid_address(coordinator_address):
        raise DistributedError(f"--coordinator-address must be HOST:PORT, got {coordinator_address!r}")
    import threading

    import jax

    from tqc_platform import configure_cpu_collectives

    configure_cpu_collectives()  # CPU processes reduce through gloo (GPUs use NCCL regardless)
    kwargs = {k: v for k, v in (("coordinator_address", coordinator_address), ("num_processes", num_processes),
                                ("process_id", process_id)) if v is not None}
    watchdog = threading.Timer(timeout_s, _give_up, (coordinator_address, num_processes, process_id, timeout_s))
    watchdog.daemon = True
    watchdog.start()
    try:
        jax.distributed.initialize(**kwargs, initialization_timeout=timeout_s + 60)
    except Exception as e:  # noqa: BLE001 - no cluster found, a bad address, ...
        raise DistributedError(f"--distributed: jax.distributed.initialize failed: {_first_line(e)}") from None
    finally:
        watchdog.cancel()


EXIT_TIMEOUT = 2  # the CLI's EXIT_BAD_INPUT


def _give_up(address: Optional[str], num_processes: Optional[int], process_id: Optional[int], timeout_s: int) -> None:
    """The watchdog of `initialize`: one line on stderr, then exit (the main thread is blocked inside JAX)."""
    import os
    import sys

    n = f"{num_processes} processes" if num_processes is not None else "every process"
    if address is not None and process_id not in (None, 0) and not _answers(address):
        why = (f"the coordinator {address} did not answer within {timeout_s} s (--distributed-timeout); start process 0 "
               "there, or pass its HOST:PORT as --coordinator-address")
    else:
        where = f" at {address}" if address is not None else ""
        why = (f"not all {n} joined the coordinator{where} within {timeout_s} s (--distributed-timeout); start every "
               "process with the same --coordinator-address and --num-processes and its own --process-id")
    print(f"error: --distributed: {why}", file=sys.stderr, flush=True)
    sys.stdout.flush()
    os._exit(EXIT_TIMEOUT)


def _answers(address: str) -> bool:
    """Whether something accepts TCP connections at HOST:PORT now."""
    import socket

    host, _, port = address.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=2):
            return True
    except OSError:
        return False


def _valid_address(address: str) -> bool:
    host, _, port = address.rpartition(":")
    return bool(host) and port.isdigit() and 0 < int(port) < 65536


def _first_line(e: BaseException, limit: int = 300) -> str:
    lines = [line.strip() for line in str(e).strip().splitlines() if line.strip()]
    text = lines[0] if lines else ""
    text = text.split(" [type.googleapis.com")[0]
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


# ------------------------------------------------------------------------------------------ agreement
def allgather_json(value: Any) -> List[Any]:
    """`value` (anything `json.dumps` takes) of every process, in process order. A collective: every process
    must call it. One process: `[value]`."""
    if process_count() == 1:
        return [json.loads(json.dumps(value))]
    import numpy as np
    from jax.experimental import multihost_utils

    data = np.frombuffer(json.dumps(value, sort_keys=True).encode(), np.uint8)
    lengths = np.asarray(multihost_utils.process_allgather(np.array([data.size], np.int32))).reshape(-1)
    size = 256
    while size < int(lengths.max()):  # a few padded sizes, so that few gather programs are compiled
        size *= 4
    padded = np.zeros(size, np.uint8)
    padded[: data.size] = data
    gathered = np.asarray(multihost_utils.process_allgather(padded)).reshape(len(lengths), size)
    return [json.loads(bytes(gathered[i, : int(n)]).decode()) for i, n in enumerate(lengths)]


def any_process(flag: bool) -> bool:
    """True on every process when `flag` is True on any (a collective)."""
    if process_count() == 1:
        return bool(flag)
    import numpy as np
    from jax.experimental import multihost_utils

    return bool(np.asarray(multihost_utils.process_allgather(np.array([bool(flag)], np.int32))).any())


def raised_everywhere(e: BaseException) -> bool:
    """Whether every process raised this error (through `agree`): then each exits on its own, none waits."""
    return bool(getattr(e, _ALL_PROCESSES, False))


def _mark(e: BaseException) -> BaseException:
    setattr(e, _ALL_PROCESSES, True)
    return e


def agree(fn: Callable[[], T], what: str) -> T:
    """`fn()` on every process (a collective after it). When it raised on any process, every process raises:
    the one that failed its own error, the others a `DistributedError` naming that process and its message
    ("process 1 failed while WHAT: ..."). Errors other than `InputError`s keep their traceback where they
    happened. One process: just `fn()`."""
    if process_count() == 1:
        return fn()
    error: Optional[BaseException] = None
    result = None
    try:
        result = fn()
    except Exception as e:  # noqa: BLE001 - re-raised below, after every process has heard of it
        error = e
    messages = allgather_json(None if error is None else f"{type(error).__name__}: {error}"
                              if not isinstance(error, InputError) else str(error))
    if error is not None:
        raise _mark(error)
    failed = [(i, m) for i, m in enumerate(messages) if m is not None]
    if failed:
        i, message = failed[0]
        raise _mark(DistributedError(f"process {i} failed while {what}: {message}"))
    return result


def _flat(tree: Any, prefix: str = "") -> dict:
    if isinstance(tree, Mapping):
        out = {}
        for k, v in tree.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: tree}


def check_same(settings: Mapping[str, Any], what: str = "settings") -> None:
    """Raises `DistributedError` on every process when `settings` (JSON-able) differ between processes: one
    line naming the first process that differs from process 0 and up to three of the differing fields."""
    everyone = allgather_json(settings)
    ref = _flat(everyone[0])
    for i, other in enumerate(everyone[1:], start=1):
        theirs = _flat(other)
        diff = [k for k in sorted(set(ref) | set(theirs)) if ref.get(k) != theirs.get(k)]
        if diff:
            shown = "; ".join(f"{k}: {json.dumps(theirs.get(k))} vs {json.dumps(ref.get(k))}" for k in diff[:3])
            more = f" and {len(diff) - 3} more" if len(diff) > 3 else ""
            raise _mark(DistributedError(f"--distributed: process {i}'s {what} differ from process 0's ({shown}{more}); "
                                         "every process must run the same command"))


# ------------------------------------------------------------------------------------------- devices
@contextlib.contextmanager
def local_devices_first() -> Iterator[None]:
    """While inside, `jax.devices()` lists this process's devices first. MJX's `put_model` (and brax and
    MuJoCo Playground, which call it) put an env's model on `jax.devices()[0]`; in a multi-process run that is
    process 0's device, which no other process can read, and every jitted env step would fail there
    ("Closing over jax.Array that spans non-addressable devices"). One process: nothing changes."""
    import jax

    if process_count() == 1:
        yield
        return
    original = jax.devices
    me = jax.process_index()

    def devices(backend=None):
        found = original(backend)
        return [d for d in found if d.process_index == me] + [d for d in found if d.process_index != me]

    jax.devices = devices
    try:
        yield
    finally:
        jax.devices = original


__all__ = ["DistributedError", "DEFAULT_TIMEOUT_S", "initialize", "process_count", "process_index", "is_primary",
           "allgather_json", "any_process", "agree", "check_same", "raised_everywhere", "local_devices_first"]
