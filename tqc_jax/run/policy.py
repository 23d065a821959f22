"""Exported policies: the deterministic actor as NumPy arrays, and a pure-NumPy loader that runs anywhere.

`export_policy(loop, agent_state, path)` writes what the agent's network factory declares for its actor
(`agent.networks.export_actor`, `tqc_jax.agents.networks`):

* ``actor.npz``: the actor's params as flat arrays named by their flax path ("params/MLP_0/Dense_0/kernel"),
* ``normalizer.npz``: the input normaliser (mean, std, clip, enabled),
* ``config.json``: the env name, the observation layout (flat, or goal with the key order
  [observation, desired_goal] and their sizes), the action size, the actor's entry (``actor``), the full
  `TrainConfig` dict, the package versions and (``files``) the sha256 of the two .npz files. For the built-in
  actor (a `TanhGaussianActor` MLP, kind "tanh_gaussian_mlp", the entry carries no "kind") the entry is its
  layers and activation, the log-std bounds, the dtype the actor computed in while training
  (``actor.compute_dtype``) and the one the loader computes in (``actor.inference_dtype``, always float32).
  Another factory's actor is written with its own entry, whose "kind" names it.

An export is whole or absent to every reader (`write_export`, `read_export`): a new one is written as a hidden
folder and renamed into place; one written over an existing export replaces its files one by one (config.json
last, every name always there), and `load_policy` reads the three files as bytes and checks them against
config.json's checksums, reading again while a writer is between its renames. The layout is the same as
before the checksums: an older loader reads a new export (it ignores ``files``; during an overwrite it may
pair files of two exports, but never finds one missing), and this loader reads an older export (such as the
repository's policies/) unchecked.

`load_policy(path)` (for the kinds of `NUMPY_ACTOR_KINDS`; any other is refused in one line, and
`read_actor_params(path)` gives its params to run with its factory's inference function) returns a `Policy`:
``policy(obs) -> action`` for a NumPy array or a Gymnasium-style dict observation, batched or not, computed as
tanh(mean) of the actor MLP in NumPy
float32. An actor trained with ``--agent.compute-dtype bfloat16`` (float32 params, bfloat16 matmuls and
activations) therefore runs in float32 here: its actions differ from the training-time ones by the
bfloat16 rounding (8 significand bits: differences of the order of a percent in the pre-tanh mean);
`Policy.trained_compute_dtype` says which it was, and its repr says so. This module imports only the standard library and NumPy at load time (the exporter touches the
loop's objects, and the Gymnasium wrapper imports gymnasium when it is first used), so the file can
be copied next to an exported policy and used where neither JAX nor this package is installed.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import secrets
import shutil
import time
import zipfile
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Tuple

import numpy as np

EXPORT_FORMAT = 1
INFERENCE_DTYPE = "float32"
GOAL_KEYS = ("observation", "desired_goal")
_FILES = ("config.json", "actor.npz", "normalizer.npz")
CHECKSUMS_KEY = "files"
"""config.json's {file name: sha256 hex digest} of the export's .npz files, which `read_export` checks."""
TANH_GAUSSIAN_MLP = "tanh_gaussian_mlp"  # the built-in actor's kind (`tqc_jax.agents.networks`)
NUMPY_ACTOR_KINDS = (TANH_GAUSSIAN_MLP,)
"""The actor kinds this loader runs (an export's config.json "actor"."kind"; absent means the built-in one)."""
_LOCK_WAIT_S = 10.0
_READ_TRIES = 20


try:  # the project's bad-input error, where this file runs inside the package (alone, a plain ValueError)
    from tqc_platform.errors import InputValueError as _BadInput
except ImportError:  # pragma: no cover - the file copied next to an export
    _BadInput = ValueError


class PolicyError(_BadInput):
    """A missing or damaged export, or an observation/space that does not fit it. One line, naming the culprit."""


class PolicyTypeError(PolicyError, TypeError):
    """An argument of `load_policy` / `export_policy` of the wrong type, named with what was expected."""


def _check_path(where: str, path) -> Path:
    if isinstance(path, bool) or not isinstance(path, (str, os.PathLike)):
        raise PolicyTypeError(f"{where}: path must be a str or os.PathLike (the export's folder), got "
                              f"{type(path).__name__} {path!r}")
    return Path(path).expanduser()


# ------------------------------------------------------------------------------ whole or absent on disk
def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _temp_name(name: str) -> str:
    return f".{name}.tmp-{os.getpid()}-{secrets.token_hex(4)}"


def _write_file(file: Path, data: bytes) -> None:
    """`data` as the new file `file` (mode 0o666 less the umask, as `open` creates it), flushed to the disk."""
    with open(file, "xb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def _fsync_folder(folder: Path) -> None:
    with contextlib.suppress(OSError, AttributeError):  # best effort: not every OS opens folders
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _flock(fd: int, exclusive: bool) -> bool:
    import fcntl

    mode = (fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH) | fcntl.LOCK_NB
    deadline = time.monotonic() + _LOCK_WAIT_S
    while True:
        try:
            fcntl.flock(fd, mode)
            return True
        except BlockingIOError:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.002)
        except OSError:  # a filesystem without flock
            return False


@contextlib.contextmanager
def _folder_lock(folder: Path, exclusive: bool):
    """flock(2) on the folder itself (no lock file): exclusive for a writer replacing an export's files, shared
    for a reader that found them mixed. Yields whether the lock is held: False where the OS or the filesystem
    has no flock, or after `_LOCK_WAIT_S` seconds of waiting (the caller goes on without it)."""
    try:
        import fcntl  # noqa: F401 - POSIX only

        fd = os.open(folder, os.O_RDONLY)
    except (ImportError, OSError):
        fd = None
    try:
        yield fd is not None and _flock(fd, exclusive)
    finally:
        if fd is not None:
            os.close(fd)  # releases the lock


def _write_new_folder(path: Path, blobs: Mapping[str, bytes]) -> bool:
    """The export as a hidden folder beside `path`, renamed onto `path` (absent or empty): atomic. False where
    `path` got files meanwhile (another export), so that the caller replaces them instead."""
    tmp = path.with_name(_temp_name(path.name))
    os.mkdir(tmp)  # mode 0o777 less the umask
    try:
        for name, data in blobs.items():
            _write_file(tmp / name, data)
        try:
            os.rename(tmp, path)
        except OSError:
            if not path.is_dir():
                raise
            return False
        _fsync_folder(path.parent)
        return True
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _replace_files(path: Path, blobs: Mapping[str, bytes]) -> None:
    """Every file of `blobs` written under a hidden name in `path`, then each renamed over its old one in the
    order of `blobs` (config.json last): every name is always there and always one whole file."""
    temps: Dict[str, Path] = {}
    try:
        for name, data in blobs.items():
            temps[name] = path / _temp_name(name)
            _write_file(temps[name], data)
        for name, tmp in temps.items():
            os.replace(tmp, path / name)
        _fsync_folder(path)
    finally:
        for tmp in temps.values():
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()


def write_export(path: Path, arrays: Mapping[str, Mapping[str, np.ndarray]], config: Mapping[str, Any]) -> None:
    """Writes the export folder `path`: each entry of `arrays` as an .npz file, then `config` as config.json with
    the files' sha256 under `CHECKSUMS_KEY`. Whole or absent for every `load_policy`:

    * an absent (or empty) `path` is written as a hidden folder beside it and renamed into place;
    * an existing export is replaced in place under an exclusive flock of the folder (two writers take turns):
      the new files are written under hidden names, then each is renamed over its old one, config.json last. A
      file is always there and always whole; a reader that reads between two renames gets files of two exports,
      which their checksums show (`read_export` reads again).

    Files get mode 0o666 and folders 0o777, less the user's umask (like any file the user writes)."""
    blobs = {name: _npz_bytes(a) for name, a in arrays.items()}
    _write_blobs(path, blobs, config)


def _write_blobs(path: Path, blobs: Dict[str, bytes], config: Mapping[str, Any]) -> None:
    """`write_export` of the .npz files' bytes `blobs` and `config` (its checksums made here)."""
    if path.exists() and not path.is_dir():
        raise PolicyError(f"policy export {path} is a file, not a folder")
    config = dict(config, **{CHECKSUMS_KEY: {name: _sha256(b) for name, b in blobs.items()}})
    blobs = dict(blobs, **{"config.json": json.dumps(config, indent=2, sort_keys=True).encode()})
    path.parent.mkdir(parents=True, exist_ok=True)
    if not (path.is_dir() and any(path.iterdir())) and _write_new_folder(path, blobs):
        return
    with _folder_lock(path, exclusive=True):
        _replace_files(path, blobs)


def _read_files(path: Path) -> Dict[str, bytes]:
    try:
        is_dir = path.is_dir()
    except OSError as e:  # e.g. a name too long for the filesystem
        raise PolicyError(f"policy export {path}: {e.strerror or e}") from None
    if not is_dir:
        raise PolicyError(f"policy export {path} does not exist or is not a folder")
    blobs = {}
    for name in _FILES:
        try:
            blobs[name] = (path / name).read_bytes()
        except FileNotFoundError:
            raise PolicyError(f"policy export is incomplete: {path / name} is missing") from None
        except OSError as e:
            raise PolicyError(f"cannot read {path / name}: {e.strerror or e}") from None
    return blobs


def _mismatched(blobs: Mapping[str, bytes]) -> Optional[str]:
    """The first file whose sha256 is not the one config.json records (None: all match, or no checksums)."""
    try:
        sums = json.loads(blobs["config.json"]).get(CHECKSUMS_KEY)
    except (ValueError, AttributeError):
        return None  # a damaged config.json: `load_policy` names it
    if not isinstance(sums, Mapping):
        return None  # an export written before the checksums (e.g. the repository's policies/): read as it is
    return next((name for name, data in blobs.items() if name in sums and sums[name] != _sha256(data)), None)


def read_export(path) -> Dict[str, bytes]:
    """The bytes of config.json, actor.npz and normalizer.npz of the export `path`, all of one export.

    Files whose checksums disagree with config.json are read again (a writer was between its renames), under a
    shared flock of the folder from the second try on, which waits for a writer's renames to end; still
    disagreeing files under the lock (or, without flock, the same bytes twice) are damaged: `PolicyError`."""
    path = Path(path)
    previous = None
    for attempt in range(_READ_TRIES):
        with _folder_lock(path, exclusive=False) if attempt else contextlib.nullcontext(False) as locked:
            blobs = _read_files(path)
        bad = _mismatched(blobs)
        if bad is None:
            return blobs
        if locked or blobs == previous:
            raise PolicyError(f"{path / bad} is damaged: its sha256 is not the one {path / 'config.json'} records "
                              "(changed after the export; export it again)")
        previous = blobs
        time.sleep(0.02 * (attempt + 1))
    raise PolicyError(f"policy export {path} kept changing while being read ({_READ_TRIES} tries): is another "
                      "process exporting into it?")


def copy_export(src, dst) -> Path:
    """Copies the export `src` to the folder `dst` (replacing an export there), whole or absent for every reader
    of either: `src` is read as one export (`read_export`), `dst` written as `write_export` writes (with
    checksums, also where `src` is an export from before them). Returns `dst`."""
    src, dst = _check_path("copy_export", src), _check_path("copy_export", dst).absolute()
    blobs = read_export(src)
    try:
        config = json.loads(blobs.pop("config.json"))
        config.pop(CHECKSUMS_KEY, None)
    except (ValueError, AttributeError) as e:
        raise PolicyError(f"{src / 'config.json'} is damaged: {type(e).__name__}: {e}") from None
    _write_blobs(dst, blobs, config)
    return dst


# --------------------------------------------------------------------------------------------- export
def _flatten_params(tree: Mapping, prefix: Tuple[str, ...] = ()) -> Dict[str, np.ndarray]:
    out: Dict[str, np.ndarray] = {}
    for k, v in tree.items():
        path = prefix + (str(k),)
        if isinstance(v, Mapping):
            out.update(_flatten_params(v, path))
        else:
            out["/".join(path)] = np.asarray(v, dtype=np.float32)
    return out


def _check_tanh_gaussian_mlp(flat: Dict[str, np.ndarray], actor: Dict[str, Any], obs_size: int,
                             action_size: int) -> None:
    """The export of a TanhGaussianActor MLP: its Dense layers are exactly `actor["layers"]`, the first takes the
    env's flat observation and the last gives the mean and log-std of every action."""
    layers = list(actor["layers"])
    expected = {f"{l}/{p}" for l in layers for p in ("kernel", "bias")}
    if set(flat) != expected:
        raise PolicyError(f"the actor params are not a TanhGaussianActor MLP with {len(layers) - 1} hidden layers: "
                          f"got {sorted(flat)}")
    in_size = flat[f"{layers[0]}/kernel"].shape[0]
    out_size = flat[f"{layers[-1]}/kernel"].shape[1]
    if in_size != obs_size or out_size != 2 * action_size:
        raise PolicyError(f"actor maps {in_size} -> {out_size} but the env has obs size {obs_size} and "
                          f"action size {action_size}")


def actor_kind(actor: Mapping[str, Any]) -> str:
    """The kind of an exported actor (config.json's "actor" entry): its "kind", or the built-in one."""
    return str(actor.get("kind", TANH_GAUSSIAN_MLP))


def _obs_layout(obs_example) -> Dict[str, Any]:
    if isinstance(obs_example, Mapping):
        missing = [k for k in GOAL_KEYS if k not in obs_example]
        if missing:
            raise PolicyError(f"goal observation lacks key(s) {missing}; has {sorted(obs_example)}")
        sizes = [int(obs_example[k].shape[-1]) for k in GOAL_KEYS]
        layout = {"kind": "goal", "keys": list(GOAL_KEYS), "sizes": sizes, "size": sum(sizes)}
        if "achieved_goal" in obs_example:
            layout["achieved_goal_size"] = int(obs_example["achieved_goal"].shape[-1])
        return layout
    return {"kind": "flat", "size": int(obs_example.shape[-1])}


def _check_export_args(loop, agent_state, path, overwrite) -> Path:
    """The types of `export_policy`'s arguments (`PolicyTypeError` naming the one that is not), and an existing
    export refused without `overwrite`. Returns the absolute path."""
    from tqc_jax.training.loop import Loop

    if not isinstance(loop, Loop):
        hint = "; pass program.loop" if isinstance(getattr(loop, "loop", None), Loop) else ""
        raise PolicyTypeError(f"export_policy: loop must be a tqc_jax.training.loop.Loop (e.g. program.loop), got "
                              f"{type(loop).__name__}{hint}")
    if not all(hasattr(agent_state, a) for a in ("actor_params", "obs_norm", "step")):
        hint = "; pass program.agent_state(carry) or carry.agent" if hasattr(agent_state, "agent") else ""
        raise PolicyTypeError(f"export_policy: agent_state must be an agent state (actor_params, obs_norm, step), "
                              f"got {type(agent_state).__name__}{hint}")
    if not isinstance(overwrite, bool):
        raise PolicyTypeError(f"export_policy: overwrite must be True or False, got {overwrite!r}")
    path = _check_path("export_policy", path).absolute()
    if path.exists() and not (path.is_dir() and not any(path.iterdir())) and not overwrite:
        raise FileExistsError(f"policy export {path} already exists (pass overwrite=True to replace it)")
    return path


def export_policy(loop, agent_state, path, overwrite: bool = False, seed: Optional[int] = None) -> Path:
    """Writes the deterministic policy of `agent_state` (an agent state of the `tqc_jax.training.loop.Loop` `loop`,
    e.g. `program.loop`) to the folder `path`: what the agent's network factory declares for its actor
    (`agent.networks.export_actor`, `tqc_jax.agents.networks`), checked here as the NumPy loader will read it
    where it is a kind the loader runs (`NUMPY_ACTOR_KINDS`). A reader (`load_policy`) never sees half an
    export, nor files of two (`write_export`); an existing non-empty `path` raises `FileExistsError` unless
    `overwrite=True`. `seed`: the seed config.json records (`train_config.loop.seed`) where it is not the loop
    config's, as for seed i of a K-seed run, whose loop config holds the run's first seed."""
    path = _check_export_args(loop, agent_state, path, overwrite)
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
        raise PolicyTypeError(f"export_policy: seed must be an integer or None, got {seed!r}")
    flat, actor, layout = _actor_export(loop, agent_state)
    norm = agent_state.obs_norm
    normalizer = {
        "mean": np.asarray(norm.mean, np.float32),
        "std": np.asarray(norm.std, np.float32),
        "clip": np.asarray(norm.clip, np.float32),
        "enabled": np.asarray(bool(norm.enabled)),
    }
    write_export(path, {"actor.npz": flat, "normalizer.npz": normalizer},
                 _export_config(loop, agent_state, actor, layout, seed))
    return path


def _actor_export(loop, agent_state) -> Tuple[Dict[str, np.ndarray], Dict[str, Any], Dict[str, Any]]:
    """(actor.npz's arrays, config.json's "actor" entry, the observation layout) of the loop's agent."""
    networks = getattr(loop.agent, "networks", None)
    if networks is None or not hasattr(networks, "export_actor"):
        raise PolicyError(f"the {loop.cfg.algo} agent names no network factory with an actor export (agent.networks."
                          "export_actor, see tqc_jax.agents.networks); train with --log.no-export-policy")
    params, actor = networks.export_actor(agent_state.actor_params)
    flat, actor = _flatten_params(params), dict(actor)
    layout = _obs_layout(loop.obs_example)
    if actor_kind(actor) in NUMPY_ACTOR_KINDS:  # the loader's checks, at export time
        _check_tanh_gaussian_mlp(flat, actor, layout["size"], int(loop.action_size))
        actor["inference_dtype"] = INFERENCE_DTYPE
    return flat, actor, layout


def _export_config(loop, agent_state, actor: Dict[str, Any], layout: Dict[str, Any],
                   seed: Optional[int] = None) -> Dict[str, Any]:
    import dataclasses

    from tqc_platform import package_versions

    cfg = loop.cfg
    if seed is not None:
        cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, seed=seed))
    return {
        "format": EXPORT_FORMAT,
        "env": cfg.env,
        "env_name": getattr(loop.env, "name", cfg.env),
        "obs_layout": layout,
        "action_size": int(loop.action_size),
        "actor": actor,
        "train_config": dataclasses.asdict(cfg),
        "agent_step": int(np.asarray(agent_state.step)),
        "versions": package_versions(),
    }


