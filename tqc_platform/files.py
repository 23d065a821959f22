"""Files and folders a run writes: whole or not at all, and readable as the user's umask allows.

Every writer of a run directory (the logger, the run's summaries and figures, the exported policy, the
experiment grid's tables) goes through these, so that a file written whole-or-nothing gets the permissions
any ordinary file of the user gets (``0o666`` / ``0o777`` less the umask: with umask 022 the group and
others can read a shared ``runs/`` folder, with 077 nobody else can), not the private ``0o600`` / ``0o700``
that `tempfile.mkstemp` / `tempfile.mkdtemp` give their temporary files:

* `atomic_write_text` / `atomic_write_bytes`: a temporary file in the same folder, flushed to disk and renamed
  over the target, so a reader sees the old file or the new one, never half of one;
* `atomic_path`: the same for a writer that wants a file name (matplotlib's ``savefig``, ``np.savez``);
  `save_png_atomic` writes a matplotlib figure through it, `save_gif_atomic` frames as an animated GIF;
* `atomic_write_files` / `atomic_write_dir`: several files at once, for a folder whose files belong together
  (an exported policy, `tqc_jax.run.policy.export`): all of them written under hidden names and then renamed
  over the old ones, or a new folder filled under a hidden name and renamed into place;
* `make_temp_dir`: a fresh temporary folder (to be renamed into place once filled, as `atomic_write_dir` does),
  with the umask's folder mode; `fsync_dir`: a folder's entries (its renames) flushed to disk;
* `free_name`: the first unused ``NAME.<tag>-<n>`` beside a file or folder, where a damaged or unfinished one is
  moved aside (kept, never overwritten or deleted);
* `file_mode` / `dir_mode` / `current_umask`: the modes, with the umask read without changing it (changing it,
  even for an instant, would change it for every other thread of the process too).

Imports nothing of the project: any layer may use it.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator, Mapping, Union

PathLike = Union[str, "os.PathLike[str]"]


def current_umask() -> int:
    """The process's umask, read from /proc/self/status where the kernel has it (Linux >= 4.7); elsewhere
    through `os.umask`, set back at once."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode a file created now with `open(path, "w")` would get: 0o666 less the umask."""
    return 0o666 & ~current_umask()


def dir_mode() -> int:
    """The mode a folder created now with `os.mkdir` would get: 0o777 less the umask."""
    return 0o777 & ~current_umask()


@contextlib.contextmanager
def atomic_path(path: PathLike, suffix: str = ".tmp") -> Iterator[Path]:
    """Yields a temporary path next to `path` to write; when the block ends without an error, the file gets
    `file_mode()` and is renamed over `path` (atomically); on an error it is removed and `path` is untouched.
    `suffix`: the temporary name's ending (some writers pick the format from it, e.g. ".png")."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    try:
        os.fchmod(fd, file_mode())
        os.close(fd)
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _write_temp(folder: Path, name: str, data: bytes) -> Path:
    """`data` in a new hidden file of `folder` named after `name`, with `file_mode()`, flushed to disk. Nothing
    is left on an error."""
    fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=folder)
    try:
        os.fchmod(fd, file_mode())
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        os.unlink(tmp)
        raise
    return Path(tmp)


def atomic_write_bytes(path: PathLike, data: bytes) -> None:
    """Writes `data` to `path` whole or not at all (see the module docstring), fsynced before the rename."""
    atomic_write_files(Path(path).parent, {Path(path).name: data}, sync_dir=False)


def atomic_write_files(folder: PathLike, blobs: Mapping[str, bytes], sync_dir: bool = True) -> None:
    """Replaces the files of `folder` named by `blobs` ({file name: bytes}): every one is written (fsynced) under
    a hidden name first, and only then each is renamed over its target, in the order of `blobs`. Each name
    always holds one whole file; a reader between two renames sees some new files beside old ones (put the file
    that describes the others last); an error while writing replaces none. `sync_dir`: the folder's renames
    flushed to disk too (`fsync_dir`)."""
    folder = Path(folder)
    temps = {}
    try:
        for name, data in blobs.items():
            temps[name] = _write_temp(folder, name, data)
        for name, tmp in temps.items():
            os.replace(tmp, folder / name)
        if sync_dir:
            fsync_dir(folder)
    finally:
        for tmp in temps.values():
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()


def atomic_write_dir(path: PathLike, blobs: Mapping[str, bytes]) -> bool:
    """Makes the folder `path` (absent, or empty) with the files `blobs`, whole or absent to any reader: they are
    written into a hidden folder beside it (`make_temp_dir`), which is then renamed onto `path`. Returns False,
    with nothing written, where `path` holds files by then (the caller replaces them, `atomic_write_files`, or
    refuses)."""
    path = Path(path)
    tmp = make_temp_dir(path.parent, f".{path.name}.tmp-")
    try:
        for name, data in blobs.items():
            os.replace(_write_temp(tmp, name, data), tmp / name)
        try:
            os.rename(tmp, path)
        except OSError:
            if not path.is_dir():
                raise
            return False
        fsync_dir(path.parent)
        return True
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def fsync_dir(folder: PathLike) -> None:
    """Flushes the entries of `folder` (the renames into it) to disk; best effort (not every OS opens folders)."""
    with contextlib.suppress(OSError, AttributeError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write_text(path: PathLike, text: str) -> None:
    """Writes `text` (UTF-8, newlines as given) to `path` whole or not at all."""
    atomic_write_bytes(path, text.encode("utf-8"))


def save_png_atomic(fig, path: PathLike) -> Path:
    """Writes a matplotlib figure to `path` as PNG through a temporary file and a rename: a reader never sees
    a half-written image, and an interrupted write leaves the previous file."""
    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    return path


def save_gif_atomic(frames, path: PathLike, fps: int = 25) -> Path:
    """Writes uint8 RGB `frames` to `path` as a looping GIF at `fps` (Pillow), whole or not at all."""
    from PIL import Image

    path = Path(path)
    imgs = [Image.fromarray(f) for f in frames]
    with atomic_path(path, suffix=".gif") as tmp:
        imgs[0].save(tmp, format="GIF", save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)
    return path


def make_temp_dir(parent: PathLike, prefix: str) -> Path:
    """A new empty folder in `parent` (named `prefix` + random letters) with `dir_mode()`: what
    `tempfile.mkdtemp` makes, without its private 0o700, for a folder that will be renamed into place."""
    d = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    os.chmod(d, dir_mode())
    return d


def free_name(path: PathLike, tag: str) -> Path:
    """The first of ``PATH.<tag>-1``, ``PATH.<tag>-2``, ... that does not exist (in `path`'s folder)."""
    path = Path(path)
    n = 1
    while path.with_name(f"{path.name}.{tag}-{n}").exists():
        n += 1
    return path.with_name(f"{path.name}.{tag}-{n}")


__all__ = ["current_umask", "file_mode", "dir_mode", "atomic_path", "atomic_write_bytes", "atomic_write_text",
           "atomic_write_files", "atomic_write_dir", "fsync_dir", "save_png_atomic", "save_gif_atomic", "make_temp_dir",
           "free_name"]
