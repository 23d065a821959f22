"""One writer per run directory: `RunLock`, an exclusive lock on ``RUN_DIR/.tqc-jax.lock`` that a run takes
before it writes anything there and gives back on every way out, and the check that the directory it locked
is still the one it writes to.

* `RunLock.take(run_dir)` creates the folder if needed and takes an exclusive `fcntl.flock` on the lock
  file, which then holds the holder's pid, host and start time (JSON). A second writer gets `LockError`
  (one line naming the holder's pid and host; exit status 2 at the CLI). The kernel drops a flock when its
  process ends, however it ends (kill -9 included), so a lock file left behind by a dead run is free to
  take: the taker says so (`taken_over`), naming the pid and host that had it. On a shared filesystem
  (NFS) flock is as good as the filesystem's own locks.
* `RunLock.release()` removes the lock file (only if it is still this lock's: a run dir replaced under the
  run keeps the other lock) and, when `take` created the folder and nothing else was written there, the
  folder too, so a run that stopped before writing leaves no trace.
* `holder(run_dir)`: who holds the lock now, asked without waiting (the run's first checks name a live
  holder before anything else, `tqc_jax.run.spec.check_run_dir`);
* `RunLock.check()`: raises `LockError` when the directory was deleted or replaced since `take` (its device
  and inode differ), or a file or folder registered with `watch` (``config.json``, ``checkpoints/``) was:
  the run stops with one line instead of re-creating a directory that lost its config and metrics.

Multi-process runs: process 0 takes the run's lock (`tqc_jax.run.training_run`); the other processes take
none, as they write nothing but their checkpoint shards into the checkpoints/ that process 0's lock covers.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import socket
import time
from pathlib import Path
from typing import Dict, Optional, Tuple

from tqc_platform.errors import InputError

LOCK_NAME = ".tqc-jax.lock"
"""The lock file: not a file of the run (a folder holding only it is empty to the run's checks)."""


class LockError(InputError):
    """A run directory is in use by another run, or cannot be locked: one line naming the holder."""


def _identity(path: Path) -> Optional[Tuple[int, int]]:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino


def _describe(holder: Dict) -> str:
    pid, host = holder.get("pid", "?"), holder.get("host", "?")
    since = holder.get("since")
    when = f" since {time.strftime('%Y-%m-%d %H:%M:%S', time.localtime(since))}" if isinstance(since, (int, float)) else ""
    return f"pid {pid} on host {host}{when}"


def in_use(run_dir: Path, holder: Dict, flag: Optional[str] = None) -> str:
    """The line for a run dir another run holds (`flag`: the option that named it, if one did)."""
    who = _describe(holder) if holder else "another process (starting up)"
    named = f"{flag} {run_dir}" if flag else f"{run_dir}"
    return (f"{named} is in use by another run ({who}); wait for it to end, stop it, or choose another "
            f"{flag or 'run directory'}")


def holder(run_dir) -> Optional[Dict]:
    """The pid/host/start of the run holding `run_dir`'s lock now ({} if it has not written them yet), or None
    when no run holds it. Asked with a shared lock taken and given back at once, so a check never waits."""
    try:
        fd = os.open(Path(run_dir) / LOCK_NAME, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError:
        return _read_holder(fd)
    finally:
        os.close(fd)  # also gives back the shared lock, if taken
    return None


def _read_holder(fd: int) -> Dict:
    try:
        text = os.pread(fd, 4096, 0).decode("utf-8", "replace").strip()
        holder = json.loads(text) if text else {}
    except (OSError, ValueError):
        return {}
    return holder if isinstance(holder, dict) else {}


class RunLock:
    """The exclusive lock of one run directory (see the module docstring)."""

    def __init__(self, run_dir: Path, fd: int, created: bool, previous: Dict):
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / LOCK_NAME
        self.fd: Optional[int] = fd
        self.created = created
        self.taken_over = previous  # the dead holder's pid/host when a stale lock was taken over, else {}
        self.watched: Dict[Path, Optional[Tuple[int, int]]] = {self.run_dir: _identity(self.run_dir)}

    @classmethod
    def take(cls, run_dir, flag: str = "--run-dir") -> "RunLock":
        """Locks `run_dir` (created if absent) for this process, or raises `LockError` naming the holder."""
        run_dir = Path(run_dir)
        created = not run_dir.exists()
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise LockError(f"{flag} {run_dir}: cannot create it ({e.strerror or e}); choose another {flag}") from None
        for _ in range(10):  # retried only when the lock file was removed between our open and our lock
            fd = cls._open(run_dir / LOCK_NAME, flag)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                held_by = _read_holder(fd)
                os.close(fd)
                if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                    raise LockError(f"{flag} {run_dir}: cannot lock it ({e.strerror or e})") from None
                raise LockError(in_use(run_dir, held_by, flag)) from None
            if cls._same_file(fd, run_dir / LOCK_NAME):
                previous = _read_holder(fd)
                cls._write_holder(fd)
                return cls(run_dir, fd, created, previous)
            os.close(fd)
        raise LockError(f"{flag} {run_dir}: its lock file keeps changing; is another run starting there?")

    @staticmethod
    def _open(path: Path, flag: str) -> int:
        try:
            return os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as e:
            raise LockError(f"{flag} {path.parent}: cannot create its lock file ({e.strerror or e}); choose "
                            f"another {flag}") from None

    @staticmethod
    def _same_file(fd: int, path: Path) -> bool:
        st = os.fstat(fd)
        return _identity(path) == (st.st_dev, st.st_ino)

    @staticmethod
    def _write_holder(fd: int) -> None:
        text = json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "since": time.time()})
        os.ftruncate(fd, 0)
        os.pwrite(fd, text.encode(), 0)
        os.fsync(fd)

    def describe_takeover(self) -> Optional[str]:
        """The line to print when a stale lock was taken over (None otherwise)."""
        if not self.taken_over or self.taken_over.get("pid") == os.getpid():
            return None
        return (f"{self.run_dir}: took over the lock of a run that is gone ({_describe(self.taken_over)}); "
                "its files are kept")

    # ------------------------------------------------------------------------------------ identity
    def watch(self, path) -> None:
        """Registers `path` (a file or folder in the run dir, once it exists) for `check`."""
        path = Path(path)
        if path not in self.watched or self.watched[path] is None:
            self.watched[path] = _identity(path)

    def check(self) -> None:
        """Raises `LockError` when the run dir or a watched path was deleted or replaced since it was seen."""
        for path, seen in self.watched.items():
            if seen is None:
                continue
            now = _identity(path)
            if now != seen:
                what = "run directory" if path == self.run_dir else path.name
                how = "was deleted" if now is None else "was replaced by another"
                raise LockError(f"{self.run_dir}: the {what} {how} while the run was writing to it; stopped without "
                                "writing more (the run is not done)")

    # ------------------------------------------------------------------------------------- release
    def release(self) -> None:
        """Removes the lock file (if still ours) and a folder `take` created that holds nothing else; unlocks."""
        if self.fd is None:
            return
        try:
            if self._same_file(self.fd, self.path):
                os.unlink(self.path)  # before the unlock: a process waiting on this file sees it is gone and retries
            if self.created and _identity(self.run_dir) == self.watched[self.run_dir]:
                try:
                    os.rmdir(self.run_dir)  # only an empty folder goes
                except OSError:
                    pass
        finally:
            os.close(self.fd)
            self.fd = None

    def __enter__(self) -> "RunLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


__all__ = ["RunLock", "LockError", "LOCK_NAME", "holder", "in_use"]
