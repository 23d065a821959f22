"""Checkpoints of the full training state, through orbax.

A checkpoint of step S is the folder ``<directory>/<S>`` with three orbax items:

* ``state``: every array leaf of the `TrainCarry` (agent params, optimizer states, log-alpha,
  normaliser, agent step, RNG key, vector env state, vector step and, unless ``save_buffer=False``,
  the replay buffer), saved as a nested dict keyed by each leaf's pytree path;
* ``manifest``: JSON with the shape, dtype and CRC-32 of every leaf, whether the buffer is in it, the
  algorithm (when the `Checkpointer` is given one) and the agent state's static fields by path (e.g.
  the normaliser's clip, eps, enabled), so that a checkpoint from another config or a damaged file is
  named before any array is used;
* ``meta``: the caller's JSON (config dict, history so far) plus the package versions.

Compatibility is decided by these explicit fields only, never by the Python classes that hold the state
or by how JAX prints a tree structure: a checkpoint restores into any template with the same leaf paths,
shapes and dtypes, the same static fields and the same algorithm. A format-1 manifest has neither the
algorithm nor the static fields but the tree structure as a string (it names the state classes and
changes with JAX versions), which is not compared: its leaves are (`tests/fixtures/ckpt_v1` holds format-1
checkpoints; `tests/test_agents.py` restores and resumes them).

Writes are atomic: orbax writes ``<S>.orbax-checkpoint-tmp*`` and renames it to ``<S>`` once every
item is committed, so a process killed mid-write leaves the earlier checkpoints intact, and
`latest_step` only counts finished ``<S>`` folders. Saving copies the carry to the host first
(`jax.device_get`) and writes synchronously, so the carry may be donated to the next chunk as soon
as `save` returns.

Multi-process runs (`tqc_jax.training.processes`; a carry whose arrays span other processes' devices): every
process calls `save` and `restore` with the same arguments. Orbax writes each array's shards from the
process that holds them (a replicated array once) and process 0 writes the JSON items and renames the
folder; the directory must be one that every process sees. No process reads another's shards: the manifest
holds the CRC-32 of a replicated leaf (this process's copy) and, for a leaf sharded over processes, one
CRC-32 per shard (``shards``: start index, shape, crc32; gathered from every process), which each process
checks on the shards it restores. A checkpoint restores in either layout (one process with N devices, or
N devices over several processes): a whole-leaf checksum is checked on a sharded leaf by gathering it, and
per-shard checksums on a whole array by slicing it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import json
import logging
import re
import sys
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any, Dict, List, Optional, Tuple

import jax
import numpy as np
import orbax.checkpoint as ocp

from tqc_platform import package_versions
from tqc_platform.errors import InputError

if TYPE_CHECKING:  # importing the loop would pull in the env registry
    from tqc_jax.training.loop import TrainCarry

FORMAT_VERSION = 2
READABLE_FORMATS = (1, 2)
_STEP_DIR = re.compile(r"^\d+$")
_UNFINISHED = re.compile(r"^\d+(\.orbax-checkpoint-tmp.*)?$")
_ITEMS = ("state", "manifest", "meta")


class CheckpointError(InputError, RuntimeError):
    """A checkpoint is missing, incomplete, damaged or does not match the template. One line, with the path."""


# ------------------------------------------------------------------------------------- pytree layout
def _key_str(entry) -> str:
    for attr in ("key", "name", "idx"):
        if hasattr(entry, attr):
            return str(getattr(entry, attr))
    return str(entry)


def _flatten(tree) -> Tuple[List[Tuple[str, ...]], List[Any], Any]:
    """(paths, leaves, treedef) with each path a tuple of strings ('agent', 'actor_params', 'params', ...)."""
    with_path, treedef = jax.tree_util.tree_flatten_with_path(tree)
    paths = [tuple(_key_str(e) for e in p) for p, _ in with_path]
    if len(set(paths)) != len(paths):
        raise CheckpointError("two leaves of the training state map to the same checkpoint path")
    return paths, [leaf for _, leaf in with_path], treedef


def _is_prng_key(x) -> bool:
    dtype = getattr(x, "dtype", None)
    return dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


def _leaf_spec(x) -> Tuple[Tuple[int, ...], str]:
    """(shape, dtype name) as stored: typed PRNG keys are stored as their uint32 key data, dtype 'key<...>'."""
    if _is_prng_key(x):
        data = jax.eval_shape(jax.random.key_data, x)
        return tuple(int(d) for d in data.shape), str(x.dtype)
    return tuple(int(d) for d in np.shape(x)), np.dtype(x.dtype).name


def _nest(paths, values) -> dict:
    out: dict = {}
    for path, v in zip(paths, values):
        node = out
        for k in path[:-1]:
            node = node.setdefault(k, {})
        node[path[-1]] = v
    return out


def _get(nested: dict, path: Tuple[str, ...]):
    for k in path:
        nested = nested[k]
    return nested


def _crc(x: np.ndarray) -> int:
    return zlib.crc32(np.ascontiguousarray(x).reshape(-1).view(np.uint8)) & 0xFFFFFFFF


def _path_str(path: Tuple[str, ...]) -> str:
    return "/".join(path)


# ---------------------------------------------------------------------------------------- directory
def _is_finished_step_dir(p: Path) -> bool:
    """A finished orbax step folder: named by the bare step (tmp folders carry a suffix) and holding our items."""
    return p.is_dir() and bool(_STEP_DIR.match(p.name)) and all((p / item).is_dir() for item in _ITEMS)


def list_steps(directory) -> List[int]:
    """Finished checkpoint steps in `directory`, ascending; incomplete (tmp) folders are ignored."""
    d = Path(directory)
    if not d.is_dir():
        return []
    return sorted(int(p.name) for p in d.iterdir() if _is_finished_step_dir(p))


def unfinished_checkpoints(directory) -> List[Path]:
    """The step folders in `directory` that are not finished checkpoints, by name: ``<S>.orbax-checkpoint-tmp*``
    (a save killed, or out of disk space, before its rename) and ``<S>`` folders without all our items. The
    writer's manager would delete the first kind silently; a resume moves both aside first
    (`tqc_jax.run.salvage`)."""
    d = Path(directory)
    if not d.is_dir():
        return []
    return sorted((p for p in d.iterdir() if p.is_dir() and _UNFINISHED.match(p.name) and not _is_finished_step_dir(p)),
                  key=lambda p: p.name)


def _manager_options(keep: int, writer: bool) -> "ocp.CheckpointManagerOptions":
    """Synchronous saves keeping `keep` steps. Only the writer creates the folder, deletes old steps and
    removes tmp folders left by killed writes; a reader touches nothing (another process may be writing).

    Options this orbax version does not know are left out (all of them exist in orbax >= 0.5)."""
    if writer:
        wanted = dict(max_to_keep=keep, create=True, enable_async_checkpointing=False, cleanup_tmp_directories=True)
    else:
        wanted = dict(max_to_keep=None, create=False, enable_async_checkpointing=False, cleanup_tmp_directories=False)
    known = {f.name for f in dataclasses.fields(ocp.CheckpointManagerOptions)}
    return ocp.CheckpointManagerOptions(**{k: v for k, v in wanted.items() if k in known})


def _is_closed_loop_callback(hook_args) -> bool:
    """An unraisable "RuntimeError: Event loop is closed": a read that orbax abandoned when another one failed,
    finishing on one of tensorstore's threads after orbax closed the event loop it was awaited in."""
    e = getattr(hook_args, "exc_value", None)
    return isinstance(e, RuntimeError) and str(e) == "Event loop is closed"


