"""A grid of cells (algorithms x TQC ablations), each trained with K vmapped seeds (`tqc_jax.seeds`).

    python -m tqc_jax.experiments.grid --env inverted_pendulum --algos tqc sac --drop-per-critic 0 2 5 \\
        --num-seeds 3 --out-dir runs/grid

Every cell starts from the env's preset; a TQC cell changes N (n_quantiles), d (drop_per_critic) and N_c
(n_critics); baselines take the preset's shared fields (`config.agent_config_for`). `--tqc-grid axes` (default)
varies one factor at a time around the preset's values, `product` takes every combination. All cells are
validated before anything runs. OUT_DIR gets results.json / results.md (rewritten after every cell, so a
stopped grid keeps the finished cells), curves.png, bias.png and a log line per evaluation on stdout.
"""

from __future__ import annotations

import dataclasses
import itertools
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Literal, Optional, Sequence, Tuple

from tqc_jax.config import ALGO_CONFIGS, ConfigError, TQCConfig, TrainConfig, agent_config_for


@dataclass(frozen=True)
class GridConfig:
    """Which cells, how many seeds, how long."""

    env: str = "inverted_pendulum"
    algos: Tuple[str, ...] = ("tqc", "sac")
    n_quantiles: Tuple[int, ...] = ()
    """TQC N values (empty: the preset's)."""
    drop_per_critic: Tuple[int, ...] = ()
    """TQC d values (empty: the preset's)."""
    n_critics: Tuple[int, ...] = ()
    """TQC N_c values (empty: the preset's)."""
    tqc_grid: Literal["axes", "product"] = "axes"
    """axes: vary one TQC factor at a time around the preset; product: every combination."""
    num_seeds: int = 3
    """K seeds per cell, trained as one vmapped program."""
    seed: int = 0
    """Base seed: a cell's seeds are seed, seed + 1, ..., seed + K - 1 (the same in every cell)."""
    total_steps: Optional[int] = None
    """Env steps per run (default: the preset's)."""
    num_envs: Optional[int] = None
    eval_every: Optional[int] = None
    num_eval_envs: Optional[int] = None
    overestimation: bool = True
    """Measure the critic's bias (Q - MC return) at every evaluation (`overestimation.BiasProbe`)."""
    bias_episodes: int = 8
    """Deterministic episodes per seed for the bias measurement."""
    tail_tol: float = 0.01
    """Truncated episodes: only steps with gamma^(steps left) <= tail_tol count (see overestimation)."""
    out_dir: Path = Path("runs/grid")
    dry_run: bool = False
    """Only validate and list the cells (with their env steps and seeds), then exit."""

    def __post_init__(self):
        if not self.algos:
            raise ConfigError("GridConfig.algos must name at least one algorithm")
        for a in self.algos:
            if a not in ALGO_CONFIGS:
                raise ConfigError(f"GridConfig.algos: {a!r} is not one of {', '.join(ALGO_CONFIGS)}")
        for name in ("n_quantiles", "n_critics"):
            for v in getattr(self, name):
                if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                    raise ConfigError(f"GridConfig.{name} values must be positive integers, got {v!r}")
        for v in self.drop_per_critic:
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ConfigError(f"GridConfig.drop_per_critic values must be non-negative integers, got {v!r}")
        for name in ("num_seeds", "bias_episodes"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ConfigError(f"GridConfig.{name} must be a positive integer, got {v!r}")
        if not 0.0 < self.tail_tol < 1.0:
            raise ConfigError(f"GridConfig.tail_tol must be in (0, 1), got {self.tail_tol!r}")
        if self.tqc_grid not in ("axes", "product"):
            raise ConfigError(f"GridConfig.tqc_grid must be axes or product, got {self.tqc_grid!r}")


@dataclass(frozen=True)
class Cell:
    label: str
    cfg: TrainConfig


def _tqc_label(a: TQCConfig) -> str:
    return f"tqc N={a.n_quantiles} d={a.drop_per_critic} Nc={a.n_critics}"


def base_config(grid: GridConfig, base: Optional[TrainConfig] = None) -> TrainConfig:
    """The preset of `grid.env` (or `base`) with the grid's loop overrides and base seed."""
    from tqc_jax.presets import preset

    cfg = base if base is not None else preset(grid.env)
    changes = {k: v for k, v in (("total_steps", grid.total_steps), ("num_envs", grid.num_envs),
                                 ("eval_every", grid.eval_every), ("num_eval_envs", grid.num_eval_envs)) if v is not None}
    loop = dataclasses.replace(cfg.loop, seed=grid.seed, **changes)
    return dataclasses.replace(cfg, loop=loop)


def cells(grid: GridConfig, base: Optional[TrainConfig] = None) -> List[Cell]:
    """Every cell's TrainConfig, validated (an invalid combination raises ConfigError naming it)."""
    cfg = base_config(grid, base)
    tqc0 = cfg.agent if isinstance(cfg.agent, TQCConfig) else agent_config_for("tqc", cfg.agent)
    out: List[Cell] = []
    for algo in grid.algos:
        if algo != "tqc":
            out.append(Cell(algo, dataclasses.replace(cfg, algo=algo, agent=agent_config_for(algo, cfg.agent))))
            continue
        ns = grid.n_quantiles or (tqc0.n_quantiles,)
        ds = grid.drop_per_critic or (tqc0.drop_per_critic,)
        cs = grid.n_critics or (tqc0.n_critics,)
        if grid.tqc_grid == "product":
            combos = list(itertools.product(ns, ds, cs))
        else:
            n0, d0, c0 = tqc0.n_quantiles, tqc0.drop_per_critic, tqc0.n_critics
            combos = [(n0, d0, c0)] * (not (grid.n_quantiles or grid.drop_per_critic or grid.n_critics))
            combos += [(n, d0, c0) for n in grid.n_quantiles] + [(n0, d, c0) for d in grid.drop_per_critic]
            combos += [(n0, d0, c) for c in grid.n_critics]
        for n, d, c in dict.fromkeys(combos):
            try:
                agent = dataclasses.replace(tqc0, n_quantiles=n, drop_per_critic=d, n_critics=c)
            except ConfigError as e:
                raise ConfigError(f"grid cell N={n} d={d} Nc={c}: {e}") from None
            out.append(Cell(_tqc_label(agent), dataclasses.replace(cfg, algo="tqc", agent=agent)))
    return out


def run_cell(cell: Cell, grid: GridConfig, log=print) -> Dict[str, Any]:
    """Trains one cell's K seeds; returns its results entry (curves, finals, AUC, bias curves, wall-clock)."""
    import jax

    from tqc_jax.experiments import table
    from tqc_jax.experiments.overestimation import BiasProbe
    from tqc_jax.seeds import SeedTrainer, final_metrics
    from tqc_jax.train import Trainer

    t0 = time.monotonic()
    trainer = Trainer(cell.cfg)
    st = SeedTrainer(trainer, grid.num_seeds)
    st.check_fits()
    probe = BiasProbe(st, grid.bias_episodes, grid.tail_tol) if grid.overestimation else None
    metric = "eval_success" if trainer.goal_env else "eval_return"
    bias_history: List[Dict[str, Any]] = []

    def on_chunk(carry, step, ms):
        if metric not in ms[0]:
            return False
        line = f"[{cell.label}] step {step:,} {metric} " + " ".join(f"{m[metric]:.3g}" for m in ms)
        if probe is not None:
            stats = probe(carry, step)
            bias_history.append({"step": step, "per_seed": stats})
            line += " | bias(Q-MC) " + " ".join(f"{s['bias_mean']:.2f}" for s in stats)
            if "soft_bias_mean" in stats[0]:
                line += " | soft " + " ".join(f"{s['soft_bias_mean']:.2f}" for s in stats)
        log(line + f" | {time.monotonic() - t0:.0f} s")
        return False

    carry, histories = st.run(on_chunk=on_chunk)
    jax.block_until_ready(carry.vec_step)
    curve = table.seed_curves(histories, metric)
    entry: Dict[str, Any] = {
        "label": cell.label, "metric": metric, "algo": cell.cfg.algo, "agent": dataclasses.asdict(cell.cfg.agent), "seeds": st.seeds,
        "env_steps": st.env_steps(carry), "wall_time_s": time.monotonic() - t0,
        "curve": curve, "final": table.final_summary(curve), "auc": table.auc_summary(curve),
        "final_metrics": final_metrics(histories),
        "train_curves": {k: table.seed_curves(histories, k)["values"] for k in ("alpha", "entropy", "q_mean", "critic_loss")
                         if any(k in m for m in histories[0])},
        "train_steps": table.seed_curves(histories, "updates")["steps"],
    }
    if bias_history:
        entry["bias"] = table.bias_curves(bias_history)
        last = bias_history[-1]["per_seed"]
        # bias_mean -> "mean", soft_bias_min -> "soft_min", ... (relative biases stay in entry["bias"])
        entry["final_bias"] = {k.replace("bias_", ""): table.mean_std([s[k] for s in last])
                               for k in last[0] if k.startswith(("bias_", "soft_bias_"))}
    return entry


def run_grid(grid: GridConfig, base: Optional[TrainConfig] = None, log=print) -> Dict[str, Any]:
    """Runs every cell in order, rewriting OUT_DIR's results and figures after each; returns the results."""
    import jax

    from tqc_jax.config import to_dict

    todo = cells(grid, base)  # validates every cell first
    cfg0 = todo[0].cfg
    results: Dict[str, Any] = {
        "env": cfg0.env, "num_seeds": grid.num_seeds, "grid": {k: (str(v) if isinstance(v, Path) else v)
                                                             for k, v in dataclasses.asdict(grid).items()},
        "base_config": to_dict(base_config(grid, base)), "device": f"{jax.default_backend()} ({jax.devices()[0].device_kind})",
        "jax": jax.__version__, "cells": [],
    }
    log(f"grid on {cfg0.env}: {len(todo)} cells x {grid.num_seeds} seeds: " + "; ".join(c.label for c in todo))
    t0 = time.monotonic()
    for cell in todo:
        entry = run_cell(cell, grid, log)
        results["metric"] = metric = entry["metric"]
        results["cells"].append(entry)
        results["wall_time_s"] = time.monotonic() - t0
        write_outputs(results, Path(grid.out_dir))
        log(f"[{cell.label}] done in {entry['wall_time_s']:.0f} s: final {metric} "
            f"{entry['final']['mean']:.3g} ± {entry['final']['std']:.3g}")
    return results


def write_outputs(results: Dict[str, Any], out_dir: Path) -> None:
    from tqc_jax.experiments import plots, table

    table.write_results(results, out_dir)
    metric = results["metric"]
    plots.plot_learning_curves({c["label"]: c["curve"] for c in results["cells"]}, out_dir / "curves.png",
                               ylabel=metric, title=f"{results['env']}, {results['num_seeds']} seeds")
    biases = {c["label"]: c["bias"] for c in results["cells"] if "bias" in c}
    if biases:
        plots.plot_bias(biases, out_dir / "bias.png", title=f"{results['env']}: critic estimate − MC return")


def main(argv: Optional[Sequence[str]] = None) -> int:
    import tyro

    try:
        grid = tyro.cli(GridConfig, args=None if argv is None else list(argv), prog="tqc-grid")
        import envs

        if grid.env not in envs.list_envs():
            envs.make(grid.env)  # raises the registry's error, which lists the valid names
        if grid.dry_run:
            todo = cells(grid)
            loop = todo[0].cfg.loop
            print(f"{len(todo)} cells x {grid.num_seeds} seeds (seeds {grid.seed}..{grid.seed + grid.num_seeds - 1}), "
                  f"{loop.total_steps:,} env steps each, {loop.num_envs} envs per seed:")
            for c in todo:
                print("  " + c.label)
            return 0
        run_grid(grid)
    except (ConfigError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
