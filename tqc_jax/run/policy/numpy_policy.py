"""Exported policies, read and run with NumPy alone: this file can be copied beside an export and used where
neither JAX nor tqc-jax is installed (it imports only the standard library and NumPy):

    cp tqc_jax/run/policy/numpy_policy.py somewhere/          # beside somewhere/policy/, an export
    python -c "import numpy_policy; p = numpy_policy.load_policy('policy'); print(p)"

An export (`tqc_jax.run.policy.export.export_policy`) is a folder of three files:

* ``actor.npz``: the actor's params as flat arrays named by their flax path ("params/MLP_0/Dense_0/kernel"),
* ``normalizer.npz``: the input normaliser (mean, std, clip, enabled),
* ``config.json``: the env name, the observation layout (flat, or goal with the key order
  [observation, desired_goal] and their sizes), the action size, the actor's entry (``actor``), the full
  `TrainConfig` dict, the package versions and (``files``) the sha256 of the two .npz files. For the built-in
  actor (a `TanhGaussianActor` MLP, kind "tanh_gaussian_mlp", the entry carries no "kind") the entry is its
  layers and activation, the log-std bounds, the dtype the actor computed in while training
  (``actor.compute_dtype``) and the one this loader computes in (``actor.inference_dtype``, always float32).
  Another factory's actor is written with its own entry, whose "kind" names it.

An export is whole or absent to every reader: the writer renames a finished hidden folder into place, or replaces
an export's files one by one under an exclusive flock of the folder (config.json last, every name always there).
`read_export` reads the three files as bytes and checks them against config.json's checksums, reading again
(under a shared flock, `folder_lock`) while a writer is between its renames. An export from before the checksums
(such as the repository's policies/) is read unchecked; an older loader reads a new export (it ignores ``files``).

`load_policy(path)` (for the kinds of `NUMPY_ACTOR_KINDS`; any other is refused in one line, and
`read_actor_params(path)` gives its params to run with its factory's inference function) returns a `Policy`:
``policy(obs) -> action`` for a NumPy array or a Gymnasium-style dict observation, batched or not, computed as
tanh(mean) of the actor MLP in NumPy float32. An actor trained with ``--agent.compute-dtype bfloat16`` (float32
params, bfloat16 matmuls and activations) therefore runs in float32 here: its actions differ from the
training-time ones by the bfloat16 rounding (8 significand bits: differences of the order of a percent in the
pre-tanh mean); `Policy.trained_compute_dtype` says which it was, and its repr says so.

Inside the package this module sits below everything: `export` writes what it reads, `running` runs a `Policy`
in a Gymnasium env or as a JAX function.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import time
import zipfile
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Tuple

import numpy as np

EXPORT_FORMAT = 1
INFERENCE_DTYPE = "float32"
GOAL_KEYS = ("observation", "desired_goal")
EXPORT_FILES = ("config.json", "actor.npz", "normalizer.npz")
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


def export_path(where: str, path) -> Path:
    """`path` (a str or os.PathLike: an export's folder) as a Path; `PolicyTypeError` naming `where` otherwise."""
    if isinstance(path, bool) or not isinstance(path, (str, os.PathLike)):
        raise PolicyTypeError(f"{where}: path must be a str or os.PathLike (the export's folder), got "
                              f"{type(path).__name__} {path!r}")
    return Path(path).expanduser()


def checksum(data: bytes) -> str:
    """The checksum config.json records for a file's bytes (`CHECKSUMS_KEY`): its sha256 hex digest."""
    return hashlib.sha256(data).hexdigest()


# ------------------------------------------------------------------------------ one export, read whole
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
def folder_lock(folder: Path, exclusive: bool):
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


def _read_files(path: Path) -> Dict[str, bytes]:
    try:
        is_dir = path.is_dir()
    except OSError as e:  # e.g. a name too long for the filesystem
        raise PolicyError(f"policy export {path}: {e.strerror or e}") from None
    if not is_dir:
        raise PolicyError(f"policy export {path} does not exist or is not a folder")
    blobs = {}
    for name in EXPORT_FILES:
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
    return next((name for name, data in blobs.items() if name in sums and sums[name] != checksum(data)), None)


def read_export(path) -> Dict[str, bytes]:
    """The bytes of config.json, actor.npz and normalizer.npz of the export `path`, all of one export.

    Files whose checksums disagree with config.json are read again (a writer was between its renames), under a
    shared flock of the folder from the second try on, which waits for a writer's renames to end; still
    disagreeing files under the lock (or, without flock, the same bytes twice) are damaged: `PolicyError`."""
    path = Path(path)
    previous = None
    for attempt in range(_READ_TRIES):
        with folder_lock(path, exclusive=False) if attempt else contextlib.nullcontext(False) as locked:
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


# ------------------------------------------------------------------------------ what this loader runs
def check_tanh_gaussian_mlp(flat: Dict[str, np.ndarray], actor: Dict[str, Any], obs_size: int,
                             action_size: int) -> None:
    """The export of a TanhGaussianActor MLP: its Dense layers are exactly `actor["layers"]`, the first takes the
    env's flat observation and the last gives the mean and log-std of every action (what `load_policy` runs; the
    exporter checks it before writing)."""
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
    path = export_path("load_policy", path)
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
    path = export_path("read_actor_params", path)
    blobs = read_export(path)  # the files of one export, checked against its checksums
    tree: Dict[str, Any] = {}
    for name, value in _read_npz(path / "actor.npz", blobs["actor.npz"]).items():
        *parents, leaf = name.split("/")
        node = tree
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return tree