@contextlib.contextmanager
def _quiet_abandoned_reads():
    """Around an orbax read. When one read of a restore fails, orbax closes the event loop it awaited the
    others in; they finish on tensorstore's threads at any moment after (during the restore, or later) and
    each prints a "RuntimeError: Event loop is closed" traceback through `sys.unraisablehook`. They are part
    of the failure the CheckpointError reports, so while reading, and after a failed read for the rest of the
    process, those (and only those) are dropped; every other unraisable goes to the previous hook."""
    previous = sys.unraisablehook
    if getattr(previous, "_tqc_quiet_reads", False):  # already installed (a failed read before, or nested)
        yield
        return

    def hook(args):
        if not _is_closed_loop_callback(args):
            previous(args)

    hook._tqc_quiet_reads = True  # type: ignore[attr-defined]
    sys.unraisablehook = hook
    yield  # on an exception the filter stays: the abandoned reads may finish later
    if sys.unraisablehook is hook:
        sys.unraisablehook = previous


def _collect_quietly() -> None:
    """After a failed read, orbax leaves asyncio futures holding the same error; collect them now without
    asyncio logging each one ("Future exception was never retrieved"), so the CheckpointError stands alone."""
    log = logging.getLogger("asyncio")
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        gc.collect()
    finally:
        log.setLevel(level)


