"""The updates-per-env-step map (issue 34 item 3): TQC against SAC at each rate, from the cells' run dirs or logs.

    python benchmarks/utd_map.py --runs DIR [DIR ...] --out docs/results/experiments/utd_map [--steps 1000000]

Each DIR holds cells named `<env>_utd<rate>_<algo>` (as `benchmarks/gpu/gpu_utd_map.sh` writes them): a run dir
of K vmapped seeds (`seed_<s>/metrics.jsonl`, `summary.json`) and/or the run's log `<name>.log` (with the
run's `<name>.summary.json` beside it, its last evaluation gets the seeds' spread). Per cell it
reads the evaluation curve (env steps, seconds since the run started with compilation included, mean eval
return over seeds, and per seed where the run dir has them). Per env and rate it reports, for TQC and SAC:
- the return at equal env steps (the last evaluation at or before `--steps`, +2 % for the chunk boundary), mean +- std over seeds;
- the return at equal wall-clock: the last evaluation at or before the row's clock (the shorter of the TQC
  and SAC cells' times to their last evaluation; both cells of a row ran on one card, which the row names);
- the AUC (mean eval return over the evaluations up to `--steps`, the trapezoid rule over env steps
  normalised by the span), and the ratio TQC / SAC of each.
Writes utd_map.json (rows and curves), utd_map.md (the table) and utd_map.png (TQC/SAC against updates per
env step, a line per env, log x; beside it return against wall-clock per cell).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

CELL = re.compile(r"^(?P<env>[A-Za-z0-9_]+?)_utd(?P<utd>[0-9.]+)_(?P<algo>[a-z0-9]+)$")
LOG_EVAL = re.compile(r"^step ([0-9,]+)\s+([0-9,.]+) steps/s\s+eval return (-?[0-9.]+)")
STEP_SLACK = 1.02  # a run's last evaluation falls on a chunk boundary: 1,011,200 env steps for a 1M run at 128 envs
LOG_COMPILE = re.compile(r"compiled the training chunk .* in ([0-9.]+) s")


def parse_log(path: Path) -> dict:
    """The curve in a run's log: (env steps, seconds since the run started, mean eval return) per evaluation.
    The console prints steps/s as env steps per seed over the run's time so far, so t = steps / rate."""
    curve, compile_s = [], None
    for line in path.read_text(errors="replace").splitlines():
        m = LOG_EVAL.match(line.strip())
        if m:
            step, rate = int(m.group(1).replace(",", "")), float(m.group(2).replace(",", ""))
            curve.append({"step": step, "run_time": step / rate if rate > 0 else None, "mean": float(m.group(3))})
        c = LOG_COMPILE.search(line)
        if c:
            compile_s = float(c.group(1))
    return {"curve": curve, "compile_s": compile_s, "source": path.name}


def parse_run_dir(path: Path) -> dict | None:
    """The curve of a K-seed run dir: per evaluation the seeds' returns (seed_<s>/metrics.jsonl), at `wall_time`
    (seconds since the run started, the first chunk's compilation included, as the log's clock; `run_time`
    starts after the first chunk and is used only where a file has no `wall_time`)."""
    seeds = sorted(path.glob("seed_*/metrics.jsonl"))
    if not seeds:
        return None
    per_seed = []
    for f in seeds:
        rows = [json.loads(x) for x in f.read_text().splitlines() if x.strip()]
        per_seed.append({r["step"]: (r.get("wall_time", r.get("run_time")), r["eval_return"]) for r in rows
                         if r.get("eval_return") is not None})
    steps = sorted(set.intersection(*(set(s) for s in per_seed)))
    curve = []
    for step in steps:
        vals = [s[step][1] for s in per_seed]
        times = [s[step][0] for s in per_seed if s[step][0] is not None]
        curve.append({"step": step, "run_time": max(times) if times else None, "mean": mean(vals), "seeds": vals})
    summary = path / "summary.json"
    compile_s, card = None, None
    if summary.exists():
        s = json.loads(summary.read_text())
        compile_s, card = (s.get("compile_s") or {}).get("chunk"), card_of(s)
    return {"curve": curve, "compile_s": compile_s, "card": card, "source": f"{path.name}/seed_*/metrics.jsonl"}


def card_of(summary: dict) -> str | None:
    """The card of a run's summary.json: "gpu x1 (NVIDIA H200)" -> "H200"."""
    device = summary.get("device") or ""
    return device.split("(", 1)[-1].rstrip(")").replace("NVIDIA ", "").replace(" 80GB HBM3", "") or None


