"""The README's headline tables, built from results files (`tqc_jax.analysis.tables`; never typed by hand).

`docs/results/headline.json` says, per row, WHICH results file holds the row and how to read it; every number
shown comes from that file (or, for the original-env success, from the task's `policies/<task>/provenance.json`):

* `goal`: one row per goal task: `task`, `threshold`, `from` = {`file`, `kind`, ...}, `reference` (the
  single-env PyTorch anchor, a sentence with its source: the only text of the row not read from a results file).
  `kind` is one of
  - ``"time_to_solve"``: a list of `benchmarks/time_to_solve.py` rows; the row with `env` == task and
    `git_rev` == `from.git_rev`: seconds from process start to the threshold, env steps, card, date;
  - ``"campaign"``: a `benchmarks/gpu/campaign.py` campaign.json; the result named `from.name` (default the task):
    seeds that reached the threshold, the slowest reaching seed's seconds since launch, its env steps; the best
    evaluation when none reached it; the card from its `device`, the date from `started_at`;
  - ``"metrics_csv"``: one run's metrics.csv: the first evaluation at or above the threshold (`run_time`:
    the loop's clock, imports and env build not included, which the row says).
  `from.commit` names the commit where the file itself does not.
* `tqc_sac`: rows of TQC against SAC, each `from` = {`tqc`, `sac`}: two K-seed summary.json files of
  `scripts/train.py --num-seeds K`, and `label` (what the cell's settings are).

May import: the standard library and `tqc_jax.analysis.provenance` (no JAX).
"""

from __future__ import annotations

import csv
import io
import json
import time
from pathlib import Path
from typing import Any, Dict, List, Mapping

SPEC = "docs/results/headline.json"
KINDS = ("time_to_solve", "campaign", "metrics_csv")


def _spec(root: Path) -> Dict[str, Any]:
    return json.loads((Path(root) / SPEC).read_text(encoding="utf-8"))


def goal_sources(root: Path) -> List[str]:
    """The spec, each goal row's results file and, where it exists, the task's provenance file."""
    spec = _spec(root)
    out = [SPEC]
    for row in spec["goal"]:
        out.append(row["from"]["file"])
        prov = f"policies/{row['task']}/provenance.json"
        if (Path(root) / prov).exists():
            out.append(prov)
    return list(dict.fromkeys(out))


def tqc_sac_sources(root: Path) -> List[str]:
    spec = _spec(root)
    return list(dict.fromkeys([SPEC] + [r["from"][a] for r in spec["tqc_sac"] for a in ("tqc", "sac")]))


def problems(root: Path) -> List[str]:
    """What is wrong with the spec: an unknown kind, a results file that does not exist."""
    try:
        spec = _spec(root)
    except (OSError, ValueError) as e:
        return [f"{SPEC}: cannot be read as JSON ({e})"]
    out = []
    for row in spec.get("goal", []):
        kind = row.get("from", {}).get("kind")
        if kind not in KINDS:
            out.append(f"{SPEC}: goal row {row.get('task')!r} has kind {kind!r}, not one of {', '.join(KINDS)}")
        f = row.get("from", {}).get("file")
        if not f or not (Path(root) / f).exists():
            out.append(f"{SPEC}: goal row {row.get('task')!r} names a file that does not exist: {f!r}")
    for row in spec.get("tqc_sac", []):
        for a in ("tqc", "sac"):
            f = row.get("from", {}).get(a)
            if not f or not (Path(root) / f).exists():
                out.append(f"{SPEC}: tqc_sac row {row.get('label')!r} names a {a} file that does not exist: {f!r}")
    return out


def _link(path: str, target_dir: str = "") -> str:
    """A link to `path` (from the root) from a file in `target_dir` (default: the root, the README)."""
    import os

    return f"[{Path(path).name}]({os.path.relpath(path, target_dir) if target_dir else path})"


def _card(device: str | None) -> str:
    if not device:
        return "?"
    return device.split("(", 1)[-1].rstrip(")").replace("NVIDIA ", "").replace(" 80GB HBM3", "")


def read_goal(row: Mapping[str, Any], data: Any) -> Dict[str, Any]:
    """One goal row's figures from its results file's parsed contents `data`."""
    src, thr = row["from"], row["threshold"]
    if src["kind"] == "time_to_solve":
        (r,) = [x for x in data if x["env"] == row["task"] and x["git_rev"] == src["git_rev"]]
        return {"reached": "1/1" if r["reached"] else "0/1", "seconds": r["seconds_to_threshold"],
                "clock": "from process start", "steps": r["env_steps_to_threshold"], "best": r["final_value"],
                "card": r["card"].replace("NVIDIA ", ""), "date": r["date"][:10], "commit": r["git_rev"]}
    if src["kind"] == "campaign":
        (r,) = [x for x in data["results"] if x["name"] == src.get("name", row["task"])]
        hit = [s for s in r["seeds"] if s.get("reached")]
        slow = max(hit, key=lambda s: s["since_launch_to_threshold_s"]) if hit else None
        return {"reached": f"{len(hit)}/{len(r['seeds'])}", "clock": "since launch",
                "seconds": slow["since_launch_to_threshold_s"] if slow else None,
                "steps": slow["steps_to_threshold"] if slow else None, "best": r["best"]["mean"],
                "best_steps": r["env_steps"]["mean"], "card": _card(r["device"]),
                "date": time.strftime("%Y-%m-%d", time.gmtime(data["started_at"])), "commit": src.get("commit")}
    rows = list(csv.DictReader(io.StringIO(data)))
    evals = [r for r in rows if r.get("eval_success")]
    hit = [r for r in evals if float(r["eval_success"]) >= thr]
    first = hit[0] if hit else None
    return {"reached": "1/1" if first else "0/1", "clock": "the loop's clock",
            "seconds": float(first["run_time"]) if first else None, "steps": int(float(first["step"])) if first else None,
            "best": max(float(r["eval_success"]) for r in evals), "best_steps": int(float(evals[-1]["step"])),
            "card": src.get("card", "?"), "date": src.get("date", "?"), "commit": src.get("commit")}


