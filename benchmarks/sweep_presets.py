"""Throughput and early learning against the update-to-data ratio: short preset runs at several
(num_envs, batch, updates per vector step) points.

    python benchmarks/sweep_presets.py --envs FetchPush FetchPickAndPlace --minutes-per-point 0.85 \\
        --out docs/results/gpu/sweep_fetch.json                      # JSON + docs/results/gpu/sweep_fetch.png
    python benchmarks/sweep_presets.py --compile-only --envs FetchPush --points 2048x4096x8   # fill the XLA cache
    python benchmarks/sweep_presets.py --envs ENV ... -- --agent.compute-dtype bfloat16   # train.py flags after --

Every point ``NxBxG`` is the env's preset (`tqc_jax/config/presets.py`, train.py flags after ``--`` applied) with
num_envs N, batch B and G updates per vector step, run through `tqc_jax.run.training_run.train_spec` for
`--minutes-per-point` (or until the main metric reaches the highest of `--thresholds`), evaluating every
`--eval-every` env steps. The update-to-data ratio is UTD = B * G / N: how often each collected transition
is sampled, on average (the preset, 2048x4096x8, has 16). Recorded per point: env steps/s over the chunks
after the first (evaluations included; the first chunk holds the compilation), the seconds from the run's
start (build and compilation, or its load from a persistent cache, included) and env steps to each
threshold, the final main metric and the evaluation curve. The plot (`--out` with .png) shows env steps/s,
the seconds to the lowest threshold and the final metric against UTD, one line per env.

Default points: N = 2048 and B = 4096 (the preset's) with G = 2, 8, 32, i.e. UTD 4, 16, 64: G is the one
knob that changes the update cost per collected transition with the physics unchanged (2048 envs), so the
curve isolates it: G = 2 is a quarter of the preset's update work per vector step, G = 32 four times it.
Six points fit one 10-minute device call only with compilation cached (`--compile-only` in parallel first,
see benchmarks/gpu/gpu_sweep.sh) and ~50 s of training each; 0.95 success is not expected within that, so the
low threshold (0.5) and the final success carry the comparison (a longer call, or two, can run fewer points
for longer with --minutes-per-point).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Optional, Tuple

import common  # sets up XLA flags before jax

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_POINTS = ("2048x4096x2", "2048x4096x8", "2048x4096x32")


def parse_point(text: str) -> Tuple[int, int, int]:
    try:
        n, b, g = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"point {text!r} is not NUM_ENVSxBATCHxUPDATES (e.g. 2048x4096x8)") from None
    if min(n, b, g) < 1:
        raise argparse.ArgumentTypeError(f"point {text!r}: every number must be positive")
    return n, b, g


def point_config(env: str, point, args, train_args):
    n, b, g = point
    cfg = common.train_config(env, train_args, fixed=(
        "--loop.num-envs", "--num-envs", "--loop.batch-size", "--loop.grad-updates-per-step", "--loop.eval-every",
        "--loop.total-steps", "--total-steps"))
    loop = dataclasses.replace(cfg.loop, num_envs=n, batch_size=b, grad_updates_per_step=g,
                               eval_every=args.eval_every, total_steps=args.max_env_steps)
    return cfg.replace(loop=loop)


def compile_point(cfg) -> dict:
    from tqc_jax.training.programs import Trainer

    trainer = Trainer(cfg)
    trainer.check_fits()
    return dict(trainer.compile(trainer.init()).compile_times)


def run_point(cfg, args) -> dict:
    from tqc_jax.config import CheckpointConfig, LogConfig
    from tqc_jax.training.loop import main_metric
    from tqc_jax.run.spec import build_program
    from tqc_jax.run.spec import RunSpec
    from tqc_jax.run.training_run import train_spec

    t0 = time.time()
    top = max(args.thresholds)
    curve: List[dict] = []
    with tempfile.TemporaryDirectory() as tmp:
        spec = RunSpec(cfg, run_dir=Path(tmp) / "run", max_minutes=args.minutes_per_point,
                       checkpoint=CheckpointConfig(save_buffer=False),
                       log=LogConfig(tensorboard=False, progress_bar=False, export_policy=False), handle_sigint=False)
        program = build_program(spec)
        key = main_metric(program.loop.goal_env)

        def hook(carry, step, ms):
            if key in ms[0]:
                curve.append({"seconds": round(time.time() - t0, 3), "env_steps": int(step), "value": ms[0][key]})
                return ms[0][key] >= top
            return False

        result = train_spec(spec, hooks=[hook], program=program, say=lambda line: None)
    hist = result.histories[0]
    steady = None
    if len(hist) > 1 and hist[-1]["wall_time"] > hist[0]["wall_time"]:
        steady = (hist[-1]["env_steps"] - hist[0]["env_steps"]) / (hist[-1]["wall_time"] - hist[0]["wall_time"])
    final = hist[-1].get(key) if hist else None
    to = {}
    for th in args.thresholds:
        first = next((c for c in curve if c["value"] >= th), None)
        to[str(th)] = {"seconds": first["seconds"], "env_steps": first["env_steps"]} if first else None
    n, b, g = cfg.loop.num_envs, cfg.loop.batch_size, cfg.loop.grad_updates_per_step
    return {"num_envs": n, "batch_size": b, "updates_per_step": g, "utd": b * g / n, "metric": key,
            "env_steps_per_s": steady, "env_steps": int(hist[-1]["env_steps"]) if hist else 0,
            "seconds": time.time() - t0, "final": final, "to_threshold": to, "curve": curve,
            "compile_s": dict(result.program.compile_times)}


def plot(res: dict, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    low = str(min(res["args"]["thresholds"]))
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    for env, rows in res["envs"].items():
        rows = sorted(rows, key=lambda r: r["utd"])
        u = [r["utd"] for r in rows]
        axes[0].plot(u, [r["env_steps_per_s"] or float("nan") for r in rows], "o-", label=env)
        axes[1].plot(u, [r["to_threshold"][low]["seconds"] if r["to_threshold"][low] else float("nan") for r in rows],
                     "o-", label=env)
        axes[2].plot(u, [r["final"] if r["final"] is not None else float("nan") for r in rows], "o-", label=env)
        for r in rows:
            axes[0].annotate(f"{r['num_envs']}x{r['batch_size']}x{r['updates_per_step']}",
                             (r["utd"], r["env_steps_per_s"] or 0), fontsize=7)
    titles = ("env steps/s (after the first chunk)", f"seconds to {low} (from the run's start)",
              f"main metric after {res['args']['minutes_per_point']} min")
    for ax, title in zip(axes, titles):
        ax.set_xscale("log", base=2)
        ax.set_xlabel("updates per collected transition (B * G / N)")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"{res['device']}, jax {res['versions']['jax']}, {res['date']}", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv: Optional[List[str]] = None):
    own, train_args = common.split_train_args(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["FetchPush", "FetchPickAndPlace"])
    p.add_argument("--points", nargs="+", type=parse_point, default=[parse_point(x) for x in DEFAULT_POINTS],
                   help="NUM_ENVSxBATCHxUPDATES per point")
    p.add_argument("--minutes-per-point", type=float, default=0.85)
    p.add_argument("--thresholds", type=float, nargs="+", default=[0.5, 0.95],
                   help="main-metric levels to time; a point stops at the highest")
    p.add_argument("--eval-every", type=int, default=250_000, help="env steps between evaluations")
    p.add_argument("--max-env-steps", type=int, default=100_000_000, help="a cap the time limit should end first")
    p.add_argument("--compile-only", action="store_true",
                   help="only compile each point's chunk and evaluation (to fill a persistent compilation cache)")
    p.add_argument("--out", default=str(ROOT / "docs" / "results" / "gpu" / "sweep_fetch.json"),
                   help="JSON results; the plot goes next to it (.png)")
    args = p.parse_args(own)
    if not args.minutes_per_point > 0:
        p.error(f"--minutes-per-point must be positive, got {args.minutes_per_point}")
    if args.eval_every < 1 or args.max_env_steps < 1:
        p.error("--eval-every and --max-env-steps must be positive")
    res = dict(common.header(), command=common.command_line(), git_rev=common.git_rev(ROOT),
               args=dict(vars(args), points=[f"{n}x{b}x{g}" for n, b, g in args.points]), train_args=train_args,
               envs={})
    for env in args.envs:
        res["envs"][env] = []
        for point in args.points:
            cfg = point_config(env, point, args, train_args)
            label = f"{env} {point[0]}x{point[1]}x{point[2]}"
            if args.compile_only:
                t = time.time()
                times = compile_point(cfg)
                print(f"{label}: compiled in {time.time() - t:.1f} s {json.dumps({k: round(v, 1) for k, v in times.items()})}",
                      flush=True)
                continue
            try:
                r = run_point(cfg, args)
            except Exception as e:  # noqa: BLE001 - record it (e.g. out of memory) and go on with the other points
                print(f"{label}: failed: {type(e).__name__}: {str(e).splitlines()[0][:300]}", flush=True)
                res.setdefault("errors", []).append({"env": env, "point": list(point), "error": f"{type(e).__name__}: {e}"[:1000]})
                continue
            res["envs"][env].append(r)
            print(f"{label} (UTD {r['utd']:g}): {r['env_steps_per_s'] or 0:,.0f} env steps/s, {r['env_steps']:,} env "
                  f"steps in {r['seconds']:.0f} s, final {r['metric']} {r['final']}, to thresholds "
                  f"{json.dumps(r['to_threshold'])}", flush=True)
            common.write(args.out, res)
    if args.compile_only:
        return res
    common.write(args.out, res)
    print(f"plot: {plot(res, Path(args.out).with_suffix('.png'))}", flush=True)
    return res


if __name__ == "__main__":
    main()