# ----------------------------------------------------------------------------------------- inference
def _gelu(x: np.ndarray) -> np.ndarray:
    c = np.float32(math.sqrt(2.0 / math.pi))
    return 0.5 * x * (1.0 + np.tanh(c * (x + np.float32(0.044715) * x**3)))


# The activations of `tqc_jax.core.networks` (every name of `tqc_jax.config.ACTIVATIONS`; a test checks that),
# in float32: gelu is flax's default tanh approximation, silu = x * sigmoid(x) written overflow-free.
NUMPY_ACTIVATIONS = {
    "relu": lambda x: np.maximum(x, 0.0),
    "elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
    "gelu": _gelu,
    "silu": lambda x: x * (0.5 * (1.0 + np.tanh(0.5 * x))),
    "tanh": np.tanh,
}


def _activation(name: str, x: np.ndarray) -> np.ndarray:
    if name not in NUMPY_ACTIVATIONS:
        raise PolicyError(f"unknown activation {name!r}; valid: {', '.join(NUMPY_ACTIVATIONS)}")
    return NUMPY_ACTIVATIONS[name](x)


class Policy:
    """A loaded export. ``policy(obs)`` returns the deterministic action in [-1, 1] as float32.

    `obs` is a flat array (..., D) or, for goal policies, a dict with at least `observation` and
    `desired_goal` (other keys are ignored) or the already-concatenated [observation, desired_goal]."""

    def __init__(self, path: Path, config: Dict[str, Any], weights: List[Tuple[np.ndarray, np.ndarray]],
                 mean: np.ndarray, std: np.ndarray, clip: float, enabled: bool):
        self.path = path
        self.config = config
        self.layout: Dict[str, Any] = config["obs_layout"]
        self.obs_size = int(self.layout["size"])
        self.action_size = int(config["action_size"])
        self.activation = config["actor"]["activation"]
        self._weights = weights
        self._mean, self._std = mean, std
        self._clip = np.float32(clip)
        self._enabled = enabled

    @property
    def layers(self) -> List[Tuple[np.ndarray, np.ndarray]]:
        """The actor MLP's (kernel, bias) pairs, first layer first (the last maps to mean and log-std)."""
        return list(self._weights)

    @property
    def normalizer(self) -> Dict[str, Any]:
        """The input normaliser: {"mean", "std", "clip", "enabled"} (inputs are clip((x - mean) / std))."""
        return {"mean": self._mean, "std": self._std, "clip": float(self._clip), "enabled": bool(self._enabled)}

    @property
    def is_goal(self) -> bool:
        return self.layout["kind"] == "goal"

    @property
    def trained_compute_dtype(self) -> str:
        """The dtype the actor computed in while training ("float32" or "bfloat16"; "float32" for an export
        without the field). This loader always computes in float32 (`INFERENCE_DTYPE`)."""
        return str(self.config["actor"].get("compute_dtype", "float32"))

    def __repr__(self) -> str:
        dtype = self.trained_compute_dtype
        note = "" if dtype == INFERENCE_DTYPE else f", trained in {dtype}, runs in {INFERENCE_DTYPE}"
        return (f"Policy({str(self.path)!r}, env={self.config.get('env')!r}, obs={self.layout['kind']}"
                f"[{self.obs_size}], actions={self.action_size}{note})")

    def flat_obs(self, obs) -> np.ndarray:
        """The network input (..., D) float32 for `obs`, with its shape checked against the export."""
        if isinstance(obs, Mapping):
            if not self.is_goal:
                raise PolicyError(f"this policy takes a flat observation of size {self.obs_size}, got a dict "
                                  f"with keys {sorted(obs)}")
            parts = []
            for key, size in zip(self.layout["keys"], self.layout["sizes"]):
                if key not in obs:
                    raise PolicyError(f"observation dict lacks key {key!r} (has {sorted(obs)})")
                x = np.asarray(obs[key], np.float32)
                if x.ndim == 0 or x.shape[-1] != size:
                    raise PolicyError(f"obs[{key!r}] has shape {x.shape}, expected (..., {size})")
                parts.append(x)
            if parts[0].shape[:-1] != parts[1].shape[:-1]:
                raise PolicyError(f"obs['observation'] {parts[0].shape} and obs['desired_goal'] {parts[1].shape} "
                                  "have different batch shapes")
            return np.concatenate(parts, axis=-1)
        x = np.asarray(obs, np.float32)
        if x.ndim == 0 or x.shape[-1] != self.obs_size:
            what = "[observation, desired_goal]" if self.is_goal else "observation"
            raise PolicyError(f"{what} has shape {x.shape}, expected (..., {self.obs_size})")
        return x

    def __call__(self, obs) -> np.ndarray:
        x = self.flat_obs(obs)
        if self._enabled:
            x = np.clip((x - self._mean) / self._std, -self._clip, self._clip)
        n = len(self._weights)
        for i, (w, b) in enumerate(self._weights):
            x = x @ w + b
            if i < n - 1:
                x = _activation(self.activation, x)
        mean = x[..., : self.action_size]
        return np.tanh(mean).astype(np.float32)


