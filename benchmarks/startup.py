"""Startup: seconds from process start to the run's start lines, this checkout against a baseline, in one run.

    python benchmarks/startup.py                                  # FetchPush, 3 repeats, baseline ca0b679
    python benchmarks/startup.py --env PointMaze_UMaze --repeats 5 --baseline .baseline --out /tmp/s.json

Each launch is ``CODE/scripts/train.py --env ENV --run-dir TMP --compile-cache C`` in a child process (CODE
first on PYTHONPATH, as `time_to_solve.py --code` does), timed from its launch to the first start line
(``tqc-jax <algo> on <env> | device: ...``: the env, its MJX model and constants, the agent and the buffer
plan are built; the replay buffer is not allocated and no program of the run is compiled yet: what compiles
before it, the eager JAX ops of the env build, is the ``XLA compile xN`` span of the phases), and then killed.
Two modes:

* ``cold``: ``--compile-cache off`` (a fresh machine: every constant computed, nothing loaded);
* ``warm``: ``--compile-cache DIR``, DIR filled by one launch of the same code first (a second run on the
  same machine: ca0b679 loads its Fetch env constants from DIR; since then they are computed on the host
  with C MuJoCo and no MJX program is compiled before the start lines, so this checkout's two modes are alike).

The launches are interleaved (baseline, this, baseline, this, ...) after one discarded launch of each code
(the OS file cache), so that load from other processes falls on both alike. Reported per code and mode: the
median, min and max over ``--repeats``; the ratio this / baseline of the medians; and for this checkout the
phases its own start line lists (`tqc_platform.startup`, medians). The baseline is ``git archive
ca0b679`` (the code of issue 35's 37.5 s GPU start) unpacked into a temp dir unless ``--baseline DIR`` names
one (a GPU call carries it: see benchmarks/gpu/gpu_startup.sh). This checkout's ``git_rev`` ends in ``+changes``
when its tracked files differ from that commit. JAX is never imported here (on a GPU this process would hold
the card's memory).
Writes ``--out`` (JSON) and ``--out`` with ``.md`` (the table).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Dict, List, Optional

ROOT = Path(__file__).resolve().parents[1]
BASELINE_REV = "ca0b679"
BASELINE_PATHS = ("scripts", "tqc_jax", "envs", "tqc_platform")  # what its train.py needs
START_LINE = re.compile(r"^tqc-jax \S+ on \S+")
PHASES_LINE = re.compile(r"^startup: ([\d.]+) s from process start to the run \((.*)\)$")


def child_env(code: Path) -> dict:
    """os.environ with `code` first on PYTHONPATH, this checkout taken off it, and TQC_JAX_COMPILE_CACHE unset."""
    env = dict(os.environ)
    here = ROOT.resolve()
    keep = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p and Path(p).resolve() != here]
    env["PYTHONPATH"] = os.pathsep.join([str(code)] + keep)
    env["PYTHONUNBUFFERED"] = "1"
    env.pop("TQC_JAX_COMPILE_CACHE", None)
    return env


def parse_phases(text: str) -> Dict[str, float]:
    """{phase or span: seconds} of a `tqc_platform.startup` line's parenthesis ("python 0.7, imports 5.1,
    env and program 20.3 [mujoco.mjx import 3.1, env constants 15.2], ...")."""
    out: Dict[str, float] = {}
    for m in re.finditer(r"([a-zA-Z][\w. ]*?) ([\d.]+)(?: \[([^\]]*)\])?(?:, |$)", text):
        out[m.group(1)] = float(m.group(2))
        for inner in re.finditer(r"([a-zA-Z][\w. ]*?) ([\d.]+)(?:, |$)", m.group(3) or ""):
            out[f"{m.group(1)}: {inner.group(1)}"] = float(inner.group(2))
    return out


