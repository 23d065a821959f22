"""The files of a run directory (see `tqc_jax.run.training_run` for the layout): the loggers of each seed (config.json,
metrics, tb/; `NoLogger` for a process that writes nothing), each seed's summary, and the K-seed files at
the top (metrics.csv with a seed column, curves.png, summary.json). The checkpoints are `tqc_jax.run.checkpoint`'s.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Dict, List, Optional

from tqc_jax.config import TrainConfig, to_dict
from tqc_jax.run.spec import RunSpec, seed_dirs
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


def open_loggers(spec: RunSpec, program, run_dir: Path, versions: Dict[str, str], device: str,
                 resume_step: Optional[int], writes: bool = True) -> list:
    """One logger per seed (`tqc_jax.run.logger.RunLogger`; K seeds also get the shared config.json at the top).
    A resumed run keeps the config.json it stored and appends from `resume_step`. `writes=False`: loggers
    that write nothing (`NoLogger`)."""
    from tqc_jax.run.logger import RunLogger, write_config

    cfg = spec.cfg
    dirs = seed_dirs(run_dir, program.seeds)
    if not writes:
        return [NoLogger(d) for d in dirs]
    stored = {"train": to_dict(cfg), "algo": cfg.algo, "host_env": spec.host_env, "num_seeds": spec.num_seeds,
              "seeds": program.seeds, "checkpoint": dataclasses.asdict(spec.checkpoint),
              "log": dataclasses.asdict(spec.log), "versions": versions, "device": device,
              "devices": program.num_devices}
    if spec.resume:  # what the interrupted run stored stays in config.json (a changed one goes to config.<n>.json)
        stored = json.loads((Path(run_dir) / "config.json").read_text())
    sinks = {"tensorboard": spec.log.tensorboard, "wandb_project": spec.log.wandb_project,
             "resume_step": resume_step}
    if spec.num_seeds == 1:
        return [RunLogger(dirs[0], stored, **sinks)]
    write_config(run_dir, stored)
    loggers = []
    for s, d in zip(program.seeds, dirs):
        seed_cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, seed=s))
        loggers.append(RunLogger(d, dict(stored, train=to_dict(seed_cfg), seed=s), **sinks))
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


__all__ = ["describe_device", "seed_dirs", "NoLogger", "open_loggers", "seed_summary", "write_seed_summary"]
