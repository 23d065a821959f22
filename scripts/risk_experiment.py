#!/usr/bin/env python
"""Risk-aware TQC on RiskyPointMaze: risk levels x vmapped seeds, then >= 1000 evaluation episodes per seed.

    python scripts/risk_experiment.py --alphas 1.0 0.25 0.1 --num-seeds 3 --seed 0 --episodes 1000 \\
        --runs-dir runs/risk --out-dir docs/results/risk

Each risk level A is one `scripts/train.py --env RiskyPointMaze --num-seeds K --seed S --agent.risk-alpha A`
run (printed before it starts) in RUNS_DIR/alpha_<A>; every seed's exported policy is then evaluated
(deterministic actions; the env's randomness: start noise and gusts) by `tqc_jax.experiments.risk`. OUT_DIR
gets results.json (every number), results.md (the table, mean ± std over seeds) and routes.png.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Tuple


@dataclass(frozen=True)
class RiskArgs:
    """Train and evaluate TQC at several CVaR levels on RiskyPointMaze."""

    alphas: Tuple[float, ...] = (1.0, 0.25, 0.1)
    """risk_alpha of each cell (1.0 = the mean actor)."""
    num_seeds: int = 3
    seed: int = 0
    """Seeds seed, seed + 1, ... (the same in every cell)."""
    episodes: int = 1000
    """Evaluation episodes per seed."""
    runs_dir: Path = Path("runs/risk")
    out_dir: Path = Path("docs/results/risk")
    total_steps: int = 0
    """Env steps per seed; 0 keeps the env's preset."""
    skip_train: bool = False
    """Only evaluate the runs already in RUNS_DIR."""


def cell_dir(args: RiskArgs, alpha: float) -> Path:
    return args.runs_dir / f"alpha_{alpha:g}"


def train_command(args: RiskArgs, alpha: float) -> list:
    cmd = ["--env", "RiskyPointMaze", "--num-seeds", str(args.num_seeds), "--seed", str(args.seed),
           "--agent.risk-alpha", f"{alpha:g}", "--run-dir", str(cell_dir(args, alpha)), "--log.no-progress-bar",
           "--log.no-tensorboard"]
    if args.total_steps:
        cmd += ["--total-steps", str(args.total_steps)]
    return cmd


def fmt(s) -> str:
    return f"{s['mean']:.3f} ± {s['std']:.3f}"


def main(argv=None) -> int:
    """Bad input (a flag, a missing policy with --skip-train, a platform fault) is one line and exit status 2, a
    training run's failure its exit status, Ctrl-C 130 with one line; anything else keeps its traceback."""
    from tqc_jax.cli.common import EXIT_INTERRUPTED, report_input_error, start_platform, tyro_cli
    from tqc_platform.errors import InputError

    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        start_platform(argv)  # XLA_FLAGS and the backend, before anything uses JAX
        return experiment(tyro_cli(RiskArgs, argv, "risk_experiment.py"))
    except InputError as e:
        return report_input_error(e)
    except KeyboardInterrupt:
        print("interrupted: the finished cells are kept in RUNS_DIR (--skip-train evaluates them); results.json is "
              "written at the end", file=sys.stderr)
        return EXIT_INTERRUPTED


def experiment(args: RiskArgs) -> int:
    from tqc_jax.cli.main import train_main
    from tqc_jax.experiments import risk

    cells, panels, timing = {}, {}, {}
    for alpha in args.alphas:
        if not args.skip_train:
            cmd = train_command(args, alpha)
            print("python scripts/train.py " + " ".join(cmd), flush=True)
            t0 = time.perf_counter()
            status = train_main(cmd)  # it printed its one line
            if status != 0:
                return status
            timing[f"{alpha:g}"] = time.perf_counter() - t0
        per_seed, trajectories = [], []
        for s in range(args.seed, args.seed + args.num_seeds):
            res = risk.evaluate_policy(cell_dir(args, alpha) / f"seed_{s}" / "policy", args.episodes, seed=10_000 + s)
            per_seed.append(dict(res["stats"], seed=s))
            trajectories.append({"xy": res["xy"], "gust": res["gust"], "seed": s})
            st = res["stats"]
            print(f"risk_alpha {alpha:g} seed {s}: return {st['return_mean']:.3f}, CVaR10 {st['return_cvar10']:.3f}, "
                  f"gust {st['gust_rate']:.3f}, routes {st['route_fractions']}", flush=True)
        cells[f"{alpha:g}"] = {"per_seed": per_seed, "over_seeds": risk.summarize(per_seed)}
        panels[f"risk_alpha = {alpha:g}"] = trajectories
    args.out_dir.mkdir(parents=True, exist_ok=True)
    previous = args.out_dir / "results.json"
    if args.skip_train and previous.is_file():  # keep the wall-clock of the run that trained these cells
        timing = json.loads(previous.read_text()).get("train_wall_clock_s", {})
    import envs

    order = sorted(cells, key=float, reverse=True)  # the table and figure go from the mean actor down
    cells = {a: cells[a] for a in order}
    panels = {f"risk_alpha = {a}": panels[f"risk_alpha = {a}"] for a in order}
    risk.plot_routes(panels, envs.make("RiskyPointMaze"), args.out_dir / "routes.png")
    lines = ["| risk_alpha | mean return | CVaR-10% of the return | gust rate | short way | long way | success | "
             "episode length |", "|---|---|---|---|---|---|---|---|"]
    for a, c in cells.items():
        o = c["over_seeds"]
        lines.append(f"| {a} | {fmt(o['return_mean'])} | {fmt(o['return_cvar10'])} | {fmt(o['gust_rate'])} | "
                     f"{fmt(o['route_short'])} | {fmt(o['route_long'])} | {fmt(o['success_rate'])} | "
                     f"{o['length_mean']['mean']:.1f} |")
    references = {}
    for way in ("short", "long"):  # scripted controllers: what each way is worth, measured the same way
        st = risk.evaluate_act(risk.waypoint_policy(way), episodes=args.episodes, seed=10_000)["stats"]
        references[way] = st
        lines.append(f"| scripted {way} way | {st['return_mean']:.3f} | {st['return_cvar10']:.3f} | {st['gust_rate']:.3f} | "
                     f"{st['route_fractions']['short']:.3f} | {st['route_fractions']['long']:.3f} | "
                     f"{st['success_rate']:.3f} | {st['length_mean']:.1f} |")
    table = "\n".join(lines)
    (args.out_dir / "results.md").write_text(
        f"{args.num_seeds} seeds ({args.seed}..{args.seed + args.num_seeds - 1}) per cell, {args.episodes} evaluation "
        f"episodes per seed; mean ± std over seeds.\n\n{table}\n")
    record = {"args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
              "train_commands": {f"{a:g}": "python scripts/train.py " + " ".join(train_command(args, a)) for a in args.alphas},
              "train_wall_clock_s": timing, "cells": cells, "scripted_references": references}
    (args.out_dir / "results.json").write_text(json.dumps(record, indent=1))
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
