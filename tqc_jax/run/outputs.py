"""The files of a run directory (see `tqc_jax.run.training_run` for the layout): the loggers of each seed (config.json,
metrics, tb/; `NoLogger` for a process that writes nothing), each seed's summary, and the K-seed files at
the top (metrics.csv with a seed column, curves.png, summary.json). The checkpoints are `tqc_jax.run.checkpoint`'s.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from tqc_jax.config import TrainConfig, to_dict
from tqc_jax.run.spec import RunError, RunSpec, has_checkpoints, seed_dirs
from tqc_jax.run.stats import auc_summary, mean_std, seed_curves
from tqc_platform import package_versions


def describe_device() -> str:
    import jax

    d = jax.devices()[0]
    return f"{jax.default_backend()} x{jax.device_count()} ({d.device_kind})"


class NoLogger:
    """The logger of a process other than 0 in a multi-process run: it writes nothing (process 0 logs)."""

    def __init__(self, run_dir: Path):
        self.run_dir = Path(run_dir)

    def log(self, step: int, metrics: Dict[str, Any]) -> None:
        pass

    def amend(self, step: int, metrics: Dict[str, Any]) -> None:
        pass

    def close(self, summary: Optional[Dict[str, Any]] = None) -> None:
        pass


def run_settings(spec: RunSpec, program, versions: Dict[str, str], device: str) -> Dict[str, Any]:
    """What config.json holds: the settings a run ran with (its config, seeds, devices, checkpoint and log
    settings) and where (versions, device)."""
    return {"train": to_dict(spec.cfg), "algo": spec.cfg.algo, "host_env": spec.host_env, "num_seeds": spec.num_seeds,
            "seeds": program.seeds, "checkpoint": dataclasses.asdict(spec.checkpoint),
            "log": dataclasses.asdict(spec.log), "versions": versions, "device": device,
            "devices": program.num_devices}


def config_files(run_dir: Path) -> List[Path]:
    """The run's config files, oldest first: config.json, then the config.<n>.json that each resume wrote."""
    run_dir = Path(run_dir)
    numbered = sorted((int(p.name.split(".")[1]), p) for p in run_dir.glob("config.*.json")
                      if p.name.split(".")[1].isdigit())
    first = [run_dir / "config.json"] if (run_dir / "config.json").is_file() else []
    return first + [p for _, p in numbered]


def read_config_file(path: Path) -> Tuple[Optional[Dict[str, Any]], Optional[str]]:
    """(the settings a config file holds, None) or (None, what is wrong with it: unreadable, or no run
    settings in it, e.g. a JSON list)."""
    try:
        stored = json.loads(Path(path).read_text())
    except (OSError, ValueError) as e:
        return None, f"{Path(path).name} is unreadable ({type(e).__name__}: {e})"
    if isinstance(stored, dict) and isinstance(stored.get("train"), dict):
        return stored, None
    kinds = {list: "a JSON list", dict: 'an object without "train" settings', str: "a JSON string",
             bool: "a JSON boolean", type(None): "null"}
    return None, f"{Path(path).name} holds no run settings ({kinds.get(type(stored), 'a JSON number')})"


def damaged_config_files(run_dir: Path) -> List[Tuple[Path, str]]:
    """The config files a resume passes over, oldest first, each with what is wrong with it: those newer than
    the newest readable one (every one when none is readable)."""
    damaged = []
    for path in reversed(config_files(run_dir)):
        why = read_config_file(path)[1]
        if why is None:
            break
        damaged.append((path, why))
    return damaged[::-1]


def stored_settings(run_dir: Path) -> Dict[str, Any]:
    """The settings a resume of `run_dir` continues from: its newest config file (config.json, or the newest
    config.<n>.json a resume wrote), else (none readable) its newest checkpoint's (`tqc_jax.run.checkpoint`
    meta). `RunError` naming a command that works when neither is there."""
    run_dir = Path(run_dir)
    problem = None
    for path in reversed(config_files(run_dir)):
        stored, why = read_config_file(path)
        if stored is not None:
            return stored
        problem = problem or why
    if has_checkpoints(run_dir):
        return settings_from_checkpoint(run_dir, problem)
    if problem:
        raise RunError(f"--resume {run_dir}: {problem}, and there is no checkpoint to take the settings from; "
                       "nothing to resume: start a new run with another --run-dir")
    raise RunError(f"--resume {run_dir}: no config.json and no checkpoint there, so it is not a tqc-jax run directory; "
                   "start a new run with --run-dir instead")


def settings_from_checkpoint(run_dir: Path, problem: Optional[str]) -> Dict[str, Any]:
    """The settings of the newest checkpoint's meta (`TrainingRun.meta`), for a run dir whose config is gone."""
    from tqc_jax.run.checkpoint import Checkpointer, CheckpointError

    try:
        with Checkpointer(Path(run_dir) / "checkpoints") as ck:
            meta = ck.read_meta()
    except CheckpointError as e:
        raise RunError(f"--resume {run_dir}: {problem or 'no config.json'}, and the newest checkpoint cannot say "
                       f"the settings either ({e}); nothing to resume: start a new run with another --run-dir") from None
    stored = {"train": meta["config"], "seeds": meta.get("seeds", [meta["config"]["loop"]["seed"]]),
              "devices": None}  # None: not recorded by checkpoints before this was written; not checked
    stored["num_seeds"] = len(stored["seeds"])
    stored.update(meta.get("settings", {}))
    return stored


