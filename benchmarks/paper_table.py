"""The paper's main table from grid runs: TQC against SAC per task, at equal env steps and at equal wall-clock.

    python benchmarks/paper_table.py GRID_TASK_DIR [GRID_TASK_DIR ...] --out DIR

Each GRID_TASK_DIR is one task's grid output (`python -m tqc_jax.experiments.grid --out-dir ...`: a folder
`cells/<label>/seed_<k>/metrics.jsonl` per cell), finished or stopped by its budget. The TQC cell is the one
with the paper's shape (N = 25 atoms, N_c = 3 critics) and the task's preset d; SAC is the cell `sac`.

For every task it reports, mean +- std over seeds:
* **equal env steps**: each algorithm's eval return at the last evaluation step that both reached (for a
  finished pair, the budget), the area under the eval curve up to that step, and TQC / SAC of both;
* **equal wall-clock**: at the wall-clock T at which the faster algorithm made its last evaluation at the
  common step, the other's eval return at its latest evaluation made by T (both clocks count from each
  cell's process start, compilation included), and TQC / SAC;
* the paper's SAC and TQC (Kuznetsov et al. 2020, as the project's reference presentation gives them), marked
  as the paper's: 1 env, 1 update per env step, ~1-3M env steps.

Writes DIR/paper_table.md, DIR/paper_table.json and DIR/paper_table.png (ours beside the paper's).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path
from typing import Dict, List, Optional

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tqc_jax.run.stats import auc, mean_std  # noqa: E402

PAPER = {  # task: (SAC, TQC), average returns of the paper's table (the project's reference presentation)
    "halfcheetah": (11520, 12102),
    "hopper": (3234, 3512),
    "walker2d": (4682, 5134),
    "ant": (5876, 6431),
    "humanoid": (5237, 6048),
}
TQC_LABEL = re.compile(r"^tqc_N=25_d=(\d+)_Nc=3$")


def eval_points(metrics_file: Path) -> List[Dict[str, float]]:
    """The evaluations of one seed's run: [{env_steps, wall_time, eval_return}], in env-step order."""
    pts = []
    for line in metrics_file.read_text().splitlines():
        m = json.loads(line)
        if m.get("eval_return") is not None and math.isfinite(m["eval_return"]):
            pts.append({"env_steps": int(m["env_steps"]), "wall_time": float(m["wall_time"]),
                        "eval_return": float(m["eval_return"])})
    return sorted(pts, key=lambda p: p["env_steps"])


def cell_points(cell_dir: Path) -> List[List[Dict[str, float]]]:
    seeds = sorted(cell_dir.glob("seed_*/metrics.jsonl"), key=lambda p: int(p.parent.name.split("_")[1]))
    return [eval_points(p) for p in seeds]


def common_last_step(*cells: List[List[Dict[str, float]]]) -> Optional[int]:
    """The last evaluation step that every seed of every cell reached (None when they share none)."""
    sets = [{p["env_steps"] for p in seed} for cell in cells for seed in cell]
    common = set.intersection(*sets) if sets else set()
    return max(common) if common else None


def at_step(cell, step: int) -> Dict[str, object]:
    """Per seed: the eval return at `step`, the AUC of the eval curve up to it and the wall-clock it took."""
    ret, area, wall = [], [], []
    for seed in cell:
        upto = [p for p in seed if p["env_steps"] <= step]
        ret.append(upto[-1]["eval_return"])
        area.append(auc([p["env_steps"] for p in upto], [p["eval_return"] for p in upto]))
        wall.append(upto[-1]["wall_time"])
    return {"return": mean_std(ret), "auc": mean_std(area), "wall_time": mean_std(wall), "per_seed_return": ret}


def latest_by(cell, t: float) -> Dict[str, object]:
    """Per seed: the eval return of the latest evaluation made by wall-clock `t` (NaN if none was) and its step."""
    ret, steps = [], []
    for seed in cell:
        done = [p for p in seed if p["wall_time"] <= t]
        ret.append(done[-1]["eval_return"] if done else float("nan"))
        steps.append(done[-1]["env_steps"] if done else 0)
    return {"return": mean_std(ret), "env_steps": steps}


def ratio(a: float, b: float) -> float:
    return a / b if b and math.isfinite(a) and math.isfinite(b) else float("nan")