def _original(prov: Mapping[str, Any] | None) -> str:
    if not prov or prov["original_env"].get("success") is None:
        return "no policy yet"
    o = prov["original_env"]
    return f"{o['success']:.3f} ({o['episodes']} ep.)"


def render_goal(files: Mapping[str, Any]) -> str:
    spec = files[SPEC]
    lines = ["| task | threshold | seconds to it (clock) | env steps | seeds | card, date, commit | "
             "original env (committed policy) | single-env PyTorch reference |", "|---|---|---|---|---|---|---|---|"]
    for row in spec["goal"]:
        g = read_goal(row, files[row["from"]["file"]])
        if g["seconds"] is not None:
            when, steps = f"**{g['seconds']:.0f} s** ({g['clock']})", f"{g['steps'] / 1e6:.2f}M"
        else:
            when, steps = f"not reached: best {g['best']:.3f}", f"{g['best_steps'] / 1e6:.1f}M"
        prov = files.get(f"policies/{row['task']}/provenance.json")
        lines.append(f"| {row['task']} | {row['threshold']} | {when} | {steps} | {g['reached']} | "
                     f"{g['card']}, {g['date']}, {g['commit'] or '?'} ({_link(row['from']['file'])}) | "
                     f"{_original(prov)} | {row['reference']} |")
    return "\n".join(lines)


def _final(summary: Mapping[str, Any]) -> str:
    r = summary["final_mean_std"]["eval_return"]
    return f"{r['mean']:,.0f} ± {r['std']:,.0f}"


def render_tqc_sac(files: Mapping[str, Any]) -> str:
    spec = files[SPEC]
    lines = ["| task | settings | env steps | TQC | SAC | TQC / SAC | wall-clock TQC / SAC | card | files |",
             "|---|---|---|---|---|---|---|---|---|"]
    for row in spec["tqc_sac"]:
        t, s = files[row["from"]["tqc"]], files[row["from"]["sac"]]
        ratio = t["final_mean_std"]["eval_return"]["mean"] / s["final_mean_std"]["eval_return"]["mean"]
        wt = max(p["wall_time_s"] for p in t["per_seed"])
        ws = max(p["wall_time_s"] for p in s["per_seed"])
        lines.append(f"| {t['env']} | {row['label']} | {t['env_steps'] / 1e6:.2f}M | {_final(t)} | {_final(s)} | "
                     f"**{ratio:.2f}** | {wt:.0f} s / {ws:.0f} s | {_card(t['device'])} | "
                     f"{_link(row['from']['tqc'])}, {_link(row['from']['sac'])} |")
    return "\n".join(lines)




def included(path: str, link_from: str):
    """A table that is a generated Markdown file's text as it is (e.g. `benchmarks/utd_map.py`'s utd_map.md),
    followed by a link to it from the target's folder `link_from`: (sources, render) for `tables.Table`."""
    import os

    rel = os.path.relpath(path, link_from)

    def sources(root: Path) -> List[str]:
        return [path]

    def render(files: Mapping[str, Any]) -> str:
        return files[path].rstrip("\n") + f"\n\nGenerated from [{Path(path).name}]({rel}) (and its folder's files)."

    return sources, render


TIME_TO_SOLVE_GLOB = "docs/results/gpu/*/time_to_solve*.json"


def time_to_solve_sources(root: Path) -> List[str]:
    """Every `benchmarks/time_to_solve.py` results file under docs/results/gpu/, in the order of their paths."""
    return [p.relative_to(root).as_posix() for p in sorted(Path(root).glob(TIME_TO_SOLVE_GLOB))]