def final_seeds(got: dict, summary: Path) -> None:
    """A log's last evaluation gets the seeds' values from the run's summary.json kept beside it
    (`<name>.summary.json`, per_seed[i].final.eval_return), when that summary is of the same env step."""
    if not summary.exists() or not got["curve"]:
        return
    s = json.loads(summary.read_text())
    vals = [p["final"]["eval_return"] for p in s.get("per_seed", [])]
    if vals and s.get("env_steps") == got["curve"][-1]["step"]:
        got["curve"][-1]["seeds"] = vals
        got["compile_s"] = got["compile_s"] or (s.get("compile_s") or {}).get("chunk")
        got["card"] = card_of(s)


def mean(xs):
    return sum(xs) / len(xs)


def std(xs):
    m = mean(xs)
    return math.sqrt(sum((x - m) ** 2 for x in xs) / len(xs))


def folder_card(d: Path) -> str | None:
    """The card of a folder's gpu.txt (nvidia-smi's csv: "name, memory.total [MiB], driver_version" then a row)."""
    f = Path(d) / "gpu.txt"
    if not f.exists():
        return None
    rows = [x for x in f.read_text().splitlines() if x.strip() and not x.startswith("name")]
    return rows[0].split(",")[0].replace("NVIDIA ", "").replace(" 80GB HBM3", "").strip() if rows else None


def find_cells(dirs) -> dict:
    cells = {}
    for d in dirs:
        card = folder_card(d)
        for p in sorted(Path(d).iterdir()):
            name = p.name[:-4] if p.suffix == ".log" else p.name
            m = CELL.match(name)
            if not m:
                continue
            key = (m.group("env"), m.group("utd"), m.group("algo"))
            got = parse_run_dir(p) if p.is_dir() else parse_log(p)
            if got and p.suffix == ".log":
                final_seeds(got, p.with_name(name + ".summary.json"))
            if got:
                got["card"] = got.get("card") or card
            if got and got["curve"] and (key not in cells or p.is_dir()):
                cells[key] = got  # a run dir (per-seed values) wins over a log
    return cells


def at_or_before(curve, key, limit):
    pts = [c for c in curve if c[key] is not None and c[key] <= limit + 1e-9]
    return pts[-1] if pts else None


def auc(curve, steps):
    pts = [c for c in curve if c["step"] <= steps * STEP_SLACK]
    if len(pts) < 2:
        return None
    area = sum((b["step"] - a["step"]) * (a["mean"] + b["mean"]) / 2 for a, b in zip(pts, pts[1:]))
    return area / (pts[-1]["step"] - pts[0]["step"])


def point(p):
    if p is None:
        return None
    out = {"step": p["step"], "run_time": p["run_time"], "mean": p["mean"]}
    if "seeds" in p:
        out["std"], out["n"] = std(p["seeds"]), len(p["seeds"])
    return out


def rows_of(cells, steps):
    envs = sorted({k[0] for k in cells})
    rows = []
    for env in envs:
        for utd in sorted({k[1] for k in cells if k[0] == env}, key=float):
            pair = [cells[(env, utd, a)] for a in ("tqc", "sac") if (env, utd, a) in cells]
            ends = [c["curve"][-1]["run_time"] for c in pair if c["curve"][-1]["run_time"]]
            clock = min(ends) if ends else None
            cards = sorted({c.get("card") or "?" for c in pair})
            row = {"env": env, "utd": float(utd), "clock_s": clock, "card": " / ".join(cards)}
            # equal env steps: `steps`, or the last evaluation both cells made if one stopped before it
            common = min([steps * STEP_SLACK] + [c["curve"][-1]["step"] for c in pair])
            row["steps"] = common
            for algo in ("tqc", "sac"):
                c = cells.get((env, utd, algo))
                if c is None:
                    continue
                row[algo] = {"at_steps": point(at_or_before(c["curve"], "step", common)),
                             "at_clock": point(at_or_before(c["curve"], "run_time", clock)) if clock else None,
                             "auc": auc(c["curve"], steps), "compile_s": c["compile_s"], "source": c["source"],
                             "last": point(c["curve"][-1])}
            for what in ("at_steps", "at_clock"):
                t, s = (row.get(a, {}).get(what) for a in ("tqc", "sac"))
                row[f"ratio_{what}"] = t["mean"] / s["mean"] if t and s and s["mean"] > 0 else None
            t, s = (row.get(a, {}).get("auc") for a in ("tqc", "sac"))
            row["ratio_auc"] = t / s if t and s and s > 0 else None
            rows.append(row)
    return rows