def task_row(task_dir: Path) -> Optional[Dict[str, object]]:
    cells = {d.name: d for d in (task_dir / "cells").iterdir() if d.is_dir()}
    tqc_name = next((n for n in sorted(cells) if TQC_LABEL.match(n) and n != "tqc_N=25_d=0_Nc=3"), None)
    tqc_name = tqc_name or ("tqc_N=25_d=0_Nc=3" if "tqc_N=25_d=0_Nc=3" in cells else None)
    if tqc_name is None or "sac" not in cells:
        return None
    tqc, sac = cell_points(cells[tqc_name]), cell_points(cells["sac"])
    step = common_last_step(tqc, sac)
    if step is None:
        return None
    t_at, s_at = at_step(tqc, step), at_step(sac, step)
    # Equal wall-clock: the faster algorithm's time to the common step, the other's latest evaluation by then.
    t_wall, s_wall = t_at["wall_time"]["mean"], s_at["wall_time"]["mean"]
    if s_wall <= t_wall:
        clock, tqc_clock, sac_clock = s_wall, latest_by(tqc, s_wall), {"return": s_at["return"], "env_steps": [step]}
    else:
        clock, tqc_clock, sac_clock = t_wall, {"return": t_at["return"], "env_steps": [step]}, latest_by(sac, t_wall)
    task = task_dir.name
    return {
        "task": task, "tqc_cell": tqc_name, "seeds": len(tqc), "common_env_steps": step,
        "tqc_at_steps": t_at, "sac_at_steps": s_at,
        "ratio_final": ratio(t_at["return"]["mean"], s_at["return"]["mean"]),
        "ratio_auc": ratio(t_at["auc"]["mean"], s_at["auc"]["mean"]),
        "wall_clock_s": clock, "tqc_at_clock": tqc_clock, "sac_at_clock": sac_clock,
        "ratio_wall_clock": ratio(tqc_clock["return"]["mean"], sac_clock["return"]["mean"]),
        "paper": dict(zip(("sac", "tqc"), PAPER[task])) if task in PAPER else None,
    }


def fmt(s: Dict[str, float]) -> str:
    return f"{s['mean']:,.0f} ± {s['std']:,.0f}" if math.isfinite(s["mean"]) else "n/a"


def markdown(rows: List[Dict[str, object]]) -> str:
    out = ["| task | cell | seeds | env steps (both) | TQC return | SAC return | TQC/SAC | TQC AUC | SAC AUC | "
           "TQC/SAC AUC | wall-clock (s) | TQC at it | SAC at it | TQC/SAC |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        out.append(
            f"| {r['task']} | {r['tqc_cell']} vs sac | {r['seeds']} | {r['common_env_steps']:,} | "
            f"{fmt(r['tqc_at_steps']['return'])} | {fmt(r['sac_at_steps']['return'])} | {r['ratio_final']:.2f} | "
            f"{fmt(r['tqc_at_steps']['auc'])} | {fmt(r['sac_at_steps']['auc'])} | {r['ratio_auc']:.2f} | "
            f"{r['wall_clock_s']:.0f} | {fmt(r['tqc_at_clock']['return'])} | {fmt(r['sac_at_clock']['return'])} | "
            f"{r['ratio_wall_clock']:.2f} |")
        if r["paper"]:
            p = r["paper"]
            out.append(f"| {r['task']}, **the paper's** | 1 env, 1 update per env step, ~1-3M steps | | | "
                       f"{p['tqc']:,} | {p['sac']:,} | {p['tqc'] / p['sac']:.2f} | | | | | | | |")
    return "\n".join(out) + "\n"


def bar_chart(rows: List[Dict[str, object]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(2.2 + 1.8 * len(rows), 3.6))
    width = 0.2
    for i, r in enumerate(rows):
        bars = [("ours SAC", r["sac_at_steps"]["return"], "tab:blue"), ("ours TQC", r["tqc_at_steps"]["return"], "tab:red")]
        for j, (name, s, color) in enumerate(bars):
            ax.bar(i + (j - 1.5) * width, s["mean"], width, yerr=s["std"], color=color, label=name if i == 0 else None)
        if r["paper"]:
            ax.bar(i + 0.5 * width, r["paper"]["sac"], width, color="tab:blue", alpha=0.35, hatch="//",
                   label="paper SAC" if i == 0 else None)
            ax.bar(i + 1.5 * width, r["paper"]["tqc"], width, color="tab:red", alpha=0.35, hatch="//",
                   label="paper TQC" if i == 0 else None)
    ax.set_xticks(range(len(rows)))
    ax.set_xticklabels([f"{r['task']}\n(ours at {r['common_env_steps'] / 1e6:.2f}M)" for r in rows])
    ax.set_ylabel("eval return")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("task_dirs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    rows = []
    for d in args.task_dirs:
        if not (d / "cells").is_dir():
            print(f"paper_table: {d} is not a grid task directory (no cells/ in it)", file=sys.stderr)
            return 2
        row = task_row(d)
        if row is None:
            print(f"paper_table: {d.name}: no TQC (N=25, N_c=3) and SAC cells with a shared evaluation; skipped")
        else:
            rows.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "paper_table.json").write_text(json.dumps(rows, indent=2) + "\n")
    (args.out / "paper_table.md").write_text(markdown(rows))
    if rows:
        bar_chart(rows, args.out / "paper_table.png")
    print(markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
