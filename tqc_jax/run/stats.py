"""Statistics over seeds: mean +- std, learning curves at shared steps, area under a curve, final values.

Plain NumPy (no JAX), used by a run's summaries (`tqc_jax.run.outputs`), the experiment tables and the campaign tools.
"""

from __future__ import annotations

import math
from typing import Any, Dict, List, Mapping, Sequence

import numpy as np


def mean_std(values: Sequence[float]) -> Dict[str, float]:
    """Mean and (population) standard deviation over seeds of the finite values; NaN when none."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], np.float64)
    if v.size == 0:
        return {"mean": float("nan"), "std": float("nan"), "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "n": int(v.size)}


def final_metrics(histories: List[List[Dict[str, float]]]) -> List[Dict[str, float]]:
    """Per seed: the eval_*/train_* metrics of the last chunk that has them."""
    out = []
    for hist in histories:
        last: Dict[str, float] = {}
        for m in hist:
            last.update({k: v for k, v in m.items() if k.startswith(("eval_", "train_"))})
        out.append(last)
    return out


def seed_curves(histories: Sequence[Sequence[Mapping[str, Any]]], key: str) -> Dict[str, list]:
    """{"steps": [...], "values": K lists}: `key` at the env steps where every seed has it (seeds run in
    lockstep, so these are all evaluation steps)."""
    per_seed = [{int(m["env_steps"]): float(m[key]) for m in h if m.get(key) is not None} for h in histories]
    steps = sorted(set.intersection(*(set(d) for d in per_seed))) if per_seed else []
    return {"steps": steps, "values": [[d[s] for s in steps] for d in per_seed]}


def auc(steps: Sequence[float], values: Sequence[float]) -> float:
    """Area under the curve by the trapezoid rule, divided by the step span: the curve's average height over
    training, in the units of the metric. One point: its value; none: NaN."""
    x = np.asarray(steps, np.float64)
    y = np.asarray(values, np.float64)
    if x.size == 0:
        return float("nan")
    if x.size == 1:
        return float(y[0])
    return float(np.sum((y[1:] + y[:-1]) * np.diff(x)) / 2.0 / (x[-1] - x[0]))


def auc_summary(curve: Mapping[str, list]) -> Dict[str, Any]:
    per_seed = [auc(curve["steps"], v) for v in curve["values"]]
    return dict(mean_std(per_seed), per_seed=per_seed)


def final_summary(curve: Mapping[str, list]) -> Dict[str, Any]:
    per_seed = [v[-1] if v else float("nan") for v in curve["values"]]
    return dict(mean_std(per_seed), per_seed=per_seed)


