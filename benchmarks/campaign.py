"""A results campaign: as many training results as fit in one time-limited call, several runs sharing one card.

    python benchmarks/campaign.py run --budget-s 540 --out $OUT FetchPush:3 FetchPickAndPlace:3 \\
        "PointMaze_Medium:3:--total-steps 20000000"
    python benchmarks/campaign.py collect --from DIR --docs docs/results/campaign [--original-episodes 1000]

`run` starts every task ``ENV:K[:EXTRA ARGS]`` at once as its own `scripts/train.py --env ENV --num-seeds K`
process (K vmapped seeds; K = 1 is an ordinary run with checkpoints), each with an equal share of the GPU
memory (``XLA_PYTHON_CLIENT_MEM_FRACTION``), and gives each a ``--max-minutes`` that ends it, with its final
evaluation, summary and exported policies, inside ``--budget-s`` seconds from the campaign's start. A task
still running at the deadline gets SIGINT (the CLI finishes the chunk, saves and exports), then SIGKILL.

Everything worth keeping is under ``--out`` in at most 8 files (the device call's limit): one live log per task
(``<ENV>.log``, written while it runs, so it survives a call that is cut off), ``campaign.json`` (the plan,
launch times, and per task and seed the env steps and wall-clock to the threshold and at the end),
``campaign.log`` and ``runs.tgz`` (every run dir without replay buffers; checkpoints only with
``--keep-checkpoints``; split into ``runs.tgz.partNN`` pieces of at most 15 MiB when larger).

To continue a task in a later call, run it with K = 1 and ``--keep-checkpoints``, carry the unpacked run dir
(in a git-ignored folder) and pass ``--resume DIR`` as its extra args (``ENV:1:--resume DIR --total-steps N``).

`collect` unpacks (or reads) such an output folder and writes, per task, the per-seed table and ``curve.png``,
one figure with every task (``campaign.png``: success vs env steps and vs wall-clock), ``campaign.md``, and
optionally evaluates each task's best seed in the original Gymnasium-Robotics env (``--original-episodes``).

Thresholds per env (success rate of the deterministic policy) are the targets of docs/RESULTS.md.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import shlex
import signal
import statistics
import subprocess
import sys
import tarfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

ROOT = Path(__file__).resolve().parents[1]
THRESHOLDS = {"FetchReach": 0.99, "FetchPush": 0.95, "FetchPickAndPlace": 0.90, "FetchSlide": 0.80,
              "PointMaze_UMaze": 0.95, "PointMaze_Open": 0.95, "PointMaze_Medium": 0.95, "PointMaze_Large": 0.90}
MAX_OUT_FILES = 8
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
        parts = spec.split(":", 2)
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
        extra = shlex.split(parts[2]) if len(parts) > 2 else []
        for flag in ("--env", "--num-seeds", "--run-dir", "--max-minutes"):
            if any(a == flag or a.startswith(flag + "=") for a in extra):
                raise CampaignError(f"task {spec!r}: {flag} is set by the campaign; leave it out of the extra args")
        return cls(env, k, extra)


def threshold(env: str) -> Optional[float]:
    return THRESHOLDS.get(env[: -len("Dense")] if env.endswith("Dense") else env)


# ---------------------------------------------------------------------------------------------------- run
def _names(tasks: List[Task]) -> List[str]:
    seen: Dict[str, int] = {}
    out = []
    for t in tasks:
        seen[t.env] = seen.get(t.env, 0) + 1
        out.append(t.env if seen[t.env] == 1 else f"{t.env}-{seen[t.env]}")
    return out


def command(task: Task, run_dir: Path, max_minutes: float, seed: int) -> List[str]:
    cmd = [sys.executable, str(ROOT / "scripts" / "train.py"), "--env", task.env, "--seed", str(seed),
           "--max-minutes", f"{max_minutes:.3f}", "--log.no-progress-bar", "--checkpoint.no-save-buffer"]
    if not any(a == "--resume" for a in task.extra):
        cmd += ["--run-dir", str(run_dir)]
    if task.num_seeds > 1:
        cmd += ["--num-seeds", str(task.num_seeds)]
    return cmd + task.extra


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
    out.mkdir(parents=True, exist_ok=True)
    runs = Path(args.runs_dir)
    for name in names:
        if (runs / name).exists() and any((runs / name).iterdir()):
            raise CampaignError(f"--runs-dir {runs}: {runs / name} already exists; choose another --runs-dir")
    runs.mkdir(parents=True, exist_ok=True)
    log_path = out / "campaign.log"
    log_file = open(log_path, "a")

    def log(msg: str) -> None:
        line = f"[campaign {time.time() - t0:6.0f} s] {msg}"
        print(line, flush=True)
        log_file.write(line + "\n")
        log_file.flush()

    deadline = t0 + args.budget_s
    train_s = args.budget_s - args.startup_s - args.finish_s - (time.time() - t0)
    if train_s < 30:
        raise CampaignError(f"--budget-s {args.budget_s}: leaves {train_s:.0f} s of training after the startup "
                            f"({args.startup_s} s) and finish ({args.finish_s} s) margins; raise it")
    max_minutes = train_s / 60
    frac = args.mem_total / len(tasks)
    plan = {"started_at": t0, "budget_s": args.budget_s, "max_minutes": max_minutes, "mem_fraction": frac,
            "tasks": []}
    procs = []
    for task, name in zip(tasks, names):
        cmd = command(task, runs / name, max_minutes, args.seed)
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
                              "threshold": threshold(task.env)})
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
    parts = archive(runs, out, keep_checkpoints=args.keep_checkpoints,
                    max_parts=MAX_OUT_FILES - n_logs - 2 - int(os.path.exists(out / "gpu.txt")))
    log(f"archived {runs} into {', '.join(p.name for p in parts)} ({sum(p.stat().st_size for p in parts) / 2**20:.1f} MiB)")
    log_file.close()
    return 0


def _write_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=str))
    os.replace(tmp, path)


def archive(runs: Path, out: Path, keep_checkpoints: bool, max_parts: int) -> List[Path]:
    """runs/ as one gzipped tar (replay buffers never; checkpoints only if asked), split into <= 15 MiB parts."""
    buf = io.BytesIO()

    def keep(info: tarfile.TarInfo):
        parts = Path(info.name).parts
        if not keep_checkpoints and "checkpoints" in parts:
            return None
        return info

    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        tar.add(runs, arcname="runs", filter=keep)
    data = buf.getvalue()
    if len(data) <= PART_BYTES:
        (out / "runs.tgz").write_bytes(data)
        return [out / "runs.tgz"]
    n = math.ceil(len(data) / PART_BYTES)
    if n > max_parts:
        raise CampaignError(f"the run archive is {len(data) / 2**20:.0f} MiB: {n} parts of 15 MiB, more than the "
                            f"{max_parts} files left of the output limit; drop --keep-checkpoints or run fewer tasks")
    paths = []
    for i in range(n):
        p = out / f"runs.tgz.part{i:02d}"
        p.write_bytes(data[i * PART_BYTES:(i + 1) * PART_BYTES])
        paths.append(p)
    return paths


def unpack(src: Path, dest: Path) -> Path:
    """Joins runs.tgz(.partNN) of `src` and extracts it under `dest`; returns dest/runs."""
    parts = sorted(src.glob("runs.tgz.part*")) or [src / "runs.tgz"]
    if not parts[0].exists():
        raise CampaignError(f"--from {src}: no runs.tgz or runs.tgz.partNN there")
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
    compile times come from the run's own summary, see `collect_results`)."""
    evals = [r for r in rows if r.get(metric) is not None]
    res: dict = {"env_steps": rows[-1]["step"] if rows else 0, "evaluations": len(evals)}
    timed = [r for r in rows if r.get("wall_time") is not None]  # chunk rows (an extra final eval row has none)
    if timed:
        rows = timed
        res["wall_time_s"] = rows[-1].get("wall_time")
        res["first_chunk_s"] = rows[0].get("wall_time")
        if launched_at is not None:
            res["first_chunk_since_launch_s"] = rows[0]["time"] - launched_at
            res["end_since_launch_s"] = rows[-1]["time"] - launched_at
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
                        "since_launch": [r["time"] - launched_at if launched_at else None for r in evals]}
        if thr is not None:
            hit = next((r for r in evals if r[metric] >= thr), None)
            res["reached"] = hit is not None
            if hit is not None:
                res["steps_to_threshold"] = hit["step"]
                res["wall_time_to_threshold_s"] = hit.get("wall_time")
                if launched_at is not None:
                    res["since_launch_to_threshold_s"] = hit["time"] - launched_at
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
def plot(results: List[dict], path: Path) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from tqc_jax.logger import save_png_atomic

    fig = Figure(figsize=(13, 4.5), dpi=100)
    FigureCanvasAgg(fig)
    ax_steps, ax_time = fig.subplots(1, 2)
    for i, r in enumerate(results):
        curves = [s["curve"] for s in r["seeds"] if s.get("curve")]
        if not curves:
            continue
        color = f"C{i}"
        for j, c in enumerate(curves):
            lab = f"{r['name']} ({len(curves)} seeds)" if j == 0 else None
            ax_steps.plot(c["steps"], c["values"], color=color, alpha=0.8, label=lab)
            t = [x for x in c["since_launch"] if x is not None]
            if len(t) == len(c["values"]):
                ax_time.plot(t, c["values"], color=color, alpha=0.8, label=lab)
        if r.get("threshold") is not None:
            for ax in (ax_steps, ax_time):
                ax.axhline(r["threshold"], color=color, linestyle=":", linewidth=0.8)
    ax_steps.set_xlabel("env steps (per seed)")
    ax_time.set_xlabel("wall-clock since launch (s), compilation included")
    for ax in (ax_steps, ax_time):
        ax.set_ylabel(results[0]["metric"] if results else "")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    ax_steps.ticklabel_format(axis="x", style="sci", scilimits=(0, 4))
    fig.tight_layout()
    return save_png_atomic(fig, Path(path))


