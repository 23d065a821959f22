"""Exporting a policy from a training run's agent state: the deterministic actor as NumPy arrays in a folder that
`numpy_policy.load_policy` reads (the format is described there), written whole or absent to every reader.

* `export_policy(loop, agent_state, path)`: what the agent's network factory declares for its actor
  (`agent.networks.export_actor`, `tqc_jax.agents.networks`), checked as the NumPy loader will read it where
  it is a kind the loader runs (`NUMPY_ACTOR_KINDS`), with the normaliser and config.json;
* `write_export(path, arrays, config)`: any such folder, with config.json's checksums of its files;
* `copy_export(src, dst)`: one export copied as one (read whole, written whole), e.g. into policies/.

The files are written through `tqc_platform.files` (`atomic_write_dir`, `atomic_write_files`, with the umask's
modes); an export written over an existing one replaces its files under the exclusive `folder_lock` that a
reader of mixed files waits on. JAX is touched only through the loop's objects (nothing is imported at load).
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Tuple

import numpy as np

from tqc_jax.run.policy.numpy_policy import (
    CHECKSUMS_KEY,
    EXPORT_FORMAT,
    GOAL_KEYS,
    INFERENCE_DTYPE,
    NUMPY_ACTOR_KINDS,
    PolicyError,
    PolicyTypeError,
    actor_kind,
    check_tanh_gaussian_mlp,
    checksum,
    export_path,
    folder_lock,
    read_export,
)
from tqc_platform.files import atomic_write_dir, atomic_write_files


def _npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


# ------------------------------------------------------------------------------ a folder of files, whole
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
    config = dict(config, **{CHECKSUMS_KEY: {name: checksum(b) for name, b in blobs.items()}})
    blobs = dict(blobs, **{"config.json": json.dumps(config, indent=2, sort_keys=True).encode()})
    path.parent.mkdir(parents=True, exist_ok=True)
    if not (path.is_dir() and any(path.iterdir())) and atomic_write_dir(path, blobs):
        return
    with folder_lock(path, exclusive=True):
        atomic_write_files(path, blobs)  # in the order of `blobs`: config.json last


def copy_export(src, dst) -> Path:
    """Copies the export `src` to the folder `dst` (replacing an export there), whole or absent for every reader
    of either: `src` is read as one export (`read_export`), `dst` written as `write_export` writes (with
    checksums, also where `src` is an export from before them). Returns `dst`."""
    src, dst = export_path("copy_export", src), export_path("copy_export", dst).absolute()
    blobs = read_export(src)
    try:
        config = json.loads(blobs.pop("config.json"))
        config.pop(CHECKSUMS_KEY, None)
    except (ValueError, AttributeError) as e:
        raise PolicyError(f"{src / 'config.json'} is damaged: {type(e).__name__}: {e}") from None
    _write_blobs(dst, blobs, config)
    return dst


# ---------------------------------------------------------------------------------------- from the agent
def _flatten_params(tree: Mapping, prefix: Tuple[str, ...] = ()) -> Dict[str, np.ndarray]:
    out: Dict[str, np.ndarray] = {}
    for k, v in tree.items():
        path = prefix + (str(k),)
        if isinstance(v, Mapping):
            out.update(_flatten_params(v, path))
        else:
            out["/".join(path)] = np.asarray(v, dtype=np.float32)
    return out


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
    path = export_path("export_policy", path).absolute()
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
        check_tanh_gaussian_mlp(flat, actor, layout["size"], int(loop.action_size))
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