def _first_line(e: BaseException, limit: int = 300) -> str:
    """'Type: first line of the message', without tensorstore's spec dump, at most `limit` characters."""
    lines = str(e).strip().splitlines()
    text = lines[0].split(" [tensorstore_spec")[0] if lines else ""
    if ": Error " in text:  # tensorstore's chain of contexts: the innermost one names the file and the fault
        text = "Error " + text.rsplit(": Error ", 1)[1]
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


# ---------------------------------------------------------------------------------------- checkpointer
class Checkpointer:
    """Saves and restores `TrainCarry` checkpoints under `directory`, keeping the newest `keep`.

    `algo` (the run's `TrainConfig.algo`) is written into every checkpoint and, on restore, must match the
    checkpoint's (where both are known)."""

    def __init__(self, directory, keep: int = 3, save_buffer: bool = True, algo: Optional[str] = None):
        if not isinstance(keep, int) or isinstance(keep, bool) or keep <= 0:
            raise ValueError(f"keep must be a positive integer, got {keep!r}")
        self.directory = Path(directory).expanduser().absolute()
        self.keep = keep
        self.save_buffer = bool(save_buffer)
        self.algo = algo
        self._writer: Optional[ocp.CheckpointManager] = None
        self._reader: Optional[ocp.CheckpointManager] = None

    def __repr__(self) -> str:
        return (f"Checkpointer({str(self.directory)!r}, keep={self.keep}, save_buffer={self.save_buffer}, "
                f"algo={self.algo!r})")

    def _write_manager(self) -> ocp.CheckpointManager:
        """The manager that saves: it creates the folder and removes tmp folders left by killed writes
        (in a multi-process run process 0 does, and orbax makes the others wait for it)."""
        if self._writer is None:
            if jax.process_index() == 0:
                self.directory.mkdir(parents=True, exist_ok=True)
            self._writer = ocp.CheckpointManager(self.directory, options=_manager_options(self.keep, writer=True))
        return self._writer

    def _read_manager(self) -> ocp.CheckpointManager:
        """A manager that only reads: it never deletes anything (another process may be writing)."""
        if self._writer is not None:
            return self._writer
        if self._reader is None:
            self._reader = ocp.CheckpointManager(self.directory, options=_manager_options(self.keep, writer=False))
        return self._reader

    def close(self) -> None:
        for m in (self._writer, self._reader):
            if m is not None:
                m.close()
        self._writer = self._reader = None

    def __enter__(self) -> "Checkpointer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------ query
    def all_steps(self) -> List[int]:
        return list_steps(self.directory)

    def latest_step(self) -> Optional[int]:
        """The newest finished checkpoint's step, or None. Incomplete (killed mid-write) folders don't count."""
        steps = self.all_steps()
        return steps[-1] if steps else None

    # ------------------------------------------------------------------------------------------- save
    def save(self, step: int, carry: "TrainCarry", meta: Optional[Dict[str, Any]] = None) -> Path:
        """Writes checkpoint `step` (the caller's step count, e.g. env steps) and returns its folder.

        `meta` must be JSON-serialisable; the package versions are added under "versions" unless present.
        Steps must increase: an existing or older step raises `CheckpointError` (nothing is overwritten)."""
        if not isinstance(step, (int, np.integer)) or isinstance(step, bool) or step < 0:
            raise CheckpointError(f"checkpoint step must be a non-negative integer, got {step!r}")
        step = int(step)
        latest = self.latest_step()
        if latest is not None and step <= latest:
            raise CheckpointError(
                f"{self.directory}: cannot save step {step}, checkpoint step {latest} already exists "
                "(steps must increase; use a new directory to branch from an older checkpoint)"
            )
        meta = dict(meta or {})
        meta.setdefault("versions", package_versions())
        try:
            json.dumps(meta)
        except (TypeError, ValueError) as e:
            raise CheckpointError(f"{self.directory}: meta for step {step} is not JSON-serialisable: {e}") from None
        state, manifest = self._state_and_manifest(step, carry)
        manager = self._write_manager()
        manager.save(
            step,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(state),
                manifest=ocp.args.JsonSave(manifest),
                meta=ocp.args.JsonSave(meta),
            ),
        )
        manager.wait_until_finished()
        if step not in self.all_steps():
            raise CheckpointError(f"{self.directory}: orbax did not write checkpoint step {step}")
        return self.directory / str(step)

    def _state_and_manifest(self, step: int, carry: "TrainCarry") -> Tuple[Dict[str, Any], Dict[str, Any]]:
        """What `save` writes of `carry`: the nested arrays orbax stores (zero-size leaves left out: orbax refuses
        them, and the manifest alone describes them) and the manifest (format, step, algo, the agent's static
        fields, each leaf's shape, dtype and checksum)."""
        tree = carry if self.save_buffer else carry.replace(buffer=None)
        paths, leaves, _ = _flatten(tree)
        specs = [_leaf_spec(x) for x in leaves]
        data = [jax.random.key_data(x) if _is_prng_key(x) else x for x in leaves]
        if _spans_processes(data):  # each process writes its shards; no host holds the whole carry
            host = data
            checksums = _global_checksums(data)
        else:
            host = [np.asarray(x) for x in jax.device_get(data)]
            checksums = [{"crc32": _crc(x)} for x in host]
        manifest = {
            "format": FORMAT_VERSION,
            "step": step,
            "has_buffer": self.save_buffer,
            "algo": self.algo,
            "agent_static": static_fields(carry.agent),
            "leaves": {
                _path_str(p): _manifest_entry(s, d, c, leaf)
                for p, (s, d), c, leaf in zip(paths, specs, checksums, leaves)
            },
        }
        stored = [(p, x) for p, x in zip(paths, host) if np.prod(np.shape(x)) > 0]
        return _nest([p for p, _ in stored], [x for _, x in stored]), manifest

    # ---------------------------------------------------------------------------------------- restore
    def _resolve(self, step: Optional[int]) -> Tuple[int, Path, str]:
        """(step, its folder, a hint naming the other steps) for `step` or the latest; CheckpointError if none."""
        d = self.directory
        if not d.is_dir():
            raise CheckpointError(f"checkpoint directory {d} does not exist")
        steps = self.all_steps()
        if not steps:
            raise CheckpointError(f"no finished checkpoint in {d}")
        if step is None:
            step = steps[-1]
        if step not in steps:
            raise CheckpointError(f"no checkpoint step {step} in {d} (available: {', '.join(map(str, steps))})")
        others = [s for s in steps if s != step]
        hint = f" (other checkpoints: {', '.join(map(str, others))})" if others else ""
        return step, d / str(step), hint

    def read_meta(self, step: Optional[int] = None) -> Dict[str, Any]:
        """The JSON meta of checkpoint `step` (default: the latest) without reading any array, e.g. to
        rebuild the config (`config.from_dict(meta["config"])`) and the Trainer before `restore`."""
        step, where, hint = self._resolve(step)
        try:
            with _quiet_abandoned_reads():
                return self._read_manager().restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        except Exception as e:
            message = f"{where}: cannot read the meta: {_first_line(e)}{hint}"
        _collect_quietly()
        raise CheckpointError(message)

    def read_manifest(self, step: Optional[int] = None) -> Dict[str, Any]:
        """The JSON manifest of checkpoint `step` (default: the latest): format, algo, leaves, static fields."""
        step, where, hint = self._resolve(step)
        try:
            return self._read_manager().restore(step, args=ocp.args.Composite(manifest=ocp.args.JsonRestore()))["manifest"]
        except Exception as e:
            raise CheckpointError(f"{where}: cannot read the manifest: {_first_line(e)}{hint}") from None

    def restore(self, template: "TrainCarry", step: Optional[int] = None) -> Tuple["TrainCarry", Dict[str, Any]]:
        """(carry, meta) of checkpoint `step` (default: the latest), laid out like `template`.

        `template` is a carry of the same config, e.g. `trainer.init()` (its leaves may also be
        `jax.ShapeDtypeStruct`s from `jax.eval_shape`, unless the checkpoint has no buffer). Arrays go to
        the template leaves' devices. A checkpoint saved without its buffer keeps the template's buffer."""
        step, where, hint = self._resolve(step)
        try:
            with _quiet_abandoned_reads():
                return self._restore(template, step, where)
        except CheckpointError as e:
            message = f"{e}{hint}"
        except Exception as e:  # orbax/tensorstore raise many kinds for damaged files
            message = f"{where}: cannot read checkpoint: {_first_line(e)}{hint}"
        _collect_quietly()
        raise CheckpointError(message)

    def _restore(self, template, step: int, where: Path):
        manager = self._read_manager()
        manifest, meta = self._read_head(manager, step, where)
        has_buffer = bool(manifest["has_buffer"])
        tree = template if has_buffer else template.replace(buffer=None)
        paths, leaves, treedef = _flatten(tree)
        stored = manifest["leaves"]
        stored_algo = manifest.get("algo")
        if stored_algo is not None and self.algo is not None and stored_algo != self.algo:
            raise CheckpointError(f"{where}: the checkpoint is of a {stored_algo} agent, this run's agent is {self.algo}")
        _check_layout(where, paths, leaves, stored)
        if "agent_static" in manifest:
            _check_static(where, manifest["agent_static"], static_fields(template.agent))

        multi = _spans_processes(leaves)  # read straight into the template's shardings, each process its shards
        restored = _read_state(manager, step, paths, leaves, stored, multi)
        new_leaves = [_restored_leaf(where, restored, p, x, stored[_path_str(p)], multi) for p, x in zip(paths, leaves)]
        carry = jax.tree_util.tree_unflatten(treedef, new_leaves)
        if not has_buffer:
            if any(isinstance(x, jax.ShapeDtypeStruct) for x in jax.tree_util.tree_leaves(template.buffer)):
                raise CheckpointError(f"{where}: the checkpoint has no replay buffer and the template's buffer is abstract; "
                                      "pass a concrete template such as trainer.init()")
            carry = carry.replace(buffer=template.buffer)
        return carry, meta

    @staticmethod
    def _read_head(manager, step: int, where: Path) -> Tuple[Dict[str, Any], Dict[str, Any]]:
        """The manifest and meta of checkpoint `step`, the manifest's format checked."""
        try:
            head = manager.restore(
                step, args=ocp.args.Composite(manifest=ocp.args.JsonRestore(), meta=ocp.args.JsonRestore())
            )
        except Exception as e:
            raise CheckpointError(f"{where}: cannot read the manifest/meta: {_first_line(e)}") from None
        manifest, meta = head["manifest"], head["meta"]
        if not isinstance(manifest, dict) or manifest.get("format") not in READABLE_FORMATS:
            raise CheckpointError(f"{where}: unknown checkpoint format {manifest.get('format') if isinstance(manifest, dict) else manifest!r}")
        return manifest, meta


