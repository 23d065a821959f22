"""Time to solve: wall-clock from process start to the first evaluation at or above a threshold.

    python benchmarks/time_to_solve.py --env FetchPush --threshold 0.95 --max-minutes 4.5
    python benchmarks/time_to_solve.py --env FetchPush --threshold 0.95 --max-minutes 4.5 --code .oldrev
    python benchmarks/time_to_solve.py --env FetchPush ... -- --agent.compute-dtype bfloat16   # train.py flags after --

This checkout (default): the env's preset (train.py flags after ``--`` change it) runs through
`tqc_jax.run.training_run.train_spec` like `scripts/train.py` does (its default logging; no progress bar; final checkpoint
without the replay buffer), with a hook that stops the run at the first evaluation whose main metric (eval
success for goal envs, else eval return) is >= `--threshold`, or at `--max-minutes`. Seconds count from this
process's start (interpreter start-up, imports, env build and compilation included); compilation is also
reported on its own (`compile_seconds`: the training chunk, its evaluation inside, on the critical path;
`compile_times`: every program the run compiled).

``--code DIR`` runs another checkout's own ``DIR/scripts/train.py --env ENV --max-minutes M ...`` instead (a
child process with DIR first on PYTHONPATH, in place of this checkout), watches its ``metrics.jsonl`` and
stops it (SIGINT: it finishes its chunk and exits) at the first row at or above the threshold; seconds count
from the child's launch to that row's ``time`` stamp. Its compile time is not reported by old code (null);
``first_chunk_seconds`` (start to the first logged chunk) is given for both. To compare with an older
commit in the same GPU call, unpack it into a git-ignored folder and carry it with the wheels:

    mkdir -p .oldrev && git archive 36cc274 | tar -x -C .oldrev && echo 36cc274 > .oldrev/REVISION

``--table FILE`` prints the rows of a results file as a markdown table (settings, reached, env steps and
seconds to the threshold, startup / compile / training seconds, final value, card, date, commit); a sweep of
settings in one GPU call is benchmarks/gpu/gpu_sweep_tts.sh.

Each run appends one row to `--out` (a JSON list; default docs/results/gpu/time_to_solve.json):
{env, threshold, reached, seconds_to_threshold, env_steps_to_threshold, compile_seconds, first_chunk_seconds,
startup_seconds (this checkout: process start to the run's start), card, date, command, git_rev, code, ...} plus the evaluation curve (seconds, env steps, metric).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import List, Optional

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tqc_platform.startup import process_start_time  # noqa: E402  (imports nothing heavy)

T_START = process_start_time()  # before jax and the envs are imported

import common  # noqa: E402  (sets up XLA flags before jax)

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "docs" / "results" / "gpu" / "time_to_solve.json"
POLL_S = 0.5


def default_threshold(env: str) -> Optional[float]:
    from tqc_jax.config.presets import SUCCESS_THRESHOLDS as THRESHOLDS

    return THRESHOLDS.get(env)


def curve_point(seconds: float, step: int, value: float) -> dict:
    return {"seconds": round(seconds, 3), "env_steps": int(step), "value": value}


def run_here(args, train_args: List[str]) -> dict:
    """This checkout, in this process: train_spec with a stopping hook."""
    from tqc_jax.config import CheckpointConfig, LogConfig
    from tqc_jax.training.loop import main_metric
    from tqc_jax.run.spec import RunSpec
    from tqc_jax.run.training_run import train_spec

    cfg = common.train_config(args.env, train_args)
    left_min = args.max_minutes - (time.time() - T_START) / 60
    if left_min <= 0:
        raise SystemExit(f"error: --max-minutes {args.max_minutes} already spent before training started")
    state = {"curve": [], "hit": None, "first_chunk": None}
    metric_box = {}

    def hook(carry, step, ms):
        now = time.time() - T_START
        if state["first_chunk"] is None:
            state["first_chunk"] = now
        m = ms[0]
        key = metric_box["key"]
        if key in m:
            state["curve"].append(curve_point(now, step, m[key]))
            if m[key] >= args.threshold and state["hit"] is None:
                state["hit"] = (now, step)
                print(f"{key} {m[key]:.3f} >= {args.threshold} at env step {step:,}, {now:.1f} s after the start",
                      flush=True)
                return True
        return False

    run_dir = Path(args.run_dir) if args.run_dir else Path(tempfile.mkdtemp(prefix="tts-")) / "run"
    spec = RunSpec(cfg, run_dir=run_dir, max_minutes=left_min, checkpoint=CheckpointConfig(save_buffer=False),
                   log=LogConfig(progress_bar=False))
    from tqc_jax.run.spec import build_program

    program = build_program(spec)
    metric_box["key"] = main_metric(program.loop.goal_env)
    startup_s = time.time() - T_START  # process start -> the run's start (imports, parsing, env and program built)
    result = train_spec(spec, hooks=[hook], program=program)
    end = time.time() - T_START
    hist = result.histories[0]
    ct = dict(result.program.compile_times)
    return {"metric": metric_box["key"], "hit": state["hit"], "curve": state["curve"], "seconds_total": end,
            "env_steps_total": int(hist[-1]["env_steps"]) if hist else 0,
            "final_value": hist[-1].get(metric_box["key"]) if hist else None,
            "compile_seconds": ct.get("chunk"), "compile_times": ct, "first_chunk_seconds": state["first_chunk"],
            "startup_seconds": startup_s, "run_dir": str(result.run_dir), "git_rev": common.git_rev(ROOT),
            "code": "this checkout"}


def child_env(code: Path) -> dict:
    """os.environ with `code` first on PYTHONPATH and this checkout taken off it."""
    env = dict(os.environ)
    here = ROOT.resolve()
    keep = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p and Path(p).resolve() != here]
    env["PYTHONPATH"] = os.pathsep.join([str(code)] + keep)
    return env


def read_rows(path: Path) -> list:
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:  # a row being written
            break
    return rows


def code_rev(code: Path) -> Optional[str]:
    rev_file = code / "REVISION"
    if rev_file.is_file():
        return rev_file.read_text().strip() or None
    return common.git_rev(code) if (code / ".git").exists() else None


def run_code(args, train_args: List[str]) -> dict:
    """Another checkout's scripts/train.py in a child process, watched through its metrics.jsonl."""
    code = Path(args.code).resolve()
    script = code / "scripts" / "train.py"
    if not script.is_file():
        raise SystemExit(f"error: --code {args.code}: no scripts/train.py there")
    run_dir = Path(args.run_dir).resolve() if args.run_dir else Path(tempfile.mkdtemp(prefix="tts-")) / "run"
    cmd = [sys.executable, str(script), "--env", args.env, "--max-minutes", str(args.max_minutes),
           "--run-dir", str(run_dir), "--log.no-progress-bar", "--checkpoint.no-save-buffer", *train_args]
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    log_path = run_dir.parent / f"{run_dir.name}.train.log"
    t_launch = time.time()
    with open(log_path, "w") as log:
        proc = subprocess.Popen(cmd, cwd=str(code), env=child_env(code), stdout=log, stderr=subprocess.STDOUT)
        deadline = t_launch + 60 * args.max_minutes  # then SIGINT, and --grace-s later SIGKILL
        hit, metric, stopped = None, None, False
        while proc.poll() is None:
            time.sleep(POLL_S)
            rows = read_rows(run_dir / "metrics.jsonl")
            if metric is None and rows:
                metric = "eval_success" if any("eval_success" in r for r in rows) else (
                    "eval_return" if any("eval_return" in r for r in rows) else None)
            if not stopped and metric is not None:
                for r in rows:
                    if r.get(metric) is not None and r[metric] >= args.threshold:
                        hit = (r["time"] - t_launch, int(r["step"]))
                        print(f"{metric} {r[metric]:.3f} >= {args.threshold} at env step {r['step']:,}, "
                              f"{hit[0]:.1f} s after the launch; stopping it", flush=True)
                        proc.send_signal(signal.SIGINT)
                        stopped = True
                        deadline = min(deadline, time.time() + args.grace_s)
                        break
            if time.time() > deadline:
                if stopped:
                    proc.kill()
                    print(f"killed {script}: it did not exit within --grace-s {args.grace_s} s of SIGINT", flush=True)
                    break
                print(f"--max-minutes {args.max_minutes} spent; stopping {script} (SIGINT)", flush=True)
                proc.send_signal(signal.SIGINT)
                stopped = True
                deadline = time.time() + args.grace_s
        rc = proc.wait()
    rows = read_rows(run_dir / "metrics.jsonl")
    if not rows:
        tail = log_path.read_text()[-2000:]
        raise SystemExit(f"error: {script} (exit status {rc}) logged no metrics; its log ends:\n{tail}")
    metric = metric or ("eval_success" if any("eval_success" in r for r in rows) else "eval_return")
    curve = [curve_point(r["time"] - t_launch, r["step"], r[metric]) for r in rows if r.get(metric) is not None]
    if hit is None:  # reached only in the final evaluation after the stop, or a short run that never polled
        first = next((c for c in curve if c["value"] >= args.threshold), None)
        hit = (first["seconds"], first["env_steps"]) if first else None
    final_value = curve[-1]["value"] if curve else None  # the metric at the end (the stop's final evaluation)
    if hit is not None:
        curve = [c for c in curve if c["seconds"] <= hit[0]]
    return {"metric": metric, "hit": hit, "curve": curve, "seconds_total": time.time() - t_launch,
            "env_steps_total": int(rows[-1]["step"]), "final_value": final_value,
            "compile_seconds": None, "compile_times": None, "first_chunk_seconds": rows[0]["time"] - t_launch,
            "run_dir": str(run_dir), "git_rev": code_rev(code), "code": str(args.code), "exit_status": rc,
            "child_command": " ".join(cmd)}


