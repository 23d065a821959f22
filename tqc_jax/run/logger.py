"""Run logs: `metrics.jsonl` (the source of truth), `metrics.csv`, TensorBoard, optional wandb, a summary and a plot.

Files under `run_dir`:

* ``config.json``: the run's config (written once; a config that differs from it, as every resume's does,
  its ``resumed`` record saying what changed (`tqc_jax.run.outputs.resume_record`), goes to the first free
  ``config.<n>.json`` instead of overwriting it);
* ``metrics.jsonl``: one JSON object per `log` call: ``step``, ``time`` (Unix seconds), ``run_time``
  (seconds of logging sessions so far, summed over resumes) and the metrics; non-finite values are null;
* ``metrics.csv``: the same rows, header = union of all keys in first-seen order. A row with a new key
  rewrites the file from the JSONL (atomically); other rows are appended;
* ``tb/``: TensorBoard event files (tensorboardX, else torch.utils.tensorboard);
* ``summary.json`` and ``curve.png`` from `close`.

Re-opening a run directory appends. When a resumed run logs a step at or below steps already logged,
those later rows are moved to ``metrics.discarded.jsonl`` (nothing is lost), the CSV is rebuilt, and
TensorBoard purges them (``purge_step``), so every file stays monotone in `step`. `amend` adds metrics to the
last row instead (e.g. the final evaluation of a run stopped between evaluations, at its last chunk's step).
"""

from __future__ import annotations

import csv
import json
import math
import sys
import time
from pathlib import Path
from typing import Any, Dict, Iterable, List, Mapping, Optional, Tuple

from tqc_platform.files import atomic_write_text, save_png_atomic  # noqa: F401 (also this module's interface)
from tqc_platform.errors import InputError

RESERVED = ("step", "time", "run_time")
_WANDB_ID_FILE = "wandb_run_id.txt"


class LoggerError(InputError, RuntimeError):
    """A logging sink cannot be used (missing package, unreadable log file). The message names it."""


def check_sinks(tensorboard: bool = True, wandb_project: Optional[str] = None) -> None:
    """Raises `LoggerError` unless the sinks asked for are installed: what `RunLogger` needs, checked before a
    run writes or compiles anything."""
    if tensorboard:
        _summary_writer_class()
    if wandb_project is not None:
        _import_wandb(wandb_project)


# ----------------------------------------------------------------------------------------- helpers
def _clean(v: Any, key: str) -> Optional[float]:
    """A metric as a JSON number (ints stay ints), None for None/NaN/Inf."""
    if v is None:
        return None
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, int):
        return v
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"metric {key!r} must be a number, got {v!r}") from None
    if f.is_integer() and hasattr(v, "dtype") and getattr(v.dtype, "kind", "") in "iu":
        return int(f)
    return f if math.isfinite(f) else None


def _read_jsonl(path: Path) -> Tuple[List[Dict[str, Any]], bool]:
    """(rows, torn) of a JSONL file; a torn last line (a run killed mid-write) is left out, other bad lines raise."""
    if not path.exists():
        return [], False
    rows = []
    lines = path.read_text().splitlines()
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines) - 1:
                return rows, True
            raise LoggerError(f"{path}: line {i + 1} is not valid JSON") from None
        if not isinstance(row, dict) or not isinstance(row.get("step"), int):
            raise LoggerError(f"{path}: line {i + 1} has no integer 'step'")
        rows.append(row)
    return rows, False


def columns(rows: Iterable[Mapping[str, Any]]) -> List[str]:
    cols = list(RESERVED)
    seen = set(cols)
    for r in rows:
        for k in r:
            if k not in seen:
                seen.add(k)
                cols.append(k)
    return cols


def _csv_cell(v: Any) -> str:
    return "" if v is None else repr(v) if isinstance(v, float) else str(v)


def csv_text(rows: List[Mapping[str, Any]], cols: List[str]) -> str:
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([_csv_cell(r.get(c)) for c in cols])
    return buf.getvalue()


def check_logs(run_dir) -> None:
    """Raises `LoggerError` if run_dir/metrics.jsonl (when there) has a line that is not a row (a torn last line,
    as a kill leaves it, is fine): what re-opening the run with `RunLogger` would refuse."""
    _read_jsonl(Path(run_dir) / "metrics.jsonl")