def _read_state(manager, step: int, paths, leaves, stored, multi: bool) -> Dict[str, Any]:
    """The stored arrays of checkpoint `step` (the nested dict orbax wrote), read into the template's targets;
    zero-size leaves are not stored (`Checkpointer._state_and_manifest`)."""
    to_read = [(p, x) for p, x in zip(paths, leaves) if int(np.prod(stored[_path_str(p)]["shape"])) > 0]
    if not to_read:
        return {}
    targets = [_restore_target(stored[_path_str(p)], x, multi) for p, x in to_read]
    out = manager.restore(
        step,
        args=ocp.args.Composite(state=ocp.args.StandardRestore(_nest([p for p, _ in to_read], targets))),
    )
    return out["state"]


def _restored_leaf(where: Path, restored, p, x, spec: Dict[str, Any], multi: bool):
    """Leaf `p` of the restored carry: read (or, zero-size, made) with the manifest's shape and dtype, its
    checksum checked, on the template leaf `x`'s device."""
    shape, dtype = tuple(spec["shape"]), np.dtype(_storage_dtype(spec["dtype"]))
    if int(np.prod(shape)) == 0:
        value = np.zeros(shape, dtype)
    else:
        value = _get(restored, p)
        value = value if multi else np.asarray(value)
        if tuple(value.shape) != shape or np.dtype(value.dtype) != dtype:
            raise CheckpointError(f"{where}: {_path_str(p)} was read as {value.dtype}{list(value.shape)}, "
                                  f"the manifest says {dtype}{list(shape)}")
    if not checksum_ok(value, spec):
        raise CheckpointError(f"{where}: {_path_str(p)} is damaged (checksum mismatch)")
    return _to_device(value, x, spec)