def _read_npz(file: Path, data: bytes) -> Dict[str, np.ndarray]:
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            return {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as e:
        raise PolicyError(f"{file} is damaged: {type(e).__name__}: {e}") from None


def _actor_weights(file: Path, data: bytes, layers: List[str], obs_size: int, action_size: int):
    """The actor's (kernel, bias) pairs from the bytes of actor.npz, their shapes chained from `obs_size` to
    2 x `action_size` and their values finite."""
    arrays = _read_npz(file, data)
    weights = []
    width = obs_size
    for layer in layers:
        try:
            w, b = arrays[f"{layer}/kernel"].astype(np.float32), arrays[f"{layer}/bias"].astype(np.float32)
        except KeyError as e:
            raise PolicyError(f"{file} lacks {e.args[0]}") from None
        if w.ndim != 2 or w.shape[0] != width or b.shape != (w.shape[1],):
            raise PolicyError(f"{file}: {layer} has kernel {w.shape} and bias {b.shape}, "
                              f"expected a kernel ({width}, n) and bias (n,)")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise PolicyError(f"{file}: {layer} holds non-finite weights (NaN or Inf); export the policy of a good "
                              "checkpoint")
        weights.append((w, b))
        width = w.shape[1]
    if width != 2 * action_size:
        raise PolicyError(f"{file}: the last layer has {width} outputs, expected 2 x {action_size}")
    return weights


def check_actor_kind(cfg_file: Path, config) -> None:
    """`PolicyError` unless the export's actor is of a kind this loader runs (`NUMPY_ACTOR_KINDS`)."""
    actor = config.get("actor") if isinstance(config, dict) else None
    if isinstance(actor, dict) and actor_kind(actor) not in NUMPY_ACTOR_KINDS:
        raise PolicyError(f"{cfg_file}: the NumPy loader runs actors of kind {', '.join(NUMPY_ACTOR_KINDS)}, this "
                          f"export's is {actor_kind(actor)!r}: read its params with read_actor_params(path) and run "
                          "them with its network factory's inference function")


def load_policy(path) -> Policy:
    """Loads an export written by `export_policy` of an actor this loader runs (`NUMPY_ACTOR_KINDS`). Raises
    `PolicyError` naming the bad file or value (or the actor kind it cannot run)."""
    path = _check_path("load_policy", path)
    blobs = read_export(path)  # the three files of one export
    cfg_file = path / "config.json"
    try:
        config = json.loads(blobs["config.json"])
    except ValueError as e:
        raise PolicyError(f"{cfg_file} is damaged: {type(e).__name__}: {e}") from None
    check_actor_kind(cfg_file, config)
    try:
        layout = config["obs_layout"]
        actor = config["actor"]
        action_size = int(config["action_size"])
        layers = list(actor["layers"])
        activation = actor["activation"]
        obs_size = int(layout["size"])
    except (ValueError, KeyError, TypeError) as e:
        raise PolicyError(f"{cfg_file} is damaged: {type(e).__name__}: {e}") from None
    if config.get("format") != EXPORT_FORMAT:
        raise PolicyError(f"{cfg_file}: unknown export format {config.get('format')!r} (this loader reads {EXPORT_FORMAT})")
    if activation not in NUMPY_ACTIVATIONS:
        raise PolicyError(f"{cfg_file}: unknown activation {activation!r}; valid: {', '.join(NUMPY_ACTIVATIONS)}")
    if layout.get("kind") == "goal" and sum(layout.get("sizes", [])) != obs_size:
        raise PolicyError(f"{cfg_file}: goal layout sizes {layout.get('sizes')} do not add up to {obs_size}")

    weights = _actor_weights(path / "actor.npz", blobs["actor.npz"], layers, obs_size, action_size)
    norm = _read_npz(path / "normalizer.npz", blobs["normalizer.npz"])
    try:
        mean, std = norm["mean"].astype(np.float32), norm["std"].astype(np.float32)
        clip, enabled = float(norm["clip"]), bool(norm["enabled"])
    except KeyError as e:
        raise PolicyError(f"{path / 'normalizer.npz'} lacks {e.args[0]}") from None
    if mean.shape != (obs_size,) or std.shape != (obs_size,):
        raise PolicyError(f"{path / 'normalizer.npz'}: mean {mean.shape} / std {std.shape}, expected ({obs_size},)")
    if enabled and not (np.all(np.isfinite(std)) and np.all(std > 0) and np.all(np.isfinite(mean))):
        raise PolicyError(f"{path / 'normalizer.npz'}: mean/std hold non-finite or non-positive values")
    return Policy(path, config, weights, mean, std, clip, enabled)


def read_actor_params(path) -> Dict[str, Any]:
    """The exported actor's params as the nested dict the agent's actor module takes (actor.npz's arrays, by their
    flax path), for an actor of any kind: `networks.inference(read_actor_params(path), normalised_obs)` runs it
    with its network factory's inference function (`tqc_jax.agents.networks`), e.g. one the NumPy loader cannot."""
    path = _check_path("read_actor_params", path)
    blobs = read_export(path)  # the files of one export, checked against its checksums
    tree: Dict[str, Any] = {}
    for name, value in _read_npz(path / "actor.npz", blobs["actor.npz"]).items():
        *parents, leaf = name.split("/")
        node = tree
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return tree


# -------------------------------------------------------------------------------------- gymnasium
def _box_shape(space, what: str) -> Tuple[int, ...]:
    shape = getattr(space, "shape", None)
    if type(space).__name__ != "Box" or shape is None:
        raise PolicyError(f"{what} must be a gymnasium Box, got {space!r}")
    return tuple(shape)


def check_spaces(policy: Policy, observation_space, action_space) -> None:
    """Raises `PolicyError` unless the Gymnasium spaces match the export (shapes of every used key)."""
    if policy.is_goal:
        spaces = getattr(observation_space, "spaces", None)
        if not isinstance(spaces, Mapping):
            raise PolicyError(f"goal policy needs a Dict observation space with {list(GOAL_KEYS)}, got {observation_space!r}")
        for key, size in zip(policy.layout["keys"], policy.layout["sizes"]):
            if key not in spaces:
                raise PolicyError(f"observation space lacks key {key!r} (has {sorted(spaces)})")
            shape = _box_shape(spaces[key], f"observation space [{key!r}]")
            if shape != (size,):
                raise PolicyError(f"observation space [{key!r}] has shape {shape}, the policy expects ({size},)")
    else:
        shape = _box_shape(observation_space, "observation space")
        if shape != (policy.obs_size,):
            raise PolicyError(f"observation space has shape {shape}, the policy expects ({policy.obs_size},)")
    shape = _box_shape(action_space, "action space")
    if shape != (policy.action_size,):
        raise PolicyError(f"action space has shape {shape}, the policy expects ({policy.action_size},)")
    low, high = np.asarray(action_space.low, np.float64), np.asarray(action_space.high, np.float64)
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high)) and np.all(high > low)):
        raise PolicyError(f"action space bounds must be finite with high > low, got low={low}, high={high}")