def fmt(p):
    if p is None:
        return "-"
    s = f"{p['mean']:,.0f}" + (f" ± {p['std']:,.0f}" if "std" in p else "")
    return s + f" @{p['step'] / 1e6:.2f}M"


def table(rows, steps) -> str:
    lines = [f"| env | updates per env step | TQC at {steps / 1e6:g}M env steps | SAC | TQC/SAC | TQC at equal wall-clock | "
             "SAC | TQC/SAC | clock (s) | AUC TQC | AUC SAC | TQC/SAC | card |", "|" + "---|" * 13]
    r2 = lambda x: "-" if x is None else f"{x:.2f}"
    for r in rows:
        t, s = r.get("tqc", {}), r.get("sac", {})
        lines.append(f"| {r['env']} | {r['utd']:g} | {fmt(t.get('at_steps'))} | {fmt(s.get('at_steps'))} | "
                     f"{r2(r['ratio_at_steps'])} | {fmt(t.get('at_clock'))} | {fmt(s.get('at_clock'))} | "
                     f"{r2(r['ratio_at_clock'])} | {r['clock_s'] or 0:.0f} | "
                     f"{'-' if t.get('auc') is None else format(t['auc'], ',.0f')} | "
                     f"{'-' if s.get('auc') is None else format(s['auc'], ',.0f')} | {r2(r['ratio_auc'])} | {r['card']} |")
    return "\n".join(lines) + "\n"


def figure(rows, cells, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    for env in sorted({r["env"] for r in rows}):
        pts = [(r["utd"], r["ratio_at_steps"]) for r in rows if r["env"] == env and r["ratio_at_steps"]]
        if pts:
            a.plot(*zip(*pts), "o-", label=f"{env}, equal env steps")
        pts = [(r["utd"], r["ratio_at_clock"]) for r in rows if r["env"] == env and r["ratio_at_clock"]]
        if pts:
            a.plot(*zip(*pts), "s--", label=f"{env}, equal wall-clock")
    a.axhline(1.0, color="grey", lw=0.8)
    a.set_xscale("log"), a.set_xlabel("updates per env step"), a.set_ylabel("TQC / SAC eval return"), a.legend(fontsize=7)
    # One colour per rate, the line's style per algorithm (TQC solid, SAC dashed), a marker per env.
    rates = sorted({utd for (_, utd, _) in cells})
    colour = {u: plt.cm.viridis(i / max(1, len(rates) - 1) * 0.9) for i, u in enumerate(rates)}
    marker = {e: m for e, m in zip(sorted({env for (env, _, _) in cells}), "o^sDvP*")}
    for (env, utd, algo), c in sorted(cells.items()):
        pts = [(p["run_time"], p["mean"]) for p in c["curve"] if p["run_time"] is not None]
        if pts:
            b.plot(*zip(*pts), "-" if algo == "tqc" else "--", color=colour[utd], marker=marker[env], ms=3,
                   label=f"{env} {algo} {utd}")
    b.set_xlabel("seconds since the run started (compile included)"), b.set_ylabel("eval return"), b.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", nargs="+", required=True, help="folders holding <env>_utd<rate>_<algo> run dirs or logs")
    ap.add_argument("--out", required=True, help="folder for utd_map.json, utd_map.md, utd_map.png")
    ap.add_argument("--steps", type=int, default=1_000_000, help="the equal env steps (default 1M)")
    ap.add_argument("--no-figure", action="store_true")
    a = ap.parse_args(argv)
    for d in a.runs:
        if not Path(d).is_dir():
            print(f"utd_map: --runs {d}: not a folder", file=sys.stderr)
            return 2
    cells = find_cells(a.runs)
    if not cells:
        print(f"utd_map: no cell named <env>_utd<rate>_<algo> in {' '.join(a.runs)}", file=sys.stderr)
        return 2
    rows = rows_of(cells, a.steps)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    curves = {"_".join(k): c for k, c in cells.items()}
    (out / "utd_map.json").write_text(json.dumps({"steps": a.steps, "rows": rows, "curves": curves}, indent=1))
    (out / "utd_map.md").write_text(table(rows, a.steps))
    if not a.no_figure:
        figure(rows, cells, out / "utd_map.png")
    print(table(rows, a.steps))
    return 0


if __name__ == "__main__":
    sys.exit(main())