# What tensorboardX imports at its own import when installed, for features `RunLogger` never uses (torch
# tensors as values, s3:// and gs:// log dirs, Comet): `import torch` alone is seconds of a GPU machine's start
# (its CUDA libraries), google-cloud-storage 0.5 s on the CPU. Left out of tensorboardX's import (`_without`).
TENSORBOARDX_EXTRAS = ("torch", "boto3", "google.cloud.storage", "comet_ml")


class _without:
    """``with _without("torch"):`` makes ``import torch`` fail inside the block where torch is not imported yet,
    and leaves nothing behind: a later ``import torch`` imports it as usual."""

    def __init__(self, *names: str):
        self.names = names

    def __enter__(self):
        self.blocked = [n for n in self.names if n not in sys.modules]
        for n in self.blocked:
            sys.modules[n] = None  # the import system's "not importable" marker
        return self

    def __exit__(self, *exc):
        for n in self.blocked:
            if sys.modules.get(n, 0) is None:
                del sys.modules[n]
        return False


def _summary_writer_class():
    """tensorboardX's SummaryWriter (imported without `TENSORBOARDX_EXTRAS`: scalars to a local directory are
    all `RunLogger` writes), else torch's (same API); LoggerError when neither is installed."""
    try:
        with _without(*TENSORBOARDX_EXTRAS):
            from tensorboardX import SummaryWriter
    except ImportError:
        try:
            from torch.utils.tensorboard import SummaryWriter  # type: ignore[no-redef]
        except ImportError:
            raise LoggerError("tensorboard=True needs tensorboardX (pip install tensorboardX) "
                              "or torch with tensorboard; pass tensorboard=False to log without it") from None
    return SummaryWriter


def _import_wandb(project: str):
    try:
        import wandb
    except ImportError:
        raise LoggerError(f"wandb_project={project!r} was given but wandb is not installed "
                          "(pip install 'tqc-jax[wandb]')") from None
    return wandb


def _tensorboard_writer(writer_class, logdir: Path, purge_step: Optional[int]):
    # The default file name has a 1 s timestamp: a second writer in the same second would truncate the first
    # one's file. The nanosecond suffix keeps names unique and in order (TensorBoard reads them sorted).
    return writer_class(logdir=str(logdir), purge_step=purge_step, filename_suffix=f".{time.time_ns()}")


def write_config(run_dir: Path, config: Mapping[str, Any]) -> Path:
    """Writes `config` to run_dir/config.json once: an identical config is left alone, a different one (a
    resumed run with changed settings) goes to the first free config.<n>.json. Returns the file written."""
    text = json.dumps(dict(config), indent=2, sort_keys=True, default=str)
    run_dir = Path(run_dir)
    path = run_dir / "config.json"
    if not path.exists():
        atomic_write_text(path, text)
        return path
    if path.read_text() == text:
        return path
    n = 1
    while (run_dir / f"config.{n}.json").exists():
        if (run_dir / f"config.{n}.json").read_text() == text:
            return run_dir / f"config.{n}.json"
        n += 1
    atomic_write_text(run_dir / f"config.{n}.json", text)
    return run_dir / f"config.{n}.json"


