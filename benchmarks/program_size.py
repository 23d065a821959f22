"""How big the compiled programs of a preset are, how long they take to build, and how fast a small real chunk runs.

    python benchmarks/program_size.py --env FetchPush --code /tmp/oldrev --code . --out docs/results/program_size.json
    python benchmarks/program_size.py --env FetchPush --no-compile                     # ops and lowering only
    python benchmarks/program_size.py --env ENV ... -- --agent.compute-dtype bfloat16   # any train.py flag after --

For each checkout (``--code DIR``, repeatable; ``.`` or none: this one) a child process with DIR first on
PYTHONPATH (its `tqc_jax` and `envs`, this script's measuring code), no persistent compilation cache:

* **programs**: every program a run of `scripts/train.py --env ENV` compiles for the preset's shapes, lowered
  from ShapeDtypeStructs (nothing runs, nothing is allocated): `init`, the training `chunk`, and in code
  older than the one-program chunk the separate `evaluate`. For each: StableHLO ops (operations in the
  lowered module's text, every nested region included), the text's size, trace+lower seconds and
  (unless ``--no-compile``) XLA compile seconds on this CPU;
* **parts** (ops only, lowered on their own): the vectorised env step and reset at the preset's
  `num_envs`, one stochastic and one deterministic policy call, the buffer insert, one sampling call
  (G batches, HER) and the agent's G updates: what the programs are made of;
* **run** (unless ``--no-run``): the preset with `--run-envs` envs, `--run-steps` vector steps per chunk,
  `--run-batch` and one update per step, all chunks warm-up (uniform random actions, no updates: the env
  path, acting and the buffer insert), `num_eval_envs = run_envs`. Compiled (timed), then the children
  take turns: each repeat times one chunk (no evaluation) and one evaluation (the old code's separate
  evaluation program; the new code's chunk program with training off) in every child before the next
  repeat, so the checkouts share the machine's load; the medians and their ratios to the first checkout
  are reported, and the load average around the measurement.

Output: the JSON (`--out`), the markdown table printed and written next to it (same name, .md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TAG = "@@program_size "  # the child's protocol lines on stdout start with this
OP = re.compile(r'^(?:%[^=]*=\s*)?"?([a-z_]+)\.([a-z_0-9]+)')


def count_ops(text: str) -> Dict[str, int]:
    """Operations in a StableHLO module's text (one per line that starts with `dialect.op`, nested regions
    included), in all and by kind for the structural ones."""
    n, kinds = 0, {"while": 0, "case": 0, "if": 0, "call": 0}
    for line in text.splitlines():
        m = OP.match(line.strip())
        if m is None:
            continue
        n += 1
        if m.group(2) in kinds:
            kinds[m.group(2)] += 1
    return dict(ops=n, **kinds)


def lowered_size(lowered) -> dict:
    text = lowered.as_text()
    return dict(count_ops(text), text_mb=len(text) / 1e6)


# ------------------------------------------------------------------------------------------------ child
def child_main(args) -> None:
    import common  # sets up XLA flags before jax
    import jax
    import jax.numpy as jnp

    def say(kind: str, payload) -> None:
        print(TAG + kind + " " + json.dumps(payload), flush=True)

    import tqc_jax

    try:
        from tqc_jax.training import programs as program_module
    except ImportError:  # an older checkout measured with --code DIR: the flat layout before 2026-12-22
        from tqc_jax import programs as program_module
    Trainer = program_module.Trainer

    cfg = common.train_config(args.env, args.train_args)
    code = str(Path(tqc_jax.__file__).resolve().parents[1])
    out = {"code": code, "git_rev": common.git_rev(code), "header": common.header(), "env": cfg.env,
           "num_envs": cfg.loop.num_envs, "num_eval_envs": cfg.loop.num_eval_envs,
           "steps_per_chunk": cfg.loop.steps_per_chunk, "load_before": os.getloadavg()}
    trainer = Trainer(cfg)
    loop = trainer.loop
    key = jax.ShapeDtypeStruct((2,), jnp.uint32)
    carry = jax.eval_shape(loop.init, key)
    one_program = hasattr(trainer, "chunk_program")
    if one_program:
        flags = program_module.flags
        bools = [jax.ShapeDtypeStruct(f.shape, f.dtype) for f in flags(True, False)]
        programs = {"init": (jax.jit(loop.init), (key,)), "chunk": (trainer.chunk_program, (carry, *bools, key))}
    else:  # the chunk and a separate evaluation program
        programs = {"init": (jax.jit(loop.init), (key,)), "chunk": (trainer.chunk, (carry,)),
                    "evaluate": (jax.jit(loop.evaluate), (carry.agent, key))}
    out["programs"] = {}
    for name, (fn, shapes) in programs.items():
        t = time.perf_counter()
        lowered = fn.lower(*shapes)
        row = dict(lowered_size(lowered), lower_s=time.perf_counter() - t)
        if not args.no_compile:
            t = time.perf_counter()
            lowered.compile()
            row["compile_s"] = time.perf_counter() - t
        out["programs"][name] = row
        say("log", f"{name}: {row}")

    # the parts, lowered on their own
    g, n = cfg.loop.grad_updates_per_step, loop.num_envs
    obs = jax.ShapeDtypeStruct((n, loop.obs_size), jnp.float32)
    action = jax.ShapeDtypeStruct((n, loop.action_size), jnp.float32)
    tr = jax.eval_shape(loop.vec_env.step, carry.env, action)[1]
    fields = program_module.rb.FIELDS  # the buffer module, as the programs module imports it in either layout
    if hasattr(loop, "replay"):  # the replay bundle (2026-12-22 on)
        add, sample = loop.replay.add, lambda b, k: loop.replay.sample(b, k, g)
    else:  # an older checkout: the loop reached into the buffer module
        add, sample = program_module.rb.add, lambda b, k: loop.sample_batches(b, k, g)
    batches = jax.eval_shape(sample, carry.buffer, key)
    parts = {
        "env step (vectorised)": (lambda s, a: jax.vmap(loop.vec_env.env.step)(s, a), (carry.env.env, action)),
        "env reset (vectorised)": (lambda k: jax.vmap(loop.vec_env.env.reset)(jax.random.split(k, n)), (key,)),
        "policy (stochastic)": (lambda a, o, k: loop.agent.act(a, o, k), (carry.agent, obs, key)),
        "policy (deterministic)": (lambda a, o: loop.agent.act(a, o, deterministic=True), (carry.agent, obs)),
        "buffer insert": (lambda b, t: add(b, {f: getattr(t, f) for f in fields}, t.done), (carry.buffer, tr)),
        f"sampling ({g} batches)": (sample, (carry.buffer, key)),
        f"updates ({g})": (lambda a, b, k: loop.agent.update_many(a, b, k), (carry.agent, batches, key)),
    }
    out["parts"] = {}
    for name, (fn, shapes) in parts.items():
        out["parts"][name] = lowered_size(jax.jit(fn).lower(*shapes))["ops"]
    say("log", f"parts: {out['parts']}")

    if args.no_run:
        out["load_after"] = os.getloadavg()
        say("ready", out)
        return

    # a small real run: compiled, then timed on the parent's turns
    loop_cfg = dataclasses.replace(cfg.loop, num_envs=args.run_envs, steps_per_chunk=args.run_steps,
                                   batch_size=args.run_batch, grad_updates_per_step=1, learning_starts=10**9,
                                   num_eval_envs=args.run_envs, total_steps=10**9, eval_every=0)
    small = Trainer(cfg.replace(loop=loop_cfg, buffer=dataclasses.replace(cfg.buffer, capacity=args.run_capacity)))
    state = {"c": small.init()}
    t = time.perf_counter()
    compiled = small.compile(state["c"]) if one_program else small.compile(state["c"], background_eval=False)
    if not isinstance(compiled, dict):  # a compiled copy of the program (older code compiled it in place)
        small, compiled = compiled, dict(compiled.compile_times)
    out["run"] = {"num_envs": args.run_envs, "steps_per_chunk": args.run_steps, "batch_size": args.run_batch,
                  "capacity": args.run_capacity, "compile_s": compiled, "compile_wall_s": time.perf_counter() - t}
    def chunk():
        state["c"], m = small.chunk(state["c"])
        jax.block_until_ready(m)

    chunk()  # warm-up calls

    def evaluate():
        if one_program:
            state["c"], ev = small.evaluate(state["c"], 0)
        else:
            ev = small.evaluate(state["c"], 0)
        return ev

    evaluate()
    out["load_after"] = os.getloadavg()
    say("ready", out)
    for line in sys.stdin:
        what = line.strip()
        if what == "quit":
            break
        fn = {"chunk": chunk, "evaluate": evaluate}[what]
        t = time.perf_counter()
        fn()
        say("time", {"what": what, "ms": 1e3 * (time.perf_counter() - t), "load": os.getloadavg()[0]})


# ----------------------------------------------------------------------------------------------- parent
def launcher() -> List[str]:
    """The command that started this script, up to the script itself (e.g. `python tests/run_with_toys.py
    benchmarks/program_size.py`, which registers the tests' toy envs): each child is started the same way."""
    me = Path(__file__).resolve()
    argv = list(getattr(sys, "orig_argv", []))
    for i, a in enumerate(argv):
        if i and Path(a).name == me.name and Path(a).resolve() == me:
            return [sys.executable] + [str(Path(x).resolve()) if Path(x).is_file() else x for x in argv[1:i]] + [str(me)]
    return [sys.executable, str(me)]


class Child:
    def __init__(self, code: Path, argv: List[str]):
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(code)] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep)
                                                           if p and Path(p).resolve() != ROOT])
        env["TQC_JAX_COMPILE_CACHE"] = "off"
        env["JAX_ENABLE_COMPILATION_CACHE"] = "false"
        self.code = code
        self.proc = subprocess.Popen([*launcher(), "--child", *argv], env=env, stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, cwd=str(code))

    def read(self, kind: str):
        for line in self.proc.stdout:
            if not line.startswith(TAG):
                continue
            got, payload = line[len(TAG):].split(" ", 1)
            payload = json.loads(payload)
            if got == "log":
                print(f"[{self.code}] {payload}", flush=True)
                continue
            if got != kind:
                raise SystemExit(f"error: {self.code}: expected {kind}, got {got}")
            return payload
        raise SystemExit(f"error: the child for {self.code} ended (exit status {self.proc.wait()}) before '{kind}'")

    def ask(self, what: str) -> dict:
        self.proc.stdin.write(what + "\n")
        self.proc.stdin.flush()
        return self.read("time")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.write("quit\n")
            self.proc.stdin.flush()
        self.proc.wait()


