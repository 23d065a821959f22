"""Exported policies: the deterministic actor as NumPy arrays, and a pure-NumPy loader that runs anywhere.

`export_policy(loop, agent_state, path)` writes

* ``actor.npz``: the actor's params as flat arrays named by their flax path ("params/MLP_0/Dense_0/kernel"),
* ``normalizer.npz``: the input normaliser (mean, std, clip, enabled),
* ``config.json``: the env name, the observation layout (flat, or goal with the key order
  [observation, desired_goal] and their sizes), the action size, the actor's layers and activation,
  the log-std bounds, the dtype the actor computed in while training (``actor.compute_dtype``) and the
  one the loader computes in (``actor.inference_dtype``, always float32), the full `TrainConfig` dict and
  the package versions.

`load_policy(path)` returns a `Policy`: ``policy(obs) -> action`` for a NumPy array or a
Gymnasium-style dict observation, batched or not, computed as tanh(mean) of the actor MLP in NumPy
float32. An actor trained with ``--agent.compute-dtype bfloat16`` (float32 params, bfloat16 matmuls and
activations) therefore runs in float32 here: its actions differ from the training-time ones by the
bfloat16 rounding (8 significand bits: differences of the order of a percent in the pre-tanh mean);
`Policy.trained_compute_dtype` says which it was, and its repr says so. This module imports only the standard library and NumPy at load time (the exporter touches the
loop's objects, and the Gymnasium wrapper imports gymnasium when it is first used), so the file can
be copied next to an exported policy and used where neither JAX nor this package is installed.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import zipfile
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Tuple

import numpy as np

EXPORT_FORMAT = 1
INFERENCE_DTYPE = "float32"
GOAL_KEYS = ("observation", "desired_goal")
_FILES = ("actor.npz", "normalizer.npz", "config.json")


class PolicyError(ValueError):
    """A missing or damaged export, or an observation/space that does not fit it. One line, naming the culprit."""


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


def _actor_layers(flat: Dict[str, np.ndarray], n_hidden: int) -> List[str]:
    """The actor's Dense layers in order, checked against `TanhGaussianActor`'s MLP(hidden, 2 * A)."""
    layers = [f"params/MLP_0/Dense_{i}" for i in range(n_hidden + 1)]
    expected = {f"{l}/{p}" for l in layers for p in ("kernel", "bias")}
    if set(flat) != expected:
        raise PolicyError(
            f"the actor params are not a TanhGaussianActor MLP with {n_hidden} hidden layers: "
            f"got {sorted(flat)}"
        )
    return layers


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


def export_policy(loop, agent_state, path, overwrite: bool = False) -> Path:
    """Writes the deterministic policy of `agent_state` (an agent state of the `tqc_jax.training.loop.Loop` `loop`, e.g.
    `program.loop`) to the folder `path`.

    The folder is written beside `path` first and renamed into place, so a reader never sees half an
    export. An existing non-empty `path` raises `FileExistsError` unless `overwrite=True`."""
    import dataclasses

    from tqc_platform import package_versions

    path = Path(path).expanduser().absolute()
    if path.exists() and not (path.is_dir() and not any(path.iterdir())):
        if not overwrite:
            raise FileExistsError(f"policy export {path} already exists (pass overwrite=True to replace it)")
    cfg = loop.cfg
    acfg = loop.agent.cfg
    flat = _flatten_params(agent_state.actor_params)
    layers = _actor_layers(flat, len(acfg.actor_hidden))
    layout = _obs_layout(loop.obs_example)
    in_size = flat[f"{layers[0]}/kernel"].shape[0]
    out_size = flat[f"{layers[-1]}/kernel"].shape[1]
    if in_size != layout["size"] or out_size != 2 * loop.action_size:
        raise PolicyError(f"actor maps {in_size} -> {out_size} but the env has obs size {layout['size']} and "
                          f"action size {loop.action_size}")
    norm = agent_state.obs_norm
    normalizer = {
        "mean": np.asarray(norm.mean, np.float32),
        "std": np.asarray(norm.std, np.float32),
        "clip": np.asarray(norm.clip, np.float32),
        "enabled": np.asarray(bool(norm.enabled)),
    }
    config = {
        "format": EXPORT_FORMAT,
        "env": cfg.env,
        "env_name": getattr(loop.env, "name", cfg.env),
        "obs_layout": layout,
        "action_size": int(loop.action_size),
        "actor": {
            "hidden": [int(h) for h in acfg.actor_hidden],
            "activation": acfg.activation,
            "layers": layers,
            "log_std_min": float(acfg.log_std_min),
            "log_std_max": float(acfg.log_std_max),
            "deterministic_action": "tanh(mean)",
            "compute_dtype": str(getattr(acfg, "compute_dtype", "float32")),
            "inference_dtype": INFERENCE_DTYPE,
        },
        "train_config": dataclasses.asdict(cfg),
        "agent_step": int(np.asarray(agent_state.step)),
        "versions": package_versions(),
    }

    path.parent.mkdir(parents=True, exist_ok=True)
    from tqc_jax.run.files import make_temp_dir  # here: the loader below runs as a lone file, without tqc_jax

    tmp = make_temp_dir(path.parent, f".{path.name}.tmp-")  # the umask's mode, not mkdtemp's 0o700
    try:
        np.savez(tmp / "actor.npz", **flat)
        np.savez(tmp / "normalizer.npz", **normalizer)
        (tmp / "config.json").write_text(json.dumps(config, indent=2, sort_keys=True))
        if path.exists():
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.rename(path, old)
            os.rename(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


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


def _read_npz(file: Path) -> Dict[str, np.ndarray]:
    if not file.is_file():
        raise PolicyError(f"policy export is incomplete: {file} is missing")
    try:
        with np.load(file, allow_pickle=False) as z:
            return {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError) as e:
        raise PolicyError(f"{file} is damaged: {type(e).__name__}: {e}") from None


def load_policy(path) -> Policy:
    """Loads an export written by `export_policy`. Raises `PolicyError` naming the bad file or value."""
    path = Path(path).expanduser()
    if not path.is_dir():
        raise PolicyError(f"policy export {path} does not exist or is not a folder")
    cfg_file = path / "config.json"
    if not cfg_file.is_file():
        raise PolicyError(f"policy export is incomplete: {cfg_file} is missing")
    try:
        config = json.loads(cfg_file.read_text())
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

    arrays = _read_npz(path / "actor.npz")
    weights = []
    width = obs_size
    for layer in layers:
        try:
            w, b = arrays[f"{layer}/kernel"].astype(np.float32), arrays[f"{layer}/bias"].astype(np.float32)
        except KeyError as e:
            raise PolicyError(f"{path / 'actor.npz'} lacks {e.args[0]}") from None
        if w.ndim != 2 or w.shape[0] != width or b.shape != (w.shape[1],):
            raise PolicyError(f"{path / 'actor.npz'}: {layer} has kernel {w.shape} and bias {b.shape}, "
                              f"expected a kernel ({width}, n) and bias (n,)")
        weights.append((w, b))
        width = w.shape[1]
    if width != 2 * action_size:
        raise PolicyError(f"{path / 'actor.npz'}: the last layer has {width} outputs, expected 2 x {action_size}")

    norm = _read_npz(path / "normalizer.npz")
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