def launch(code: Path, env_name: str, cache: str, timeout_s: float, extra: List[str]) -> dict:
    """One launch of CODE's train.py: seconds to its first start line (then it is killed) and its phases line."""
    run_dir = Path(tempfile.mkdtemp(prefix="startup-")) / "run"
    cmd = [sys.executable, str(code / "scripts" / "train.py"), "--env", env_name, "--run-dir", str(run_dir),
           "--compile-cache", cache, "--log.no-progress-bar", *extra]
    t0 = time.time()
    proc = subprocess.Popen(cmd, cwd=str(code), env=child_env(code), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, bufsize=1)
    seconds, phases, tail = None, None, []
    watchdog = threading.Timer(timeout_s, proc.kill)  # a child that hangs before its start line
    watchdog.start()
    try:
        for line in proc.stdout:
            line = line.rstrip("\n")
            tail = (tail + [line])[-20:]
            if seconds is None and START_LINE.match(line):
                seconds = time.time() - t0
            m = PHASES_LINE.match(line)
            if m:
                phases = {"total": float(m.group(1)), **parse_phases(m.group(2))}
            if seconds is not None and (phases is not None or not line.startswith(("tqc-jax", "startup:"))):
                break  # the start line (and the phases line after it, where this code prints one)
    finally:
        watchdog.cancel()
        proc.kill()  # our own child, by its pid
        proc.wait()
        shutil.rmtree(run_dir.parent, ignore_errors=True)
    if seconds is None:
        raise SystemExit(f"error: {' '.join(cmd)} printed no start line (exit status {proc.returncode}); its output "
                         "ends:\n" + "\n".join(tail))
    return {"seconds": seconds, "phases": phases}


def baseline_dir(arg: Optional[str]) -> Path:
    """--baseline DIR, or `git archive BASELINE_REV` unpacked into a temp dir."""
    if arg:
        path = Path(arg).resolve()
        if not (path / "scripts" / "train.py").is_file():
            raise SystemExit(f"error: --baseline {arg}: no scripts/train.py there")
        return path
    path = Path(tempfile.mkdtemp(prefix=f"startup-{BASELINE_REV}-"))
    archive = subprocess.run(["git", "archive", BASELINE_REV, *BASELINE_PATHS], cwd=ROOT, capture_output=True, check=False)
    if archive.returncode != 0:
        raise SystemExit(f"error: git archive {BASELINE_REV} failed ({archive.stderr.decode().strip()}); "
                         "pass --baseline DIR")
    subprocess.run(["tar", "-x", "-C", str(path)], input=archive.stdout, check=True)
    (path / "REVISION").write_text(BASELINE_REV + "\n")
    return path


def machine() -> dict:
    """What ran it: the CPU model, cores, the load average, the card (nvidia-smi, without importing JAX)."""
    cpu = None
    try:
        cpu = next((line.split(":", 1)[1].strip() for line in subprocess.run(["lscpu"], capture_output=True,
                    text=True, timeout=10).stdout.splitlines() if line.startswith("Model name")), None)
    except Exception:  # noqa: BLE001
        pass
    card = None
    if shutil.which("nvidia-smi"):
        card = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True,
                              text=True, timeout=10).stdout.strip().splitlines()[0]
    return {"cpu": cpu, "cores": os.cpu_count(), "card": card, "load_average": os.getloadavg()}


def summarize(times: List[float]) -> dict:
    return {"median": statistics.median(times), "min": min(times), "max": max(times), "runs": times}


def table(res: dict) -> str:
    lines = [f"Startup, process start -> the run's start lines, {res['env']} ({res['machine']['card'] or res['machine']['cpu']}, "
             f"{res['date']}, {res['repeats']} repeats, median [min-max] s)", "",
             "| mode | baseline " + res["baseline_rev"] + " | this checkout " + str(res["git_rev"]) + " | ratio (this / baseline) |",
             "|---|---|---|---|"]
    for mode in res["modes"]:
        b, n = res["results"]["baseline"][mode], res["results"]["this"][mode]
        lines.append(f"| {mode} | {b['median']:.1f} [{b['min']:.1f}-{b['max']:.1f}] | {n['median']:.1f} "
                     f"[{n['min']:.1f}-{n['max']:.1f}] | {n['median'] / b['median']:.2f} |")
    for mode in res["modes"]:
        ph = res["results"]["this"].get(f"{mode}_phases")
        if ph:
            lines.append("")
            lines.append(f"this checkout, {mode}, its own phases (medians, s): " +
                         ", ".join(f"{k} {v:.1f}" for k, v in ph.items()))
    return "\n".join(lines) + "\n"