def measure(codes: List[Path], child_argv: List[str], repeats: int, run: bool) -> List[dict]:
    children, results = [], []
    try:
        for code in codes:  # one at a time: the compilations do not share the CPU
            child = Child(code, child_argv)
            children.append(child)
            results.append(child.read("ready"))
            if not run:
                child.close()
        if run:
            times = [{"chunk": [], "evaluate": [], "load": []} for _ in children]
            for _ in range(repeats):
                for child, t in zip(children, times):  # interleaved: every checkout once per repeat
                    for what in ("chunk", "evaluate"):
                        got = child.ask(what)
                        t[what].append(got["ms"])
                        t["load"].append(got["load"])
            for res, t in zip(results, times):
                r = res["run"]
                r.update(chunk_ms=statistics.median(t["chunk"]), evaluate_ms=statistics.median(t["evaluate"]),
                         all_chunk_ms=t["chunk"], all_evaluate_ms=t["evaluate"], load_while_timed=t["load"])
                r["env_steps_per_s"] = r["num_envs"] * r["steps_per_chunk"] / (r["chunk_ms"] / 1e3)
            base = results[0]["run"]
            for res in results:
                res["run"]["chunk_speed_vs_first"] = base["chunk_ms"] / res["run"]["chunk_ms"]
                res["run"]["evaluate_speed_vs_first"] = base["evaluate_ms"] / res["run"]["evaluate_ms"]
    finally:
        for child in children:
            child.close()
    return results