def changes(previous: Dict[str, Any], now: Dict[str, Any]) -> List[str]:
    """`key: old -> new` for every setting that differs (nested keys joined by dots), in key order."""
    def flat(d, prefix=""):
        out = {}
        for k, v in d.items():
            if isinstance(v, dict):
                out.update(flat(v, f"{prefix}{k}."))
            else:
                out[prefix + k] = v
        return out

    def settings(d):  # as the config files hold them (tuples as lists, ...), without the resume record
        return flat(json.loads(json.dumps({k: v for k, v in d.items() if k != "resumed"}, default=str)))

    a, b = settings(previous), settings(now)
    return [f"{k}: {json.dumps(a.get(k))} -> {json.dumps(b.get(k))}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


def resume_record(run_dir: Path, settings: Dict[str, Any], resume_step: int) -> Tuple[Dict[str, Any], str]:
    """(the config file a resume writes: its settings plus ``resumed``, the number of this resume, the env step
    it resumed at and what changed; the one line saying so)."""
    files = config_files(run_dir)
    previous = stored_settings(run_dir) if files else {}
    n = 1 + max([int(p.name.split(".")[1]) for p in files if p.name != "config.json"], default=0)
    diff = changes(previous, settings) if previous else ["(no earlier config file: taken from the checkpoint)"]
    record = dict(settings, resumed={"number": n, "at_env_step": resume_step, "changes": diff})
    said = "; ".join(diff) if diff else "no setting changed"
    name = f"config.{n}.json" if (Path(run_dir) / "config.json").is_file() else "config.json, restored"
    return record, f"resume {n} at env step {resume_step:,} ({name}): {said}"


def open_loggers(spec: RunSpec, program, run_dir: Path, settings: Dict[str, Any], resume_step: Optional[int],
                 writes: bool = True) -> list:
    """One logger per seed (`tqc_jax.run.logger.RunLogger`; K seeds also get the shared config file at the top),
    writing `settings` (a new run's config.json, a resume's config.<n>.json) and appending from `resume_step`.
    `writes=False`: loggers that write nothing (`NoLogger`)."""
    from tqc_jax.run.logger import RunLogger, write_config

    cfg = spec.cfg
    dirs = seed_dirs(run_dir, program.seeds)
    if not writes:
        return [NoLogger(d) for d in dirs]
    sinks = {"tensorboard": spec.log.tensorboard, "wandb_project": spec.log.wandb_project,
             "resume_step": resume_step}
    if spec.num_seeds == 1:
        return [RunLogger(dirs[0], settings, **sinks)]
    write_config(run_dir, settings)
    loggers = []
    for s, d in zip(program.seeds, dirs):
        seed_cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, seed=s))
        loggers.append(RunLogger(d, dict(settings, train=to_dict(seed_cfg), seed=s), **sinks))
    return loggers


def seed_summary(cfg: TrainConfig, program, i: int, history: List[Dict[str, float]], final_step: int,
                 final: Dict[str, float], device: str, versions: Dict[str, str], first_chunk_s: Optional[float],
                 run_dir: Path) -> Dict[str, Any]:
    """Seed i's summary (its logger writes it as summary.json)."""
    return {"env": cfg.env, "algo": cfg.algo, "seed": program.seeds[i], "env_steps": final_step,
            "wall_time_s": history[-1].get("wall_time") if history else None, "final": final,
            "best_eval_return": max((h["eval_return"] for h in history if "eval_return" in h), default=None),
            "best_eval_success": max((h["eval_success"] for h in history if "eval_success" in h), default=None),
            "device": device, "devices": program.num_devices, "versions": versions,
            "compile_s": dict(program.compile_times), "first_chunk_s": first_chunk_s, "run_dir": str(run_dir)}


def write_seed_summary(run_dir: Path, cfg: TrainConfig, program, histories, per_seed, finals, final_step: int,
                       wall_time: float) -> dict:
    """The K-seed files at the top of RUN_DIR: metrics.csv (seed column), curves.png, summary.json."""
    from tqc_jax.run import plots
    from tqc_jax.run.logger import RESERVED, atomic_write_text, columns, csv_text

    k = len(histories)
    rows = [dict(m, step=m["env_steps"]) for hist in histories for m in hist]
    cols = ["seed", "step"] + [c for c in columns(rows) if c not in ("seed", "step") + RESERVED]
    atomic_write_text(run_dir / "metrics.csv", csv_text(rows, cols))
    key = program.loop.main_metric
    curve = seed_curves(histories, key)
    plots.plot_learning_curves({f"{cfg.algo} ({k} seeds)": curve}, run_dir / "curves.png", ylabel=key, title=cfg.env)
    over = {m: mean_std([f.get(m) for f in finals]) for m in sorted({m for f in finals for m in f})}
    summary = {"env": cfg.env, "algo": cfg.algo, "num_seeds": k, "seeds": program.seeds, "env_steps": final_step,
               "wall_time_s": wall_time, "final_mean_std": over, "per_seed": per_seed,
               "auc_" + key: auc_summary(curve), "device": describe_device(), "versions": package_versions(),
               "compile_s": dict(program.compile_times), "run_dir": str(run_dir)}
    atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2, sort_keys=True, default=str))
    return summary


__all__ = ["describe_device", "seed_dirs", "NoLogger", "run_settings", "config_files", "read_config_file",
           "damaged_config_files", "stored_settings",
           "settings_from_checkpoint", "changes", "resume_record", "open_loggers", "seed_summary", "write_seed_summary"]