# ------------------------------------------------------------------------------------------ logger
class RunLogger:
    """Appends metrics of one run to `run_dir` (see the module docstring for the files)."""

    def __init__(self, run_dir, config: Mapping[str, Any], tensorboard: bool = True,
                 wandb_project: Optional[str] = None, resume_step: Optional[int] = None):
        """`resume_step`: the step of the checkpoint a resumed run restarts from; rows logged after it
        (by the run that was interrupted) are moved to metrics.discarded.jsonl at once. Without it, they
        go when the resumed run first logs a step at or below them."""
        # Everything that can fail is checked before any file is touched.
        if resume_step is not None and (not isinstance(resume_step, int) or isinstance(resume_step, bool) or resume_step < 0):
            raise ValueError(f"resume_step must be a non-negative integer, got {resume_step!r}")
        self._tb_enabled = bool(tensorboard)
        self._tb_class = _summary_writer_class() if self._tb_enabled else None
        wandb = _import_wandb(wandb_project) if wandb_project is not None else None
        self.run_dir = Path(run_dir).expanduser().absolute()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.config = dict(config)
        self.jsonl_path = self.run_dir / "metrics.jsonl"
        self.csv_path = self.run_dir / "metrics.csv"
        self.discarded_path = self.run_dir / "metrics.discarded.jsonl"
        self._write_config()

        self._rows, torn = _read_jsonl(self.jsonl_path)
        if torn:  # a line cut by a kill: drop it from the file itself before appending
            atomic_write_text(self.jsonl_path, "".join(json.dumps(r) + "\n" for r in self._rows))
        self._cols = columns(self._rows)
        if self._rows or self.csv_path.exists():  # the CSV is derived: rebuild it in case a kill cut it short
            atomic_write_text(self.csv_path, csv_text(self._rows, self._cols))
        self._pending_purge: Optional[int] = None
        had_rows = bool(self._rows)
        if resume_step is not None:
            self._drop_from(resume_step + 1)
            self._pending_purge = resume_step + 1
        elif had_rows:
            self._pending_purge = self._rows[-1]["step"] + 1
        self._run_time0 = float(self._rows[-1].get("run_time") or 0.0) if self._rows else 0.0
        self._t0 = time.monotonic()
        self._closed = False

        self._tb = None  # opened at the first `log`, when the purge step is known
        self._wandb = self._init_wandb(wandb, wandb_project) if wandb is not None else None

    # -------------------------------------------------------------------------------------- setup
    def _write_config(self) -> None:
        write_config(self.run_dir, self.config)

    def _init_wandb(self, wandb, project: str):
        id_file = self.run_dir / _WANDB_ID_FILE
        run_id = id_file.read_text().strip() if id_file.exists() else None
        run = wandb.init(project=project, config=self.config, dir=str(self.run_dir), id=run_id, resume="allow")
        if run_id is None and getattr(run, "id", None):
            atomic_write_text(id_file, str(run.id))
        return run

    # ---------------------------------------------------------------------------------------- state
    @property
    def rows(self) -> List[Dict[str, Any]]:
        """Every row logged so far, this session and earlier ones (a copy)."""
        return [dict(r) for r in self._rows]

    @property
    def last_step(self) -> Optional[int]:
        return self._rows[-1]["step"] if self._rows else None

    def _rewrite(self, rows: List[Dict[str, Any]]) -> None:
        atomic_write_text(self.jsonl_path, "".join(json.dumps(r) + "\n" for r in rows))
        atomic_write_text(self.csv_path, csv_text(rows, columns(rows)))

    def _drop_from(self, step: int) -> None:
        """Moves rows with step >= `step` to metrics.discarded.jsonl and rewrites the logs without them."""
        keep = [r for r in self._rows if r["step"] < step]
        gone = self._rows[len(keep):]
        if not gone:
            return
        with open(self.discarded_path, "a") as f:
            for r in gone:
                f.write(json.dumps(dict(r, discarded_at=time.time())) + "\n")
        self._rows = keep
        self._rewrite(keep)
        self._cols = columns(keep)

    # ------------------------------------------------------------------------------------------ log
    def log(self, step: int, metrics: Mapping[str, Any]) -> None:
        """Appends one row. `step` is the x-axis (env steps); a step at or below earlier ones replaces them."""
        if self._closed:
            raise LoggerError(f"{self.run_dir}: log() after close()")
        if not isinstance(step, int) or isinstance(step, bool):
            if hasattr(step, "dtype") and float(step).is_integer():
                step = int(step)
            else:
                raise ValueError(f"step must be an integer, got {step!r}")
        clash = [k for k in metrics if k in RESERVED]
        if clash:
            raise ValueError(f"metric name(s) {clash} are reserved by the logger ({', '.join(RESERVED)})")
        purge = None
        if self._rows and step <= self._rows[-1]["step"]:
            self._drop_from(step)
            purge = step
        row: Dict[str, Any] = {"step": step, "time": time.time(),
                               "run_time": self._run_time0 + (time.monotonic() - self._t0)}
        row.update({str(k): _clean(v, k) for k, v in metrics.items()})

        new_cols = [k for k in row if k not in self._cols]
        self._rows.append(row)
        with open(self.jsonl_path, "a") as f:
            f.write(json.dumps(row) + "\n")
        if new_cols or not self.csv_path.exists():
            self._cols = columns(self._rows)
            atomic_write_text(self.csv_path, csv_text(self._rows, self._cols))
        else:
            with open(self.csv_path, "a", newline="") as f:
                csv.writer(f, lineterminator="\n").writerow([_csv_cell(row.get(c)) for c in self._cols])

        if self._tb_enabled:
            if self._tb is None or purge is not None:
                if self._tb is not None:
                    self._tb.close()
                # A re-opened run purges TensorBoard events past the last row it kept (or at this step).
                purge_step = purge if purge is not None else self._pending_purge
                if purge_step is None and self._tb_has_events():
                    purge_step = step
                self._tb = _tensorboard_writer(self._tb_class, self.run_dir / "tb", purge_step)
                self._pending_purge = None
            for k, v in row.items():
                if k not in ("step", "time") and v is not None:
                    self._tb.add_scalar(k, v, step)
            self._tb.flush()
        if self._wandb is not None:
            self._wandb.log({k: v for k, v in row.items() if k not in ("step", "time")}, step=step)

    def amend(self, step: int, metrics: Mapping[str, Any]) -> None:
        """Adds `metrics` to the last row when it is at `step` (its other values, time and run_time stay; the
        logs are rewritten atomically and nothing is discarded), else logs them as a new row."""
        if self._closed:
            raise LoggerError(f"{self.run_dir}: amend() after close()")
        if not self._rows or self._rows[-1]["step"] != step:
            self.log(step, metrics)
            return
        clash = [k for k in metrics if k in RESERVED]
        if clash:
            raise ValueError(f"metric name(s) {clash} are reserved by the logger ({', '.join(RESERVED)})")
        added = {str(k): _clean(v, k) for k, v in metrics.items()}
        self._rows[-1] = dict(self._rows[-1], **added)
        self._rewrite(self._rows)
        self._cols = columns(self._rows)
        step = self._rows[-1]["step"]
        if self._tb is not None:
            for k, v in added.items():
                if v is not None:
                    self._tb.add_scalar(k, v, step)
            self._tb.flush()
        if self._wandb is not None:
            self._wandb.log(added, step=step)

    def _tb_has_events(self) -> bool:
        d = self.run_dir / "tb"
        return d.is_dir() and any(p.name.startswith("events.") for p in d.iterdir())

    # ---------------------------------------------------------------------------------------- close
    def close(self, summary: Optional[Mapping[str, Any]] = None) -> None:
        """Writes summary.json (summary + the last row + the row count) and curve.png; closes the sinks."""
        if self._closed:
            return
        summary = dict(summary or {})
        out = {
            "summary": summary,
            "last": self._rows[-1] if self._rows else None,
            "rows": len(self._rows),
            "run_time": self._run_time0 + (time.monotonic() - self._t0),
        }
        atomic_write_text(self.run_dir / "summary.json", json.dumps(out, indent=2, sort_keys=True, default=str))
        env = self.config.get("env") or (self.config.get("train") or {}).get("env", "")
        plot_curve(self._rows, self.run_dir / "curve.png", title=str(env))
        if self._tb is not None:
            self._tb.close()
            self._tb = None
        if self._wandb is not None:
            for k, v in summary.items():
                try:
                    self._wandb.summary[k] = v
                except Exception:  # a summary value wandb cannot take must not lose the run's files
                    pass
            self._wandb.finish()
            self._wandb = None
        self._closed = True

    def __enter__(self) -> "RunLogger":
        return self

    def __exit__(self, *exc) -> None:
        self.close({})


# ------------------------------------------------------------------------------------------- plot
def curve_metric(rows: List[Mapping[str, Any]]) -> Optional[str]:
    """What the learning curve shows: eval success (goal envs), else eval return, else train return."""
    for key in ("eval_success", "eval_return", "train_return"):
        if any(r.get(key) is not None for r in rows):
            return key
    return None


def plot_curve(rows: List[Mapping[str, Any]], path: Path, title: str = "") -> Path:
    """Two panels, the curve metric vs env steps and vs wall-clock (run_time); written atomically."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    key = curve_metric(rows)
    fig = Figure(figsize=(10, 4), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2, sharey=True)
    pts = [r for r in rows if key is not None and r.get(key) is not None]
    for ax, x_key, label in ((axes[0], "step", "env steps"), (axes[1], "run_time", "wall-clock (s)")):
        if pts:
            ax.plot([r[x_key] for r in pts], [r[key] for r in pts], marker="o", markersize=3)
        else:
            ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].ticklabel_format(axis="x", style="sci", scilimits=(0, 4))
    axes[0].set_ylabel(key or "")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return save_png_atomic(fig, path)