def _json_value(v):
    if v is None or isinstance(v, (bool, int, float, str)):
        return v
    if isinstance(v, (np.generic,)):
        return v.item()
    if isinstance(v, (list, tuple)):
        return [_json_value(x) for x in v]
    return repr(v)


def static_fields(tree, path: Tuple[str, ...] = ()) -> Dict[str, Any]:
    """The static (non-pytree) fields of every `flax.struct` dataclass in `tree`, by path
    ("obs_norm/clip": 5.0, ...), as JSON values. Dicts, lists and tuples are searched for such dataclasses;
    array leaves add nothing."""
    out: Dict[str, Any] = {}
    if dataclasses.is_dataclass(tree) and not isinstance(tree, type):
        for f in dataclasses.fields(tree):
            value = getattr(tree, f.name)
            if f.metadata.get("pytree_node", True):
                out.update(static_fields(value, path + (f.name,)))
            else:
                out[_path_str(path + (f.name,))] = _json_value(value)
    elif isinstance(tree, dict):
        for k in sorted(tree, key=str):
            out.update(static_fields(tree[k], path + (str(k),)))
    elif isinstance(tree, (list, tuple)):
        names = getattr(tree, "_fields", None) or [str(i) for i in range(len(tree))]
        for name, value in zip(names, tree):
            out.update(static_fields(value, path + (name,)))
    return out


