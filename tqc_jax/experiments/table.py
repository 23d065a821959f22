"""Results over seeds: learning curves, final mean +- std, area under the eval curve, JSON and markdown."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Dict, List, Mapping, Sequence

import numpy as np

from tqc_jax.run.stats import mean_std


def _fmt(ms: Mapping[str, Any], digits: int) -> str:
    if ms is None or not math.isfinite(ms.get("mean", float("nan"))):
        return "n/a"
    return f"{ms['mean']:.{digits}f} ± {ms['std']:.{digits}f}"


def markdown_table(cells: Sequence[Mapping[str, Any]], metric: str) -> str:
    """One row per cell: final and AUC of `metric` (mean ± std over seeds), final bias, wall-clock."""
    digits = 3 if "success" in metric else 1
    bias_cols = sorted({k for c in cells for k in c.get("final_bias", {})})
    head = ["cell", "seeds", f"final {metric}", f"AUC {metric}"] + [f"final Q − {'soft ' if k.startswith('soft') else ''}MC ({k.replace('soft_', '')} of critics)" for k in bias_cols] + ["wall-clock (s)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for c in cells:
        row = [c["label"], str(len(c["seeds"])), _fmt(c["final"], digits), _fmt(c["auc"], digits)]
        row += [_fmt(c.get("final_bias", {}).get(k), 1) for k in bias_cols]
        row.append(f"{c['wall_time_s']:.0f}")
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def bias_table(cells: Sequence[Mapping[str, Any]], key: str = "bias_mean") -> str:
    """Rows: evaluation steps; columns: cells; entries: `key` (e.g. bias_mean, soft_bias_mean) mean ± std over seeds."""
    with_bias = [c for c in cells if key in c.get("bias", {})]
    if not with_bias:
        return ""
    steps = with_bias[0]["bias"]["steps"]
    lines = ["| env steps | " + " | ".join(c["label"] for c in with_bias) + " |", "|" + "---|" * (len(with_bias) + 1)]
    for j, step in enumerate(steps):
        row = [f"{step:,}"]
        for c in with_bias:
            vals = [v[j] for v in c["bias"][key]] if j < len(c["bias"]["steps"]) else []
            row.append(_fmt(mean_std(vals), 1))
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


def bias_curves(bias_history: Sequence[Mapping[str, Any]]) -> Dict[str, Any]:
    """[{"step": s, "per_seed": [stats...]}, ...] -> {"steps": [...], "<stat>": K lists} for every bias_/q_/mc stat."""
    steps = [int(b["step"]) for b in bias_history]
    out: Dict[str, Any] = {"steps": steps}
    if not bias_history:
        return out
    k = len(bias_history[0]["per_seed"])
    names = [n for n in bias_history[0]["per_seed"][0]
             if n.startswith(("bias_", "rel_bias_", "soft_", "q_", "mc_", "n_valid"))]
    for n in names:
        out[n] = [[b["per_seed"][i].get(n) for b in bias_history] for i in range(k)]
    return out


def write_results(results: Mapping[str, Any], out_dir: Path) -> None:
    """results.json (everything) and results.md (the table) in `out_dir`."""
    from tqc_jax.run.logger import atomic_write_text

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x

    atomic_write_text(out_dir / "results.json", json.dumps(clean(dict(results)), indent=1, default=str))
    md = [f"# {results['env']}: {results['metric']} over {results['num_seeds']} seeds\n",
          markdown_table(results["cells"], results["metric"])]
    for key, what in (("bias_mean", "mean Q − MC return"), ("soft_bias_mean", "mean Q − soft MC return")):
        t = bias_table(results["cells"], key)
        if t:
            md += [f"\n## {what} at each evaluation (`{key}`, mean ± std over seeds)\n", t]
    atomic_write_text(out_dir / "results.md", "\n".join(md))