def jax_policy(policy):
    """The exported actor as a jnp function of flat observations (same weights as the NumPy forward)."""
    import jax.numpy as jnp  # here, not at the top: this module stays importable without JAX

    from tqc_jax.core.networks import activation

    act = activation(policy.activation)
    weights = [(jnp.asarray(w), jnp.asarray(b)) for w, b in policy.layers]
    norm = policy.normalizer
    mean, std, clip, enabled = jnp.asarray(norm["mean"]), jnp.asarray(norm["std"]), norm["clip"], norm["enabled"]

    def fn(x):
        if enabled:
            x = jnp.clip((x - mean) / std, -clip, clip)
        for i, (w, b) in enumerate(weights):
            x = x @ w + b
            if i < len(weights) - 1:
                x = act(x)
        return jnp.tanh(x[..., : policy.action_size])

    return fn


def rescale_action(action: np.ndarray, low, high) -> np.ndarray:
    """Maps [-1, 1] affinely onto [low, high] (clipped), elementwise."""
    low, high = np.asarray(low, np.float64), np.asarray(high, np.float64)
    a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
    return np.clip(low + (a + 1.0) * 0.5 * (high - low), low, high)


_WRAPPER_CLASS = None


def _make_wrapper_class():
    import gymnasium as gym

    class PolicyActionWrapper(gym.ActionWrapper):
        """Makes a Gymnasium env take actions in [-1, 1] (the policy's range), rescaled to its Box bounds.

        With `policy`, the env's observation and action spaces are checked against the export first."""

        def __init__(self, env, policy: Optional[Policy] = None):
            super().__init__(env)
            if policy is not None:
                check_spaces(policy, env.observation_space, env.action_space)
            else:
                _box_shape(env.action_space, "action space")
            self.policy = policy
            space = env.action_space
            self._low, self._high = space.low, space.high
            self._dtype = space.dtype
            self.action_space = gym.spaces.Box(-1.0, 1.0, space.shape, np.float32)

        def action(self, action):
            return rescale_action(action, self._low, self._high).astype(self._dtype)

    return PolicyActionWrapper


def __getattr__(name: str):  # PEP 562: the wrapper class needs gymnasium, imported on first use only
    global _WRAPPER_CLASS
    if name == "PolicyActionWrapper":
        if _WRAPPER_CLASS is None:
            _WRAPPER_CLASS = _make_wrapper_class()
        return _WRAPPER_CLASS
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def run_episode(env, policy: Policy, seed: Optional[int] = None, max_steps: Optional[int] = None) -> Dict[str, float]:
    """Runs one episode of `policy` in the Gymnasium `env` (its spaces checked, actions rescaled to its bounds).

    Returns the return, the length and, where the env reports `is_success`, the final success."""
    wrapped = __getattr__("PolicyActionWrapper")(env, policy)
    obs, info = wrapped.reset(seed=seed)
    total, steps, success = 0.0, 0, None
    while max_steps is None or steps < max_steps:
        obs, reward, terminated, truncated, info = wrapped.step(policy(obs))
        total += float(reward)
        steps += 1
        if "is_success" in info:
            success = float(info["is_success"])
        if terminated or truncated:
            break
    out = {"return": total, "length": float(steps)}
    if success is not None:
        out["success"] = success
    return out