def _check_static(where: Path, stored: Dict[str, Any], template: Dict[str, Any]) -> None:
    """The agent's static fields are the template's (the same names, the same values)."""
    for name in sorted(set(stored) | set(template)):
        if name not in template or name not in stored:
            side = "checkpoint" if name in stored else "template"
            raise CheckpointError(f"{where}: the agent's static settings differ: {name} is only in the {side}: "
                                  "a different config?")
        if stored[name] != template[name]:
            raise CheckpointError(f"{where}: the agent's static settings differ: {name} is {stored[name]!r} in the "
                                  f"checkpoint but {template[name]!r} in the template: a different config?")


def _storage_dtype(name: str) -> str:
    return "uint32" if name.startswith("key<") else name


def _check_layout(where: Path, paths, leaves, stored: Dict[str, Any]) -> None:
    """Every template leaf is in the checkpoint with the same shape and dtype, and nothing else is."""
    names = [_path_str(p) for p in paths]
    missing = [n for n in names if n not in stored]
    extra = sorted(set(stored) - set(names))
    if missing or extra:
        parts = []
        if missing:
            parts.append(f"missing {missing[0]}" + (f" and {len(missing) - 1} more" if len(missing) > 1 else ""))
        if extra:
            parts.append(f"unexpected {extra[0]}" + (f" and {len(extra) - 1} more" if len(extra) > 1 else ""))
        raise CheckpointError(f"{where}: the checkpoint's state tree does not match the template "
                              f"({'; '.join(parts)}): a different config or env?")
    for n, x in zip(names, leaves):
        shape, dtype = _leaf_spec(x)
        s = stored[n]
        if tuple(s["shape"]) != shape or s["dtype"] != dtype:
            raise CheckpointError(f"{where}: {n} is {s['dtype']}{list(s['shape'])} in the checkpoint but "
                                  f"{dtype}{list(shape)} in the template: a different config or env?")


def _manifest_entry(shape, dtype: str, checksum: Dict[str, Any], leaf) -> Dict[str, Any]:
    entry = {"shape": list(shape), "dtype": dtype, **checksum}
    if _is_prng_key(leaf):
        entry["impl"] = str(jax.random.key_impl(leaf))
    return entry


