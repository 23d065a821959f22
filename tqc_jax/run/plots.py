"""Figures: learning curves (mean ± std band over seeds) and critic bias vs env steps."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from tqc_jax.run.logger import save_png_atomic


def _figure(n_panels: int = 1):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.5 * n_panels, 4.2), dpi=100)
    FigureCanvasAgg(fig)
    return fig, fig.subplots(1, n_panels, squeeze=False)[0]


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    return save_png_atomic(fig, path)


def _band(ax, steps: Sequence[float], values: Sequence[Sequence[float]], label: str, **kw):
    v = np.asarray(values, np.float64)
    if v.size == 0:
        return
    mean, std = np.nanmean(v, axis=0), np.nanstd(v, axis=0)
    (line,) = ax.plot(steps, mean, label=f"{label} (n={v.shape[0]})", **kw)
    ax.fill_between(steps, mean - std, mean + std, color=line.get_color(), alpha=0.2, linewidth=0)


def _axes(ax, ylabel: str, legend_size: int) -> None:
    """A panel against env steps: its labels, grid and legend."""
    ax.set_xlabel("env steps")
    ax.set_ylabel(ylabel)
    ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 4))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=legend_size)


def plot_learning_curves(curves: Mapping[str, Mapping[str, list]], path: Path, ylabel: str, title: str = "") -> Path:
    """`curves`: label -> {"steps", "values" (K lists)}; one line per label, mean ± std over seeds."""
    fig, (ax,) = _figure()
    for label, c in curves.items():
        _band(ax, c["steps"], c["values"], label)
    _axes(ax, f"{ylabel} (mean ± std over seeds)", legend_size=8)
    if title:
        ax.set_title(title)
    return _save(fig, path)


def plot_bias(biases: Mapping[str, Mapping[str, list]], path: Path, title: str = "") -> Path:
    """`biases`: label -> `table.bias_curves` output. Left: mean(Q - MC return); right: mean(Q - soft MC
    return) (agents with a temperature only). Critics with a min (SAC) get a dashed second line for it."""
    fig, axes = _figure(2)
    for idx, (label, b) in enumerate(biases.items()):
        for name, style in (("mean", "-"), ("min", "--")):
            lab = f"{label} [{name} of critics]" if "bias_min" in b else label
            for ax, key in ((axes[0], f"bias_{name}"), (axes[1], f"soft_bias_{name}")):
                if key in b:
                    _band(ax, b["steps"], b[key], lab, linestyle=style, color=f"C{idx}")
    for ax, yl in zip(axes, ("Q − MC return", "Q − soft MC return (entropy bonus included)")):
        ax.axhline(0.0, color="k", linewidth=0.8)
        _axes(ax, yl, legend_size=7)
    if title:
        fig.suptitle(title)
    return _save(fig, path)
