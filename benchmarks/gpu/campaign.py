"""A results campaign: as many training results as fit in one time-limited call, several runs sharing one card.

    python benchmarks/gpu/campaign.py run --budget-s 540 --out $OUT FetchPush:3 FetchPickAndPlace:3 \\
        "PointMaze_Medium:3:--total-steps 20000000"
    python benchmarks/gpu/campaign.py collect --from DIR --docs docs/results/campaign [--original-episodes 1000]
    python benchmarks/gpu/campaign.py curves --docs DIR FetchPush=path/to/metrics.jsonl ...

`run` starts every task ``ENV:K[:EXTRA ARGS]`` at once as its own `scripts/train.py --env ENV --num-seeds K`
process (K vmapped seeds; K = 1 is an ordinary run with checkpoints), each with an equal share of the GPU
memory (``XLA_PYTHON_CLIENT_MEM_FRACTION``), and gives each a ``--max-minutes`` that ends it, with its final
evaluation, summary and exported policies, inside ``--budget-s`` seconds from the campaign's start. A task
still running at the deadline gets SIGINT (the CLI finishes the chunk, saves and exports), then SIGKILL.
Every task's command line is parsed as `scripts/train.py` would parse it (env name, flags, values) before any
task starts or any file is written: a bad one is one line on stderr and exit status 2.

Everything worth keeping is under ``--out`` in at most 8 files (the device call's limit): one live log per task
(``<ENV>.log``, written while it runs, so it survives a call that is cut off), ``campaign.json`` (the plan,
launch times, and per task and seed the env steps and wall-clock to the threshold and at the end),
``campaign.log`` and ``runs.tgz`` (every run dir without replay buffers; with ``--keep-checkpoints`` each
run's newest checkpoint too; split into ``runs.tgz.partNN`` pieces of at most 15 MiB when larger). Where the
checkpoints would need more parts than the output limit leaves, the archive is made without them (logged, and
``checkpoints_dropped`` in campaign.json) rather than losing the runs.

To continue tasks in a later call: run them with ``--keep-checkpoints``, copy the call's ``runs.tgz*`` as they
came back into a git-ignored folder (``.carry/``), carry it, and pass ``--resume-from .carry`` with the same
task specs: a task whose run dir is in that archive is unpacked into ``--runs-dir`` and resumed there
(``train.py --resume``: its metrics continue, the replay buffer starts empty, since checkpoints never hold it);
the other tasks start fresh. ``--total-steps N`` in a task's extra args raises a resumed run's step budget.
`carry --from DIR --to .carry` does the copying: it keeps of each run dir only what a resume needs (its newest
checkpoint, configs and metrics) and says whether the call's working tree with .whl and .carry stays within the
64 MiB that a call may send.

`curves NAME=METRICS.jsonl ... --docs DIR` does the figures and the table for runs of which only the metrics files
were kept: per file the run's own two-panel curve (``tqc_jax.run.logger.plot_curve``, as ``curve.png`` of a run dir)
as ``DIR/NAME.png``, every run in ``curves.png`` (the figure of `collect`, against the run's wall-clock
``wall_time``: from the run's start, compilation included), and ``curves.md``/``curves.json``.

`collect` unpacks (or reads) such an output folder (the run dirs go to ``DOCS/_runs/``, git-ignored) and writes
the per-task, per-seed table (``campaign.md``, ``campaign.json``), per task the run's own figure as
``<name>.png``, one figure with every task (``campaign.png``: success vs env steps and vs wall-clock), optionally
evaluates each task's best seed in the original Gymnasium-Robotics env (``--original-episodes``) and copies that
seed's exported policy to ``POLICIES/<task name>/`` (``--policies policies``; the name is the env for a
Fetch or PointMaze task).

Thresholds per env (success rate of the deterministic policy) are the targets of docs/RESULTS.md.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import re
import shlex
import shutil
import signal
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))  # the checkout's packages, where it is not installed
from tqc_jax.config.presets import SUCCESS_THRESHOLDS as THRESHOLDS  # noqa: E402
MAX_OUT_FILES = 8
MAX_OUT_BYTES = 64 * 1024 * 1024  # the device call's limit on the files back, together
PART_BYTES = 15 * 1024 * 1024


class CampaignError(Exception):
    """Bad input: one line, exit status 2."""


@dataclass
class Task:
    env: str
    num_seeds: int
    extra: List[str] = field(default_factory=list)

    @classmethod
    def parse(cls, spec: str) -> "Task":
        prefix = "playground:" if spec.startswith("playground:") else ""  # a MuJoCo Playground env keeps its prefix
        parts = spec[len(prefix):].split(":", 2)
        env = parts[0].strip()
        if not env:
            raise CampaignError(f"task {spec!r}: no env name (expected ENV:K[:EXTRA ARGS])")
        k = 1
        if len(parts) > 1 and parts[1].strip():
            try:
                k = int(parts[1])
            except ValueError:
                raise CampaignError(f"task {spec!r}: the seed count {parts[1]!r} is not an integer") from None
            if k < 1:
                raise CampaignError(f"task {spec!r}: the seed count must be positive, got {k}")
        try:
            extra = shlex.split(parts[2]) if len(parts) > 2 else []
        except ValueError as e:  # e.g. "No closing quotation"
            raise CampaignError(f"task {spec!r}: cannot split its extra args ({e})") from None
        for flag in ("--env", "--num-seeds", "--run-dir", "--max-minutes", "--resume"):
            if any(a == flag or a.startswith(flag + "=") for a in extra):
                hint = " (continue a run with --resume-from)" if flag == "--resume" else ""
                raise CampaignError(f"task {spec!r}: {flag} is set by the campaign; leave it out of the extra "
                                    f"args{hint}")
        return cls(prefix + env, k, extra)

    @property
    def algo(self) -> Optional[str]:
        for i, a in enumerate(self.extra):
            if a == "--algo" and i + 1 < len(self.extra):
                return self.extra[i + 1]
            if a.startswith("--algo="):
                return a.split("=", 1)[1]
        return None


def threshold(env: str) -> Optional[float]:
    return THRESHOLDS.get(env[: -len("Dense")] if env.endswith("Dense") else env)


# ---------------------------------------------------------------------------------------------------- run
def _names(tasks: List[Task]) -> List[str]:
    """File-safe task names: the env (":" as "_"), "-ALGO" where --algo is given, "-2", "-3" for repeats."""
    seen: Dict[str, int] = {}
    out = []
    for t in tasks:
        base = t.env.replace(":", "_") + (f"-{t.algo}" if t.algo else "")
        seen[base] = seen.get(base, 0) + 1
        out.append(base if seen[base] == 1 else f"{base}-{seen[base]}")
    return out


def command(task: Task, run_dir: Path, max_minutes: float, seed: int, resume: bool = False) -> List[str]:
    cmd = [sys.executable, str(ROOT / "scripts" / "train.py"), "--env", task.env, "--seed", str(seed),
           "--max-minutes", f"{max_minutes:.3f}", "--log.no-progress-bar", "--checkpoint.no-save-buffer"]
    cmd += ["--resume", str(run_dir)] if resume else ["--run-dir", str(run_dir)]
    if task.num_seeds > 1:
        cmd += ["--num-seeds", str(task.num_seeds)]
    return cmd + task.extra


def check_tasks(tasks: List[Task], names: List[str], runs: Path, seed: int) -> None:
    """Each task's command line as `scripts/train.py` would parse it (env name, flags, values; no training),
    so that a bad task is named before any is started or any file written."""
    from tqc_jax.cli.main import parse_train_args
    from tqc_platform.errors import InputError

    for task, name in zip(tasks, names):
        argv = command(task, runs / name, 1.0, seed)[2:]  # without the interpreter and the script
        # --devices is left to the task: checking it here would start this process's JAX backend (and take its
        # share of the GPU memory) before the tasks start theirs.
        argv = [a for i, a in enumerate(argv) if not (a == "--devices" or a.startswith("--devices=")
                                                      or (i > 0 and argv[i - 1] == "--devices"))]
        try:
            parse_train_args(argv)
        except InputError as e:
            raise CampaignError(f"task {name}: {e}") from None


def has_checkpoint(run_dir: Path) -> bool:
    ckpts = run_dir / "checkpoints"
    return ckpts.is_dir() and any(p.is_dir() and p.name.isdigit() for p in ckpts.iterdir())


def unpack_for_resume(src: Path, runs: Path, names: List[str]) -> List[str]:
    """Unpacks `src`'s runs.tgz(.partNN) (a previous call's, as it came back) into `runs`; returns the task names
    to resume. Every run dir in the archive must be one of `names` and hold a checkpoint."""
    tmp = Path(tempfile.mkdtemp(prefix="campaign_resume_"))
    try:
        unpacked = unpack(src, tmp)
        found = sorted(p.name for p in unpacked.iterdir() if p.is_dir())
        stray = [n for n in found if n not in names]
        if stray:
            raise CampaignError(f"--resume-from {src}: run dirs {stray} match no task ({names}); pass their specs too")
        empty = [n for n in found if not has_checkpoint(unpacked / n)]
        if empty:
            raise CampaignError(f"--resume-from {src}: {empty} hold no checkpoint (was that call run with "
                                "--keep-checkpoints?)")
        if found:
            runs.mkdir(parents=True, exist_ok=True)
        for n in found:
            shutil.move(str(unpacked / n), str(runs / n))
        return found
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def run(args) -> int:
    t0 = time.time()
    tasks = [Task.parse(s) for s in args.tasks]
    if not tasks:
        raise CampaignError("no tasks given (expected ENV:K[:EXTRA ARGS] ...)")
    names = _names(tasks)
    n_logs = len(tasks)
    if n_logs + 3 > MAX_OUT_FILES - 1:  # logs + campaign.json + campaign.log + at least one archive part
        raise CampaignError(f"{len(tasks)} tasks: at most {MAX_OUT_FILES - 4} fit the {MAX_OUT_FILES}-file output limit")
    out = Path(args.out)
    runs = Path(args.runs_dir)
    for flag, d in (("--out", out), ("--runs-dir", runs)):
        if d.exists() and not d.is_dir():
            raise CampaignError(f"{flag} {d} is a file, not a directory")
    for name in names:
        if (runs / name).exists() and any((runs / name).iterdir()):
            raise CampaignError(f"--runs-dir {runs}: {runs / name} already exists; choose another --runs-dir")
    train_s = args.budget_s - args.startup_s - args.finish_s - (time.time() - t0)
    if train_s < 30:
        raise CampaignError(f"--budget-s {args.budget_s}: leaves {train_s:.0f} s of training after the startup "
                            f"({args.startup_s} s) and finish ({args.finish_s} s) margins; raise it")
    check_tasks(tasks, names, runs, args.seed)
    # A bad --resume-from archive is named before anything is written; a good one lands in the runs dir.
    resumed = unpack_for_resume(Path(args.resume_from), runs, names) if args.resume_from else []
    try:
        out.mkdir(parents=True, exist_ok=True)
        runs.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CampaignError(f"cannot create {e.filename}: {e.strerror}") from None
    log_path = out / "campaign.log"
    log_file = open(log_path, "a")

    def log(msg: str) -> None:
        line = f"[campaign {time.time() - t0:6.0f} s] {msg}"
        print(line, flush=True)
        log_file.write(line + "\n")
        log_file.flush()

    deadline = t0 + args.budget_s
    train_s = args.budget_s - args.startup_s - args.finish_s - (time.time() - t0)
    max_minutes = train_s / 60
    frac = args.mem_total / len(tasks)
    plan = {"started_at": t0, "budget_s": args.budget_s, "max_minutes": max_minutes, "mem_fraction": frac,
            "tasks": []}
    procs = []
    for task, name in zip(tasks, names):
        cmd = command(task, runs / name, max_minutes, args.seed, resume=name in resumed)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", f"{frac:.3f}")
        if args.dry_run:
            log(f"{name}: would run: {shlex.join(cmd)}")
            continue
        f = open(out / f"{name}.log", "w")
        launched = time.time()
        p = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=env, cwd=ROOT, start_new_session=True)
        procs.append((name, task, p, f))
        plan["tasks"].append({"name": name, "env": task.env, "num_seeds": task.num_seeds, "extra": task.extra,
                              "command": cmd, "launched_at": launched, "run_dir": str(runs / name),
                              "resumed": name in resumed, "threshold": threshold(task.env)})
        log(f"{name}: started pid {p.pid}: {shlex.join(cmd)}")
    if args.dry_run:
        return 0
    _write_json(out / "campaign.json", plan)

    interrupted = False
    killed: Dict[str, float] = {}
    while any(p.poll() is None for _, _, p, _ in procs):
        now = time.time()
        for name, _, p, _ in procs:
            if p.poll() is not None:
                continue
            if now > deadline - args.finish_s / 2 and name not in killed:
                log(f"{name}: still running at the deadline: SIGINT (finish the chunk, save, export)")
                os.killpg(p.pid, signal.SIGINT)
                killed[name] = now
            elif name in killed and now > killed[name] + args.finish_s / 2 - 5:
                log(f"{name}: did not stop after SIGINT: SIGKILL")
                os.killpg(p.pid, signal.SIGKILL)
                interrupted = True
        time.sleep(2)
    for name, _, p, f in procs:
        f.close()
        log(f"{name}: exit status {p.returncode}")
    for entry, (_, _, p, _) in zip(plan["tasks"], procs):
        entry["returncode"] = p.returncode
        entry["finished_at"] = time.time()
    plan["results"] = collect_results(plan)
    plan["interrupted"] = interrupted
    _write_json(out / "campaign.json", plan)
    log("\n" + markdown(plan))
    max_parts = MAX_OUT_FILES - n_logs - 2 - int(os.path.exists(out / "gpu.txt"))
    # What the other files may still grow to (the log's last lines, campaign.json) is kept free: 1 MiB.
    max_bytes = MAX_OUT_BYTES - sum(f.stat().st_size for f in out.iterdir() if f.is_file()) - 2**20
    try:
        parts = archive(runs, out, keep_checkpoints=args.keep_checkpoints, max_parts=max_parts, max_bytes=max_bytes)
    except CampaignError as e:  # too big with the checkpoints: keep the runs, lose only the way to continue
        log(f"WARNING: {e}; archiving without the checkpoints instead (these tasks cannot be continued)")
        plan["checkpoints_dropped"] = True
        _write_json(out / "campaign.json", plan)
        parts = archive(runs, out, keep_checkpoints=False, max_parts=max_parts, max_bytes=max_bytes)
    log(f"archived {runs} into {', '.join(p.name for p in parts)} ({sum(p.stat().st_size for p in parts) / 2**20:.1f} MiB)")
    log_file.close()
    return 0


def _write_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=str))
    os.replace(tmp, path)


def finished(run_dir: Path) -> bool:
    """Whether a run dir's summary says it trained to its config's total_steps (a finished run needs no checkpoint)."""
    summary = _read_json(run_dir / "summary.json") or {}
    summary = summary.get("summary", summary)
    total = ((_read_json(run_dir / "config.json") or {}).get("train") or {}).get("loop", {}).get("total_steps")
    return total is not None and int(summary.get("env_steps") or 0) >= int(total)


def archive(runs: Path, out: Path, keep_checkpoints: bool, max_parts: int, max_bytes: float = math.inf,
            name: str = "runs", drop_finished: bool = False) -> List[Path]:
    """`runs` as one gzipped tar `name`.tgz holding `name`/... (replay buffers never; checkpoints only if asked, and
    then only each run's newest, the one a resume restores; none of a finished run with `drop_finished`), split into
    <= 15 MiB parts `name`.tgz.partNN. More than `max_parts` parts or `max_bytes` in all raise CampaignError,
    writing nothing."""
    newest = {}
    for ckpts in runs.rglob("checkpoints"):
        steps = [int(p.name) for p in ckpts.iterdir() if p.is_dir() and p.name.isdigit()]
        if steps and not (drop_finished and finished(ckpts.parent)):
            newest[ckpts.relative_to(runs).parts] = str(max(steps))
    buf = io.BytesIO()

    def keep(info: tarfile.TarInfo):
        parts = Path(info.name).parts[1:]  # below the archive's top folder
        if "checkpoints" not in parts:
            return info
        if not keep_checkpoints:
            return None
        i = parts.index("checkpoints")
        below = parts[i + 1:]
        return info if not below or below[0] == newest.get(parts[:i + 1]) else None

    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        tar.add(runs, arcname=name, filter=keep)
    data = buf.getvalue()
    if len(data) > max_bytes:
        raise CampaignError(f"the run archive is {len(data) / 2**20:.0f} MiB, more than the {max_bytes / 2**20:.0f} MiB "
                            "left of the output limit; drop --keep-checkpoints or run fewer tasks")
    if len(data) <= PART_BYTES:
        (out / f"{name}.tgz").write_bytes(data)
        return [out / f"{name}.tgz"]
    n = math.ceil(len(data) / PART_BYTES)
    if n > max_parts:
        raise CampaignError(f"the run archive is {len(data) / 2**20:.0f} MiB: {n} parts of 15 MiB, more than the "
                            f"{max_parts} files left of the output limit; drop --keep-checkpoints or run fewer tasks")
    paths = []
    for i in range(n):
        p = out / f"{name}.tgz.part{i:02d}"
        p.write_bytes(data[i * PART_BYTES:(i + 1) * PART_BYTES])
        paths.append(p)
    return paths


def unpack(src: Path, dest: Path) -> Path:
    """Joins runs.tgz(.partNN) of `src` and extracts it under `dest`; returns dest/runs."""
    parts = sorted(src.glob("runs.tgz.part*")) or [src / "runs.tgz"]
    if not parts[0].exists():
        raise CampaignError(f"{src}: no runs.tgz or runs.tgz.partNN there")
    data = b"".join(p.read_bytes() for p in parts)
    dest.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(data), mode="r:gz") as tar:
        tar.extractall(dest, filter="data")
    return dest / "runs"


# ------------------------------------------------------------------------------------------------ results
def _rows(path: Path) -> List[dict]:
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            pass  # a torn last line of a killed run
    return rows


def seed_dirs(run_dir: Path) -> List[Path]:
    """The per-seed run directories of a run: seed_<s>/ of a K-seed run, or the run dir itself."""
    seeds = sorted((p for p in run_dir.glob("seed_*") if p.is_dir()), key=lambda p: int(p.name.split("_")[1]))
    return seeds or [run_dir]


def seed_result(rows: List[dict], metric: str, thr: Optional[float], launched_at: Optional[float]) -> dict:
    """Per seed: the first evaluation at or above the threshold (env steps, wall-clock since the run's start and
    since its process launch), the final and best evaluation, the first-chunk and steady-chunk timings (the
    compile times come from the run's own summary, see `collect_results`). Of a resumed run, the "since launch"
    figures are of this call's rows only (earlier calls' rows were logged before `launched_at`: None there)."""

    def since(r):
        return r["time"] - launched_at if launched_at is not None and r["time"] >= launched_at else None

    evals = [r for r in rows if r.get(metric) is not None]
    res: dict = {"env_steps": rows[-1]["step"] if rows else 0, "evaluations": len(evals)}
    timed = [r for r in rows if r.get("wall_time") is not None]  # chunk rows (an extra final eval row has none)
    if timed:
        rows = timed
        res["wall_time_s"] = rows[-1].get("wall_time")
        res["first_chunk_s"] = rows[0].get("wall_time")
        if launched_at is not None:
            this_call = [r for r in rows if since(r) is not None]
            res["first_chunk_since_launch_s"] = since(this_call[0]) if this_call else None
            res["end_since_launch_s"] = since(rows[-1])
        plain = [b.get("wall_time", 0) - a.get("wall_time", 0) for a, b in zip(rows, rows[1:])
                 if b.get(metric) is None and a.get("wall_time") is not None]
        if plain:
            res["steady_chunk_s"] = statistics.median(plain)
            steps = [b["step"] - a["step"] for a, b in zip(rows, rows[1:])]
            res["steady_env_steps_per_s"] = statistics.median(steps) / max(res["steady_chunk_s"], 1e-9)
    if evals:
        res["final"] = evals[-1][metric]
        res["best"] = max(r[metric] for r in evals)
        res["curve"] = {"steps": [r["step"] for r in evals], "values": [r[metric] for r in evals],
                        "wall_time": [r.get("wall_time") for r in evals],
                        "run_time": [r.get("run_time") for r in evals],
                        "since_launch": [since(r) for r in evals]}
        if thr is not None:
            hit = next((r for r in evals if r[metric] >= thr), None)
            res["reached"] = hit is not None
            if hit is not None:
                res["steps_to_threshold"] = hit["step"]
                res["wall_time_to_threshold_s"] = hit.get("wall_time")
                res["since_launch_to_threshold_s"] = since(hit)
    return res


def _mean_std(values) -> Optional[dict]:
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return None
    return {"mean": statistics.fmean(v), "std": statistics.pstdev(v) if len(v) > 1 else 0.0, "n": len(v)}


def collect_results(plan: dict) -> List[dict]:
    """Per task of `plan` (run dirs as recorded there): per-seed results and their mean and std."""
    out = []
    for t in plan["tasks"]:
        run_dir = Path(t["run_dir"])
        cfg = _read_json(run_dir / "config.json") or {}
        goal = any("eval_success" in r for r in _rows(seed_dirs(run_dir)[0] / "metrics.jsonl"))
        metric = "eval_success" if goal else "eval_return"
        thr = t.get("threshold") if goal else None
        seeds = []
        for d in seed_dirs(run_dir):
            r = seed_result(_rows(d / "metrics.jsonl"), metric, thr, t.get("launched_at"))
            r["seed"] = (_read_json(d / "config.json") or {}).get("train", {}).get("loop", {}).get("seed")
            summary = _read_json(d / "summary.json") or {}
            summary = summary.get("summary", summary)
            compiled = summary.get("compile_s") or {}
            if "chunk" in compiled:  # measured by the run (runs of older code also compiled a separate evaluation)
                r["compile_chunk_s"] = compiled["chunk"]
                r["compile_evaluate_s"] = compiled.get("evaluate")
            r["policy"] = str(d / "policy") if (d / "policy").is_dir() else None
            seeds.append(r)
        entry = {"name": t["name"], "env": t["env"], "metric": metric, "threshold": thr, "seeds": seeds,
                 "returncode": t.get("returncode"), "device": cfg.get("device"), "versions": cfg.get("versions")}
        for key in ("final", "best", "env_steps", "steps_to_threshold", "since_launch_to_threshold_s",
                    "wall_time_to_threshold_s", "compile_chunk_s", "compile_evaluate_s",
                    "first_chunk_since_launch_s",
                    "steady_env_steps_per_s", "end_since_launch_s"):
            entry[key] = _mean_std(s.get(key) for s in seeds)
        entry["reached"] = sum(bool(s.get("reached")) for s in seeds)
        finals = [(s.get("final") if s.get("final") is not None else -math.inf, i) for i, s in enumerate(seeds)]
        entry["best_seed_index"] = max(finals)[1] if finals else None
        out.append(entry)
    return out


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def _fmt(ms: Optional[dict], digits: int = 3, scale: float = 1.0, unit: str = "") -> str:
    if ms is None:
        return "-"
    if ms["n"] == 1:
        return f"{ms['mean'] * scale:.{digits}f}{unit}"
    return f"{ms['mean'] * scale:.{digits}f} ± {ms['std'] * scale:.{digits}f}{unit} (n={ms['n']})"


def markdown(plan: dict) -> str:
    lines = ["| task | seeds | threshold | reached | env steps to threshold | wall-clock to threshold (since launch) "
             "| final | env steps at end | compile: chunk / evaluation | first chunk done (since launch) "
             "| steady env steps/s per seed |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in plan.get("results", []):
        lines.append(
            f"| {r['name']} | {len(r['seeds'])} | {r['threshold'] if r['threshold'] is not None else '-'} | "
            f"{r['reached']}/{len(r['seeds'])} | {_fmt(r['steps_to_threshold'], 2, 1e-6, 'M')} | "
            f"{_fmt(r['since_launch_to_threshold_s'], 0, unit=' s')} | {_fmt(r['final'])} | "
            f"{_fmt(r['env_steps'], 2, 1e-6, 'M')} | {_fmt(r['compile_chunk_s'], 0, unit=' s')} / "
            f"{_fmt(r['compile_evaluate_s'], 0, unit=' s')} | {_fmt(r['first_chunk_since_launch_s'], 0, unit=' s')} | "
            f"{_fmt(r['steady_env_steps_per_s'], 0)} |")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------ collect
def plot(results: List[dict], path: Path, time_key: str = "since_launch",
         time_label: str = "wall-clock since launch (s), compilation included") -> Path:
    """Every task's evaluation curves (one line per seed, the threshold dotted): vs env steps and vs the curve's
    `time_key` ("since_launch": since the process was launched; "clock": the run's own wall-clock, `run_clock`)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from tqc_jax.run.logger import save_png_atomic

    fig = Figure(figsize=(13, 4.5), dpi=100)
    FigureCanvasAgg(fig)
    ax_steps, ax_time = fig.subplots(1, 2)
    for i, r in enumerate(results):
        curves = [s["curve"] for s in r["seeds"] if s.get("curve")]
        if not curves:
            continue
        color = f"C{i}"
        for j, c in enumerate(curves):
            lab = f"{r['name']} ({len(curves)} seed{'s' if len(curves) > 1 else ''})" if j == 0 else None
            ax_steps.plot(c["steps"], c["values"], color=color, alpha=0.8, label=lab)
            t = [x for x in c.get(time_key, []) if x is not None]
            if len(t) == len(c["values"]):
                ax_time.plot(t, c["values"], color=color, alpha=0.8, label=lab)
        if r.get("threshold") is not None:
            for ax in (ax_steps, ax_time):
                ax.axhline(r["threshold"], color=color, linestyle=":", linewidth=0.8)
    ax_steps.set_xlabel("env steps (per seed)")
    ax_time.set_xlabel(time_label)
    for ax in (ax_steps, ax_time):
        ax.set_xlim(left=0)
        ax.set_ylabel(results[0]["metric"] if results else "")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    ax_steps.ticklabel_format(axis="x", style="sci", scilimits=(0, 4))
    fig.tight_layout()
    return save_png_atomic(fig, Path(path))


def original_env_eval(policy_dir: str, episodes: int, seed: int) -> Optional[dict]:
    """The exported policy's `evaluate_gym` result in the original env of the env it was trained on; None, with
    one line on stderr, where it cannot be evaluated there (a damaged export, an env without an original)."""
    from tqc_jax.analysis.evaluation import env_name_for, evaluate_gym
    from tqc_jax.run.policy import load_policy
    from tqc_platform.errors import InputError

    try:
        policy = load_policy(policy_dir)
        return evaluate_gym(policy, env_name_for(policy.config.get("env"), "gym"), episodes, seed)
    except InputError as e:
        print(f"original-env evaluation of {policy_dir} failed: {e}", file=sys.stderr)
        return None


def collect(args) -> int:
    from tqc_jax.run.policy import copy_export

    src = Path(getattr(args, "from"))
    plan = _read_json(src / "campaign.json")
    if plan is None:
        raise CampaignError(f"--from {src}: no readable campaign.json there")
    dest = Path(args.docs)
    if not args.no_unpack:
        # The run dirs were <runs-dir>/<name> on the device: map them onto the unpacked runs/.
        runs = unpack(src, dest / "_runs")
        for t in plan["tasks"]:
            t["run_dir"] = str(runs / Path(t["run_dir"]).name)
    plan["results"] = collect_results(plan)
    for r in plan["results"]:
        i = r["best_seed_index"]
        pol = r["seeds"][i]["policy"] if i is not None else None
        if args.original_episodes and pol:
            res = original_env_eval(pol, args.original_episodes, args.original_seed)
            if res is not None:
                r["original_env"] = res
                mjx = r["seeds"][i].get("final")
                if mjx and "success_rate" in res:
                    r["original_over_mjx"] = res["success_rate"] / mjx
    for t, r in zip(plan["tasks"], plan["results"]):
        # The run's own figure (curves.png: mean +- std over K seeds; curve.png of a one-seed run) as <name>.png.
        figs = [Path(t["run_dir"]) / f for f in ("curves.png", "curve.png")]
        fig = next((f for f in figs if f.is_file()), None)
        if fig is not None:
            shutil.copyfile(fig, dest / f"{r['name']}.png")
        i = r["best_seed_index"]
        pol = r["seeds"][i]["policy"] if i is not None else None
        if args.policies and pol:
            target = Path(args.policies) / r["name"]
            copy_export(pol, target)  # whole or absent to a reader of target (rmtree + copytree was neither)
            r["policy_copied_to"] = str(target)
            print(f"{r['name']}: seed {r['seeds'][i].get('seed')}'s policy copied to {target} (write its "
                  f"provenance.json, then python scripts/make_tables.py)")
    _write_json(dest / "campaign.json", plan)
    plot(plan["results"], dest / "campaign.png")
    md = markdown(plan)
    orig = [r for r in plan["results"] if "success_rate" in r.get("original_env", {})]
    if orig:
        md += ("\n\n| task | best seed | MJX success (final eval) | original env success (episodes) | original / MJX |\n"
               "|---|---|---|---|---|\n")
        for r in orig:
            s = r["seeds"][r["best_seed_index"]]
            o = r["original_env"]
            md += (f"| {r['name']} | {s.get('seed')} | {s.get('final', float('nan')):.3f} | "
                   f"{o['success_rate']:.3f} ± {o['success_stderr']:.3f} ({o['episodes']}) | "
                   f"{r.get('original_over_mjx', float('nan')):.3f} |\n")
    (dest / "campaign.md").write_text(md + "\n")
    print(md)
    return 0


def pack(args) -> int:
    """A folder of run dirs (e.g. a grid's) into $OUT like `run` archives its runs, within the output limits."""
    src, out = Path(args.dir), Path(args.out)
    if not src.is_dir():
        raise CampaignError(f"{src}: not a folder")
    out.mkdir(parents=True, exist_ok=True)
    present = [f for f in out.iterdir() if f.is_file()]
    max_parts = MAX_OUT_FILES - len(present)
    max_bytes = MAX_OUT_BYTES - sum(f.stat().st_size for f in present) - 2**20
    kw = dict(max_parts=max_parts, max_bytes=max_bytes, name=args.name, drop_finished=True)
    try:
        parts = archive(src, out, keep_checkpoints=args.keep_checkpoints, **kw)
    except CampaignError as e:
        print(f"WARNING: {e}; archiving without the checkpoints instead (the unfinished runs cannot be continued)")
        parts = archive(src, out, keep_checkpoints=False, **kw)
    size = sum(p.stat().st_size for p in parts) / 2**20
    print(f"archived {src} into {', '.join(p.name for p in parts)} ({size:.1f} MiB)")
    return 0


# -------------------------------------------------------------------------------------------------- carry
CARRY_DROP = ("policy", "tb", "curve.png", "curves.png")  # rewritten by the resumed run; not needed to resume it
TRAVEL_LIMIT = 64 * 1024 * 1024  # what a device call may send: tracked + untracked-not-ignored files + carried paths


def travel_bytes(extra: List[Path]) -> int:
    """Bytes a device call would send from ROOT: git's tracked and untracked-not-ignored files plus `extra` paths."""
    listed = subprocess.run(["git", "ls-files", "-z", "-c", "-o", "--exclude-standard"], cwd=ROOT,
                            capture_output=True, check=True).stdout.decode().split("\0")
    extra = [Path(e).resolve() for e in extra]
    total = sum((ROOT / f).stat().st_size for f in listed
                if f and (ROOT / f).is_file() and not any((ROOT / f).resolve().is_relative_to(e) for e in extra))
    for e in extra:
        e = Path(e)
        files = [e] if e.is_file() else [f for f in e.rglob("*") if f.is_file()]
        total += sum(f.stat().st_size for f in files)
    return total


def carry(args) -> int:
    """A previous call's runs.tgz(.partNN) -> DEST/runs.tgz holding what `run --resume-from DEST` needs: each run
    dir with a checkpoint, its newest checkpoint, configs and metrics (no policy, TensorBoard files or figures)."""
    src, dest = Path(getattr(args, "from")), Path(args.to)
    if dest.exists() and any(p.name != "runs.tgz" for p in dest.iterdir()):
        raise CampaignError(f"--to {dest}: holds files other than runs.tgz; give an empty or new folder")
    tmp = Path(tempfile.mkdtemp(prefix="campaign_carry_"))
    try:
        runs = unpack(src, tmp)
        unknown = sorted(set(args.only or []) - {p.name for p in runs.iterdir() if p.is_dir()})
        if unknown:
            raise CampaignError(f"--only {' '.join(unknown)}: no such run dir in {src}")
        kept = [p.name for p in sorted(runs.iterdir())
                if p.is_dir() and has_checkpoint(p) and (not args.only or p.name in args.only)]
        left = [p.name for p in sorted(runs.iterdir()) if p.is_dir() and p.name not in kept]  # no checkpoint / --only
        if not kept:
            raise CampaignError(f"--from {src}: no run dir there holds a checkpoint (was the call run with "
                                "--keep-checkpoints?)")
        for name in left:
            shutil.rmtree(runs / name)
        for name in kept:
            for d in [runs / name] + sorted((runs / name).glob("seed_*")):
                for item in CARRY_DROP:
                    target = d / item
                    if target.is_dir():
                        shutil.rmtree(target)
                    elif target.exists():
                        target.unlink()
        dest.mkdir(parents=True, exist_ok=True)
        tmp_tgz = dest / ".runs.tgz.tmp"
        with tarfile.open(tmp_tgz, "w:gz") as tar:
            tar.add(runs, arcname="runs")
        os.replace(tmp_tgz, dest / "runs.tgz")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    size = (dest / "runs.tgz").stat().st_size
    print(f"{dest / 'runs.tgz'}: {size / 2**20:.1f} MiB, run dirs to resume: {', '.join(kept)}"
          + (f" (left out: {', '.join(left)})" if left else ""))
    try:
        wheels = [ROOT / w for w in args.wheels]
        total = travel_bytes([dest.resolve()] + [w for w in wheels if w.exists()])
        what = " and ".join([str(dest)] + [str(w) for w in args.wheels if (ROOT / w).exists()])
        line = f"a call carrying {what} sends {total / 2**20:.1f} MiB with the working tree"
        if total > TRAVEL_LIMIT:
            print(f"error: {line}: over the {TRAVEL_LIMIT / 2**20:.0f} MiB a call may send", file=sys.stderr)
            return 2
        print(f"{line}: within the {TRAVEL_LIMIT / 2**20:.0f} MiB limit")
    except (OSError, subprocess.CalledProcessError):
        print("(not a git checkout here: the size that travels was not checked)")
    return 0


# ------------------------------------------------------------------------------------------------- curves
def name_threshold(name: str) -> Optional[float]:
    """The threshold of the longest env name that `name` starts with ("FetchPush (H200)": FetchPush's)."""
    keys = [k for k in THRESHOLDS if name.startswith(k)]
    return THRESHOLDS[max(keys, key=len)] if keys else None


def run_clock(rows: List[dict]) -> List[Optional[float]]:
    """Per row, the run's wall-clock `wall_time` (from the run's start, compilation included); a row without it (the
    final evaluation after a stop) gets its `run_time` plus the last timed row's wall_time - run_time (the two differ
    by what ran before the logger opened: the compilation, in this checkout's runs)."""
    out, offset = [], None
    for r in rows:
        if r.get("wall_time") is not None:
            if r.get("run_time") is not None:
                offset = r["wall_time"] - r["run_time"]
            out.append(r["wall_time"])
        else:
            out.append(r["run_time"] + offset if offset is not None and r.get("run_time") is not None else None)
    return out


def read_curve_spec(spec: str):
    """NAME=METRICS.jsonl -> (name, path, rows); bad input raises CampaignError."""
    name, sep, file = spec.partition("=")
    name = name.strip()
    if not sep or not name or not file:
        raise CampaignError(f"curve {spec!r}: expected NAME=METRICS.jsonl")
    path = Path(file)
    if not path.is_file():
        raise CampaignError(f"curve {spec!r}: {path} is not a file")
    rows = [r for r in _rows(path) if isinstance(r, dict) and isinstance(r.get("step"), int)]
    if not rows:
        raise CampaignError(f"curve {spec!r}: {path} holds no metrics rows (JSON objects with an integer 'step')")
    return name, path, rows


def curves_markdown(results: List[dict]) -> str:
    lines = ["| run | threshold | reached | env steps to threshold | run's clock at threshold | final "
             "| env steps at end | run's clock at end | first chunk done | steady env steps/s | evaluations |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]

    def num(x, fmt, unit=""):
        return "-" if x is None else format(x, fmt) + unit

    for r in results:
        s = r["seeds"][0]
        reached = "-" if r["threshold"] is None else ("yes" if s.get("reached") else "no")
        lines.append(
            f"| {r['name']} | {num(r['threshold'], '')} | {reached} | {num(s.get('steps_to_threshold'), ',')} | "
            f"{num(s.get('wall_time_to_threshold_s'), '.1f', ' s')} | {num(s.get('final'), '.3f')} | "
            f"{num(s.get('env_steps'), ',')} | {num(s.get('clock_at_end_s'), '.1f', ' s')} | "
            f"{num(s.get('first_chunk_s'), '.1f', ' s')} | "
            f"{num(s.get('steady_env_steps_per_s'), ',.0f')} | {s.get('evaluations', 0)} |")
    return "\n".join(lines)


def curves(args) -> int:
    """Figures and a table from metrics.jsonl files alone (runs whose directories were not kept)."""
    from tqc_jax.run.logger import plot_curve

    items = [read_curve_spec(spec) for spec in args.metrics]  # every file checked before anything is written
    if not items:
        raise CampaignError("no metrics given (expected NAME=METRICS.jsonl ...)")
    slugs = [re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("_") or "run" for name, _, _ in items]
    if len(set(slugs)) != len(slugs):
        raise CampaignError(f"two runs would write the same figure: names {[n for n, _, _ in items]}")
    metrics = {("eval_success" if any("eval_success" in r for r in rows) else "eval_return") for _, _, rows in items}
    if len(metrics) > 1:
        raise CampaignError("the metrics files mix goal envs (eval_success) and others (eval_return); plot them apart")
    metric = metrics.pop()
    dest = Path(args.docs)
    dest.mkdir(parents=True, exist_ok=True)
    results = []
    for (name, path, rows), slug in zip(items, slugs):
        thr = name_threshold(name) if metric == "eval_success" else None
        res = seed_result(rows, metric, thr, None)
        clock = run_clock(rows)
        if "curve" in res:
            res["curve"]["clock"] = [c for r, c in zip(rows, clock) if r.get(metric) is not None]
        res["clock_at_end_s"] = clock[-1]
        res["source"] = str(path)
        res["figure"] = str(plot_curve(rows, dest / f"{slug}.png", title=name))
        results.append({"name": name, "metric": metric, "threshold": thr, "seeds": [res]})
    plot(results, dest / "curves.png", time_key="clock", time_label="the run's wall-clock (s), compilation included")
    md = curves_markdown(results)
    _write_json(dest / "curves.json", {"results": results})
    (dest / "curves.md").write_text(md + "\n")
    print(md)
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="campaign", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="mode", required=True)
    r = sub.add_parser("run", help="train several tasks at once within a time budget")
    r.add_argument("tasks", nargs="*", help="ENV:K[:EXTRA ARGS], e.g. FetchPush:3 or 'FetchSlide:1:--total-steps 9000000'")
    r.add_argument("--budget-s", type=float, default=540.0, help="seconds from start to the last file written")
    r.add_argument("--startup-s", type=float, default=45.0, help="margin for imports and env construction")
    r.add_argument("--finish-s", type=float, default=60.0, help="margin for the final evaluation, export and archive")
    r.add_argument("--mem-total", type=float, default=0.9, help="GPU memory fraction shared by the tasks")
    r.add_argument("--seed", type=int, default=0, help="base seed of every task")
    r.add_argument("--out", default=os.environ.get("OUT", "campaign_out"))
    r.add_argument("--runs-dir", default="/tmp/campaign/runs")
    r.add_argument("--keep-checkpoints", action="store_true", help="archive each run's newest checkpoint too (to continue later)")
    r.add_argument("--resume-from", default=None,
                   help="a folder with a previous call's runs.tgz(.partNN): its runs are unpacked and continued")
    r.add_argument("--dry-run", action="store_true", help="print the commands only")
    c = sub.add_parser("collect", help="tables, figures and original-env checks from a campaign's output")
    c.add_argument("--from", required=True, help="the folder holding campaign.json and runs.tgz(.partNN)")
    c.add_argument("--docs", required=True, help="where to write campaign.md/.json/.png and the unpacked runs")
    c.add_argument("--no-unpack", action="store_true", help="the run dirs in campaign.json are readable as they are")
    c.add_argument("--original-episodes", type=int, default=0, help="episodes in the original env per best seed")
    c.add_argument("--original-seed", type=int, default=123)
    c.add_argument("--policies", default=None,
                   help="copy each task's best seed's exported policy to POLICIES/<task name>/ (replacing what is there)")
    a = sub.add_parser("pack", help="archive a folder of run dirs into --out within the output limits")
    a.add_argument("dir", help="the folder (its run dirs anywhere below it)")
    a.add_argument("--out", default=os.environ.get("OUT", "campaign_out"))
    a.add_argument("--name", default="runs", help="NAME.tgz / NAME.tgz.partNN, holding NAME/...")
    a.add_argument("--keep-checkpoints", action="store_true",
                   help="each unfinished run's newest checkpoint too (finished runs' are left out)")
    k = sub.add_parser("carry", help="a call's run archive cut down to what --resume-from needs, for carrying")
    k.add_argument("--from", required=True, help="the folder holding the call's runs.tgz(.partNN)")
    k.add_argument("--to", required=True, help="a git-ignored folder to carry, e.g. .carry (gets runs.tgz)")
    k.add_argument("--only", nargs="*", default=None, help="only these task names (e.g. leave out a finished task)")
    k.add_argument("--wheels", nargs="*", default=[".whl"], help="what else the call carries (for the size check)")
    v = sub.add_parser("curves", help="figures and a table from metrics.jsonl files alone")
    v.add_argument("metrics", nargs="*", help="NAME=METRICS.jsonl; NAME starting with an env name gets its threshold")
    v.add_argument("--docs", required=True, help="where to write NAME.png per file, curves.png/.md/.json")
    args = p.parse_args(argv)
    try:
        if args.mode == "curves":
            return curves(args)
        if args.mode == "carry":
            return carry(args)
        if args.mode == "pack":
            return pack(args)
        if args.mode == "run":
            if args.budget_s <= 0:
                raise CampaignError(f"--budget-s must be positive, got {args.budget_s}")
            if not 0 < args.mem_total <= 1:
                raise CampaignError(f"--mem-total must be in (0, 1], got {args.mem_total}")
            return run(args)
        if args.original_episodes < 0:
            raise CampaignError(f"--original-episodes must be >= 0, got {args.original_episodes}")
        docs = Path(args.docs)
        for parent in [docs, *docs.absolute().parents]:
            if parent.exists():
                if not parent.is_dir():
                    raise CampaignError(f"--docs {docs}: {parent} is a file, not a directory")
                break
        return collect(args)
    except CampaignError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