def append_row(path: Path, row: dict) -> None:
    rows = []
    if path.exists():
        rows = json.loads(path.read_text())
        if not isinstance(rows, list):
            raise SystemExit(f"error: --out {path} holds no JSON list of rows")
    rows.append(row)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(rows, indent=2) + "\n")
    os.replace(tmp, path)


def phase_seconds(row: dict) -> dict:
    """startup / compile / training seconds of a row that reached its threshold (training: the rest of the time to
    it, the buffer's allocation, the first chunk and every evaluation included); None where unknown."""
    start, comp, total = row.get("startup_seconds"), row.get("compile_seconds"), row.get("seconds_to_threshold")
    train = total - start - comp if None not in (start, comp, total) else None
    return {"startup": start, "compile": comp, "training": train}


def table(rows: List[dict]) -> str:
    """The markdown table of `--out` rows: one per run, settings (train.py flags) first."""
    def num(v, fmt="{:.1f}"):
        return "-" if v is None else fmt.format(v)

    lines = ["| settings | reached | env steps to threshold | s to threshold | startup s | compile s | training s | "
             "final | card | date | commit |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ph = phase_seconds(r)
        lines.append(f"| {' '.join(r.get('train_args') or []) or 'preset'} | {'yes' if r.get('reached') else 'no'} | "
                     f"{num(r.get('env_steps_to_threshold'), '{:,}')} | {num(r.get('seconds_to_threshold'))} | "
                     f"{num(ph['startup'])} | {num(ph['compile'])} | {num(ph['training'])} | "
                     f"{num(r.get('final_value'), '{:.3f}')} | {r.get('card')} | {str(r.get('date', ''))[:10]} | "
                     f"{r.get('git_rev')} |")
    return "\n".join(lines) + "\n"


def main(argv: Optional[List[str]] = None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--table"]:  # print the table of a results file: time_to_solve.py --table FILE
        if len(argv) != 2:
            raise SystemExit("usage: time_to_solve.py --table RESULTS.json")
        print(table(json.loads(Path(argv[1]).read_text())), end="")
        return None
    own, train_args = common.split_train_args(argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="FetchPush")
    p.add_argument("--threshold", type=float, default=None,
                   help="main-metric threshold (default: the env's target in benchmarks/gpu/campaign.py THRESHOLDS)")
    p.add_argument("--max-minutes", type=float, default=4.5, help="give up after this long (counted from the start)")
    p.add_argument("--code", default=None, help="run this other checkout's scripts/train.py instead (see above)")
    p.add_argument("--run-dir", default=None, help="the run directory (default: a temporary one)")
    p.add_argument("--grace-s", type=float, default=None,
                   help="with --code: seconds a stopped (SIGINT) child gets to finish its chunk, save and exit before "
                        "SIGKILL (default 60)")
    p.add_argument("--out", default=str(DEFAULT_OUT), help="the JSON list the row is appended to")
    args = p.parse_args(own)
    if args.threshold is None:
        args.threshold = default_threshold(args.env)
        if args.threshold is None:
            p.error(f"--threshold is needed for {args.env} (no default target for it)")
    if not args.max_minutes > 0:
        p.error(f"--max-minutes must be positive, got {args.max_minutes}")
    if args.grace_s is not None and not args.code:
        p.error("--grace-s applies to --code runs only")
    args.grace_s = 60.0 if args.grace_s is None else args.grace_s
    if not args.grace_s > 0:
        p.error(f"--grace-s must be positive, got {args.grace_s}")
    # Only config flags after -- (this script sets --max-minutes, --run-dir, logging and checkpoints itself); with
    # --code they go to the other checkout's parser as they are.
    common.check_config_flags(train_args)
    r = run_code(args, train_args) if args.code else run_here(args, train_args)
    hit = r.pop("hit")
    row = {"env": args.env, "threshold": args.threshold, "metric": r["metric"], "reached": hit is not None,
           "seconds_to_threshold": round(hit[0], 2) if hit else None,
           "env_steps_to_threshold": hit[1] if hit else None,
           "compile_seconds": r.pop("compile_seconds"),
           "first_chunk_seconds": round(r.pop("first_chunk_seconds"), 2), "card": common.device_name(),
           "date": common.header()["date"], "command": common.command_line(), "git_rev": r.pop("git_rev"),
           "max_minutes": args.max_minutes, "train_args": train_args, "versions": common.package_versions()}
    row.update(r)
    append_row(Path(args.out), row)
    if hit:
        print(f"time to {r['metric']} >= {args.threshold}: {hit[0]:.1f} s, {hit[1]:,} env steps "
              f"({row['code']}, {row['card']}); row appended to {args.out}", flush=True)
    else:
        print(f"{r['metric']} never reached {args.threshold} (final {r['final_value']}) in {r['seconds_total']:.0f} s; "
              f"row appended to {args.out}", flush=True)
    return row


if __name__ == "__main__":
    main()