def _to_device(value, like, spec: Dict[str, Any]):
    """Puts a restored host array where the template leaf lives (a jax.Array's sharding, or the default device);
    an array restored into its sharding already (multi-process) stays where it is."""
    if isinstance(like, np.ndarray):
        return value
    sharding = getattr(like, "sharding", None)
    if "impl" in spec:
        value = jax.random.wrap_key_data(value, impl=spec["impl"])
    if isinstance(value, jax.Array) and not value.is_fully_addressable:
        return value
    return jax.device_put(value, sharding) if sharding is not None else jax.device_put(value)


# ------------------------------------------------------------------------------ multi-process layout
def _spans_processes(leaves) -> bool:
    """Whether some leaf lives (partly) on another process's devices: the multi-process save/restore."""
    for x in leaves:
        sharding = getattr(x, "sharding", None)
        if sharding is not None and not sharding.is_fully_addressable:
            return True
    return False


def _starts(index) -> List[int]:
    return [int(sl.start or 0) for sl in index]


def _global_checksums(arrays) -> List[Dict[str, Any]]:
    """Per leaf: {"crc32"} of a replicated (or process-local) array from this process's copy, or {"shards":
    [{"start", "shape", "crc32"}, ...]} of one sharded over processes, every shard's CRC computed by the
    process holding it and gathered from all (a collective: every process calls it with the same leaves)."""
    from tqc_jax.training import processes as distributed

    out: List[Optional[Dict[str, Any]]] = []
    mine = []  # [leaf, start, shape, crc] of the shards this process holds (one replica each)
    for i, x in enumerate(arrays):
        if x.sharding.is_fully_replicated or x.sharding.is_fully_addressable:
            local = x.addressable_data(0) if x.sharding.is_fully_replicated else x
            out.append({"crc32": _crc(np.asarray(local))})
            continue
        out.append(None)
        for shard in x.addressable_shards:
            if shard.replica_id == 0:
                data = np.asarray(shard.data)
                mine.append([i, _starts(shard.index), list(data.shape), _crc(data)])
    if any(entry is None for entry in out):
        gathered = [s for everyone in distributed.allgather_json(mine) for s in everyone]
        for i in range(len(out)):
            if out[i] is None:
                shards = sorted(({"start": st, "shape": sh, "crc32": c} for j, st, sh, c in gathered if j == i),
                                key=lambda e: e["start"])
                out[i] = {"shards": shards}
    return out  # type: ignore[return-value]


def _restore_target(spec: Dict[str, Any], like, multi: bool):
    """What orbax reads a stored leaf into: a host array, or (multi-process) the template leaf's sharding."""
    shape, dtype = tuple(spec["shape"]), np.dtype(_storage_dtype(spec["dtype"]))
    if multi:
        return jax.ShapeDtypeStruct(shape, dtype, sharding=like.sharding)
    return np.empty(shape, dtype)


def checksum_ok(value, spec: Dict[str, Any]) -> bool:
    """The stored CRC-32(s) of a leaf against what was read (a host array, or a multi-process jax.Array of
    which this process checks the shards it holds)."""
    sharded = isinstance(value, jax.Array) and not value.sharding.is_fully_addressable
    if "crc32" in spec:
        if not sharded:
            return _crc(np.asarray(value)) == spec["crc32"]
        if value.sharding.is_fully_replicated:
            return _crc(np.asarray(value.addressable_data(0))) == spec["crc32"]
        from jax.experimental import multihost_utils  # saved by one process, restored over several

        return _crc(np.asarray(multihost_utils.process_allgather(value, tiled=True))) == spec["crc32"]
    stored = {tuple(e["start"]): e for e in spec["shards"]}
    if not sharded:  # saved over several processes, restored by one: check the saved shards' slices
        whole = np.asarray(value)
        return all(_crc(whole[tuple(slice(a, a + n) for a, n in zip(e["start"], e["shape"]))]) == e["crc32"]
                   for e in spec["shards"])
    for shard in value.addressable_shards:
        if shard.replica_id != 0:
            continue
        data = np.asarray(shard.data)
        entry = stored.get(tuple(_starts(shard.index)))
        if entry is None or list(data.shape) != entry["shape"] or _crc(data) != entry["crc32"]:
            return False
    return True