def markdown(res: dict) -> str:
    rows = res["checkouts"]
    head = rows[0]["header"]
    lines = [f"{res['env']} preset ({rows[0]['num_envs']} envs, {rows[0]['num_eval_envs']} eval episodes, "
             f"{rows[0]['steps_per_chunk']} steps per chunk), {head['device']}, jax {head['versions']['jax']}, "
             f"{res['date']}", "",
             "| checkout | program | StableHLO ops | text MB | while / case / call | trace+lower s | compile s |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        name = r["git_rev"] or r["code"]
        total = {"ops": 0, "lower_s": 0.0, "compile_s": 0.0}
        for prog, p in r["programs"].items():
            comp = f"{p['compile_s']:.1f}" if "compile_s" in p else "-"
            lines.append(f"| {name} | {prog} | {p['ops']:,} | {p['text_mb']:.1f} | {p['while']} / {p['case']} / "
                         f"{p['call']} | {p['lower_s']:.1f} | {comp} |")
            for k in total:
                total[k] += p.get(k, 0.0)
        comp = f"{total['compile_s']:.1f}" if "compile_s" in next(iter(r["programs"].values())) else "-"
        lines.append(f"| {name} | **all** | **{total['ops']:,}** | | | **{total['lower_s']:.1f}** | **{comp}** |")
    lines += ["", "| part (lowered alone) | " + " | ".join(f"ops, {r['git_rev'] or r['code']}" for r in rows) + " |",
              "|---|" + "---|" * len(rows)]
    for part in rows[0]["parts"]:
        lines.append(f"| {part} | " + " | ".join(f"{r['parts'].get(part, 0):,}" for r in rows) + " |")
    if "run" in rows[0]:
        r0 = rows[0]["run"]
        lines += ["", f"Small real run: {r0['num_envs']} envs, {r0['steps_per_chunk']} steps per chunk, warm-up "
                  f"chunks (random actions, no updates), {r0['num_envs']} eval episodes; medians of "
                  f"{len(r0['all_chunk_ms'])} interleaved repeats", "",
                  "| checkout | compile s (all programs) | chunk ms | env steps/s | speed vs first | evaluation ms "
                  "| speed vs first | load (1 min) while timed |", "|---|---|---|---|---|---|---|---|"]
        for r in rows:
            run = r["run"]
            load = run["load_while_timed"]
            lines.append(f"| {r['git_rev'] or r['code']} | {sum(run['compile_s'].values()):.1f} | "
                         f"{run['chunk_ms']:.0f} | {run['env_steps_per_s']:,.0f} | {run['chunk_speed_vs_first']:.2f} | "
                         f"{run['evaluate_ms']:.0f} | {run['evaluate_speed_vs_first']:.2f} | "
                         f"{min(load):.1f}-{max(load):.1f} |")
    loads = ", ".join(f"{r['git_rev'] or r['code']}: {r['load_before'][0]:.1f} -> {r['load_after'][0]:.1f}"
                      for r in rows)
    lines += ["", f"Load average (1 min) before -> after each checkout's measurement: {loads}."]
    return "\n".join(lines) + "\n"


def main(argv: Optional[List[str]] = None):
    argv = sys.argv[1:] if argv is None else argv
    child = "--child" in argv
    argv = [a for a in argv if a != "--child"]
    sys.path.insert(0, str(HERE))
    import common

    own, train_args = common.split_train_args(argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="FetchPush", help="env (and its preset)")
    p.add_argument("--code", action="append", default=None,
                   help="a checkout to measure (repeatable; default: this one; '.' is this one)")
    p.add_argument("--no-compile", action="store_true", help="lower only (no XLA compile times)")
    p.add_argument("--no-run", action="store_true", help="no small real run")
    p.add_argument("--run-envs", type=int, default=32)
    p.add_argument("--run-steps", type=int, default=10)
    p.add_argument("--run-batch", type=int, default=256)
    p.add_argument("--run-capacity", type=int, default=20_000)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default=None, help="JSON results (the markdown table goes next to it, .md)")
    args = p.parse_args(own)
    args.train_args = train_args
    for name in ("run_envs", "run_steps", "run_batch", "run_capacity", "repeats"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be positive, got {getattr(args, name)}")
    if child:
        return child_main(args)
    codes = [ROOT if c in (None, ".") else Path(c).resolve() for c in (args.code or ["."])]
    for c in codes:
        if not any((c / "tqc_jax" / f).is_file() for f in ("training/programs.py", "programs.py")):
            p.error(f"--code {c}: not a tqc-jax checkout (no tqc_jax/training/programs.py, nor the flat layout's "
                    "tqc_jax/programs.py)")
    child_argv = ["--env", args.env] + [f"--{k.replace('_', '-')}={getattr(args, k)}" for k in (
        "run_envs", "run_steps", "run_batch", "run_capacity", "repeats")]
    child_argv += [f for f, on in (("--no-compile", args.no_compile), ("--no-run", args.no_run)) if on]
    child_argv += ["--", *train_args] if train_args else []
    import datetime as dt

    res = {"env": args.env, "date": dt.datetime.now().isoformat(timespec="seconds"),
           "command": common.command_line(), "train_args": train_args,
           "checkouts": measure(codes, child_argv, args.repeats, not args.no_run)}
    return common.finish(args.out, res, markdown(res))


if __name__ == "__main__":
    main()