def render_time_to_solve(files: Mapping[str, Any]) -> str:
    """One row per time-to-solve run: seconds from process start to the threshold, compile included."""
    lines = ["| env | threshold | commit | settings | card | date | seconds to threshold (from process start) | "
             "env steps to it | chunk compile (s) | file |", "|---|---|---|---|---|---|---|---|---|---|"]
    rows = [(path, r) for path, data in files.items() for r in data]
    for path, r in sorted(rows, key=lambda x: (x[1]["date"], x[1]["git_rev"])):
        when = f"**{r['seconds_to_threshold']:.1f}**" if r["reached"] else f"not reached (final {r['final_value']:.3f})"
        steps = f"{r['env_steps_to_threshold']:,}" if r["reached"] else "-"
        comp = f"{r['compile_seconds']:.1f}" if r.get("compile_seconds") else "-"
        args = " ".join(r.get("train_args") or []) or "the preset"
        lines.append(f"| {r['env']} | {r['threshold']} | `{r['git_rev']}` | `{args}` | {r['card'].replace('NVIDIA ', '')} | "
                     f"{r['date'][:10]} | {when} | {steps} | {comp} | {_link(path, 'docs')} |")
    return "\n".join(lines)


FIGURE = "docs/results/headline.png"
FIGURE_DATA = "docs/results/headline_figure.json"
UTD_MAP = "docs/results/experiments/utd_map/utd_map.json"


def figure_data(root: Path) -> Dict[str, Any]:
    """What the README's picture plots, from the same files as its tables: per goal task the seconds to its
    threshold (or the best success when not reached), and TQC/SAC at equal env steps per updates per env step."""
    root = Path(root)
    spec = _spec(root)
    goal = []
    for row in spec["goal"]:
        src = root / row["from"]["file"]
        data = src.read_text() if row["from"]["kind"] == "metrics_csv" else json.loads(src.read_text())
        g = read_goal(row, data)
        goal.append({"task": row["task"], "seconds": g["seconds"], "best": g["best"], "threshold": row["threshold"]})
    m = json.loads((root / UTD_MAP).read_text()) if (root / UTD_MAP).exists() else {"rows": [], "steps": 0}
    ratio = [{"env": r["env"], "utd": r["utd"], "ratio": r["ratio_at_steps"], "card": r.get("card")}
             for r in m["rows"] if r.get("ratio_at_steps") is not None and r["steps"] >= m["steps"]]  # cells to 1M
    return {"sources": [SPEC, UTD_MAP], "goal": goal, "tqc_over_sac": ratio}


def draw_figure(data: Mapping[str, Any], path: Path) -> None:
    """Two panels: seconds to each goal task's threshold (a task not reached: its best success, hatched), and
    TQC / SAC eval return at equal env steps against updates per env step, a line per env. Written whole."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tqc_platform.files import save_png_atomic

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.6), dpi=100)
    goal = data["goal"]
    reached = [g for g in goal if g["seconds"] is not None]
    a.barh([g["task"] for g in reached], [g["seconds"] for g in reached], color="tab:blue")
    for g in reached:
        a.text(g["seconds"], g["task"], f" {g['seconds']:.0f} s", va="center", fontsize=8)
    for g in goal:
        if g["seconds"] is None:
            a.barh(g["task"], 0)
            a.text(0, g["task"], f" not yet: best {g['best']:.2f} of {g['threshold']}", va="center", fontsize=8,
                   color="tab:red")
    a.invert_yaxis()
    a.set_xlabel("seconds from launch to the success threshold, one GPU")
    for env in sorted({r["env"] for r in data["tqc_over_sac"]}):
        pts = sorted((r["utd"], r["ratio"]) for r in data["tqc_over_sac"] if r["env"] == env)
        b.plot(*zip(*pts), "o-", label=env)
    b.axhline(1.0, color="grey", lw=0.8)
    b.set_xscale("log")
    b.set_xlabel("updates per env step")
    b.set_ylabel("TQC / SAC eval return, 1M env steps")
    b.legend(fontsize=8)
    fig.tight_layout()
    save_png_atomic(fig, path)
    plt.close(fig)


def figure_sources(root: Path) -> List[str]:
    return [FIGURE_DATA]


def render_figure(files: Mapping[str, Any]) -> str:
    return (f"![seconds to solve per goal task; TQC / SAC per updates per env step]({FIGURE})\n\n"
            f"Drawn by `python scripts/make_tables.py` from [{Path(FIGURE_DATA).name}]({FIGURE_DATA}), "
            "the numbers of the tables above.")


def update_figure(root: Path, write: bool = True) -> List[str]:
    """The picture's data computed afresh against the committed FIGURE_DATA: with `write`, a differing one (or a
    missing picture) is written and drawn again. Returns one phrase when they differ (as `tables.update`)."""
    root = Path(root)
    data = figure_data(root)
    path = root / FIGURE_DATA
    old = json.loads(path.read_text()) if path.exists() else None
    if old == data and (root / FIGURE).exists():
        return []
    if write:
        from tqc_platform.files import atomic_write_text

        atomic_write_text(path, json.dumps(data, indent=1) + "\n")
        draw_figure(data, root / FIGURE)
    return [f"the headline picture's data in {FIGURE_DATA}"]


__all__ = ["SPEC", "KINDS", "goal_sources", "tqc_sac_sources", "problems", "read_goal", "render_goal",
           "render_tqc_sac", "included", "time_to_solve_sources", "render_time_to_solve", "FIGURE", "FIGURE_DATA",
           "figure_data", "draw_figure", "figure_sources", "render_figure", "update_figure"]