def run(args) -> dict:
    base = baseline_dir(args.baseline)
    codes = {"baseline": base, "this": ROOT}
    caches = {name: tempfile.mkdtemp(prefix=f"startup-cache-{name}-") for name in codes}
    extra = list(args.train_args)
    started = time.time()
    for name, code in codes.items():  # discarded: the OS file cache; fills the warm mode's compile cache
        r = launch(code, args.env, caches[name], args.timeout_s, extra)
        print(f"prime {name}: {r['seconds']:.1f} s", flush=True)
    results: Dict[str, Dict[str, list]] = {n: {m: [] for m in args.modes} for n in codes}
    phases: Dict[str, Dict[str, list]] = {n: {m: [] for m in args.modes} for n in codes}
    for i in range(args.repeats):
        for mode in args.modes:
            for name, code in codes.items():
                r = launch(code, args.env, "off" if mode == "cold" else caches[name], args.timeout_s, extra)
                results[name][mode].append(r["seconds"])
                if r["phases"]:
                    phases[name][mode].append(r["phases"])
                print(f"repeat {i + 1} {mode} {name}: {r['seconds']:.1f} s", flush=True)
    for c in caches.values():
        shutil.rmtree(c, ignore_errors=True)
    out: Dict[str, dict] = {}
    for name in codes:
        out[name] = {mode: summarize(results[name][mode]) for mode in args.modes}
        for mode in args.modes:
            if phases[name][mode]:
                keys = list(dict.fromkeys(k for p in phases[name][mode] for k in p))
                out[name][f"{mode}_phases"] = {k: statistics.median([p.get(k, 0.0) for p in phases[name][mode]])
                                               for k in keys}
    sys.path.insert(0, str(ROOT))
    from tqc_platform import package_versions  # importlib.metadata only: no JAX

    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    changed = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True,
                             text=True).stdout.strip()
    rev = f"{rev}+changes" if rev and changed else rev
    return {"benchmark": "startup", "env": args.env, "repeats": args.repeats, "modes": args.modes,
            "date": dt.datetime.now().isoformat(timespec="seconds"), "machine": machine(),
            "versions": package_versions(), "git_rev": rev or None, "baseline_rev": (base / "REVISION").read_text().strip()
            if (base / "REVISION").is_file() else str(base), "train_args": extra, "wall_s": time.time() - started,
            "results": out,
            "ratio": {m: out["this"][m]["median"] / out["baseline"][m]["median"] for m in args.modes}}


def main(argv: Optional[List[str]] = None) -> dict:
    argv = sys.argv[1:] if argv is None else list(argv)
    own, train_args = (argv[:argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (argv, [])
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="FetchPush")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--modes", nargs="+", choices=("cold", "warm"), default=["cold", "warm"])
    p.add_argument("--baseline", default=None, help=f"the baseline checkout (default: git archive {BASELINE_REV})")
    p.add_argument("--timeout-s", type=float, default=600.0, help="give up on a launch after this long")
    p.add_argument("--out", default=None, help="JSON file for the results (and OUT with .md: the table)")
    args = p.parse_args(own)
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1, got {args.repeats}")
    args.train_args = train_args  # train.py flags for both checkouts (e.g. --num-envs 64)
    res = run(args)
    md = table(res)
    res["markdown"] = md
    print(md, flush=True)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(res, indent=2) + "\n")
        Path(args.out).with_suffix(".md").write_text(md)
    return res


if __name__ == "__main__":
    main()