def original_env_eval(policy_dir: str, episodes: int, seed: int) -> Optional[dict]:
    cmd = [sys.executable, str(ROOT / "scripts" / "evaluate.py"), "--policy", policy_dir, "--backend", "gym",
           "--episodes", str(episodes), "--seed", str(seed), "--out", "/dev/stdout"]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if p.returncode != 0:
        print(f"original-env evaluation of {policy_dir} failed: {p.stderr.strip().splitlines()[-1:]}", file=sys.stderr)
        return None
    text = p.stdout
    return json.loads(text[text.index("{"):])


def collect(args) -> int:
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
    r.add_argument("--keep-checkpoints", action="store_true", help="archive checkpoints too (to continue later)")
    r.add_argument("--dry-run", action="store_true", help="print the commands only")
    c = sub.add_parser("collect", help="tables, figures and original-env checks from a campaign's output")
    c.add_argument("--from", required=True, help="the folder holding campaign.json and runs.tgz(.partNN)")
    c.add_argument("--docs", required=True, help="where to write campaign.md/.json/.png and the unpacked runs")
    c.add_argument("--no-unpack", action="store_true", help="the run dirs in campaign.json are readable as they are")
    c.add_argument("--original-episodes", type=int, default=0, help="episodes in the original env per best seed")
    c.add_argument("--original-seed", type=int, default=123)
    args = p.parse_args(argv)
    try:
        if args.mode == "run":
            if args.budget_s <= 0:
                raise CampaignError(f"--budget-s must be positive, got {args.budget_s}")
            if not 0 < args.mem_total <= 1:
                raise CampaignError(f"--mem-total must be in (0, 1], got {args.mem_total}")
            return run(args)
        if args.original_episodes < 0:
            raise CampaignError(f"--original-episodes must be >= 0, got {args.original_episodes}")
        return collect(args)
    except CampaignError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
