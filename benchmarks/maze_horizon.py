"""How far a PointMaze goal is, in cells and in env steps, against the discount's horizon (issue 30, item 3).

    python benchmarks/maze_horizon.py --policy policies/PointMaze_Medium --maze Medium --episodes 300 \
        --out docs/results/point_maze_horizon.json

1. Runs an exported policy in the original Gymnasium-Robotics env (`PointMaze_<maze>-v3`, C MuJoCo) and
   records, per episode, the shortest path in cells from the start cell to the goal cell (breadth-first on
   the map, 4-connected), the first step at which the ball is within the goal threshold, and whether the
   episode ended in success (the episodes and the geometry are the library's: `tqc_jax.analysis.maze_failures`,
   `tqc_jax.analysis.maze_paths`). From these: success rate per path length, and env steps per cell of path.
2. For every maze map, the path lengths of the reset distribution (goal cell uniform, reset cell uniform among
   the free cells whose centre is more than 0.5 from the goal: every other cell), converted to env steps with
   the measured steps per cell, and what a sparse reward of 1 per step at the goal is worth from there:
   gamma**k / (1 - gamma) at k steps, for the discounts of the presets and a few others.

NumPy and gymnasium-robotics: nothing runs in JAX, no training.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from envs.point_maze.maps import EPISODE_LENGTHS, MAPS  # noqa: E402
from tqc_jax.analysis.maze_paths import by_path_length, path_cells, reset_path_lengths, steps_per_cell  # noqa: E402

GAMMAS = (0.95, 0.98, 0.99, 0.995)


def run_policy(policy_dir: Path, maze: str, episodes: int, seed: int) -> list:
    """Per episode of the policy in the original env (`maze_failures.original_episodes`: episode i reset with
    seed + i): the shortest path in cells, the first step within the goal radius, the final success, the steps."""
    from tqc_jax.analysis.maze_failures import original_episodes
    from tqc_jax.run.policy import load_policy

    eps = original_episodes(load_policy(policy_dir), f"PointMaze_{maze}", episodes, seed)
    return [{"path_cells": path_cells(maze, e["start"], e["goal"]), "first_success_step": e["first_success_step"],
             "success": e["success"], "steps": len(e["path"]) - 1} for e in eps]


def horizon_table(spc: float) -> list:
    out = []
    for maze in MAPS:
        cells = reset_path_lengths(maze)
        k = cells * spc
        row = {"maze": maze, "episode_length": EPISODE_LENGTHS[maze], "median_path_cells": float(np.median(cells)),
               "p90_path_cells": float(np.percentile(cells, 90)), "max_path_cells": int(cells.max()),
               "median_steps": float(np.median(k)), "p90_steps": float(np.percentile(k, 90)),
               "share_over_episode": float(np.mean(k > EPISODE_LENGTHS[maze]))}
        for g in GAMMAS:  # value of the goal from the p90 path, relative to being there: gamma**k
            row[f"gamma_{g}_p90"] = float(g ** np.percentile(k, 90))
        out.append(row)
    return out


def markdown(result: dict) -> str:
    lines = [f"Policy {result['policy']} in PointMaze_{result['maze']}-v3, {result['episodes']} episodes: success "
             f"{result['success']:.3f}; {result['steps_per_cell']:.1f} env steps per cell of path (median).", "",
             "| path (cells) | episodes | success | median first-success step |", "|---|---|---|---|"]
    for r in result["by_path_length"]:
        first = f"{r['median_first_success_step']:.0f}" if r["median_first_success_step"] else "-"
        lines.append(f"| {r['path_cells']} | {r['episodes']} | {r['success']:.2f} | {first} |")
    lines += ["", "| maze | episode | path cells: median / p90 / max | env steps: median / p90 | "
              + " | ".join(f"gamma^k at p90, gamma {g}" for g in GAMMAS) + " |",
              "|---|---|---|---|" + "---|" * len(GAMMAS)]
    for r in result["horizon"]:
        lines.append(f"| {r['maze']} | {r['episode_length']} | {r['median_path_cells']:.0f} / {r['p90_path_cells']:.0f} / "
                     f"{r['max_path_cells']} | {r['median_steps']:.0f} / {r['p90_steps']:.0f} | "
                     + " | ".join(f"{r[f'gamma_{g}_p90']:.3g}" for g in GAMMAS) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", type=Path, required=True)
    ap.add_argument("--maze", default="Medium", choices=sorted(MAPS))
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=123)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    if args.episodes <= 0:
        print(f"maze_horizon: --episodes must be positive, got {args.episodes}", file=sys.stderr)
        return 2
    rows = run_policy(args.policy, args.maze, args.episodes, args.seed)
    spc = steps_per_cell(rows)
    result = {"policy": str(args.policy), "maze": args.maze, "episodes": args.episodes, "seed": args.seed,
              "success": float(np.mean([r["success"] for r in rows])), "steps_per_cell": spc,
              "by_path_length": by_path_length(rows), "horizon": horizon_table(spc), "episodes_detail": rows}
    text = markdown(result)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
        args.out.with_suffix(".md").write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
