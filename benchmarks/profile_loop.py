"""Where one training chunk's time goes: each part of the loop jitted on its own, timed, against the whole chunk.

    python benchmarks/profile_loop.py --env FetchPush --out results/profile_FetchPush.json     # the preset's sizes
    python benchmarks/profile_loop.py --env FetchPush --num-envs 64 --batch-size 256 --updates 2 --steps 5 \\
        --eval-envs 8 --capacity 20000 --repeats 2                                            # CPU-sized
    python benchmarks/profile_loop.py --env FetchPush --trace /tmp/trace       # also a jax.profiler trace
    python benchmarks/profile_loop.py --env ENV ... -- --agent.compute-dtype bfloat16   # any train.py flag after --

The config is the env's preset (`tqc_jax/config/presets.py`, exactly what `scripts/train.py --env ENV` trains;
train.py flags after ``--`` change it), with `--num-envs`, `--batch-size`, `--updates` (G, updates per vector
step), `--steps` (K, vector steps per chunk), `--eval-envs` and `--capacity` overriding it, and
learning_starts = 0 so that every iteration updates. Parts, each its own jitted program over the state of
a real run (after `--fill` chunks filled the buffer), timed over what one chunk does:

* ``env``: `vec_env.step` x K (uniform random actions: the policy's forward pass is not in it);
* ``insert``: `loop.replay.add` x K of one vector step's transitions (buffer donated, in place);
* ``sampling``: `loop.replay.sample` x K (G x B transitions per call, HER relabeling for goal envs);
* ``updates``: `agent.update_many` x K on pre-sampled batches (G updates each);
* ``chunk``: the whole chunk (`Trainer.chunk_program` without its evaluation: the above plus acting, the
  normaliser, the scan and its idle evaluation iterations);
  ``rest`` = chunk - (env + insert + sampling + updates): acting, normaliser, metrics, and any overlap;
* ``evaluate``: the same program with training off and evaluation on (num_eval_envs deterministic episodes;
  compiled with the chunk), and its share per chunk at the preset's eval_every;
* ``host``: the driver's work between chunks (`program.env_steps`, `program.split_metrics`,
  `ChunkReport.metrics/finish`, one logger-like row as JSON), and ``logger``: one real `RunLogger.log`
  (JSONL, CSV, TensorBoard) into a temporary directory. The driver waits for each chunk (env_steps reads
  the step counter) before this work, so it adds to the wall-clock.

Every part is compiled ahead of time (lower + compile, timed: the compile column), then called once as a
warm-up and `--repeats` times, each ending with `jax.block_until_ready`; the median is reported. Output:
the JSON (`--out`), and the markdown table printed and written next to it (same name, .md).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Dict, List, Optional

import common  # sets up XLA flags before jax
import jax
import jax.numpy as jnp

from tqc_jax.data import buffer as rb
from tqc_jax.training.driver import ChunkReport
from tqc_jax.core.obs import flat_obs
from tqc_jax.training.programs import Trainer, flags

IN_CHUNK = ("env", "insert", "sampling", "updates")


def copy_tree(tree):
    return jax.tree_util.tree_map(jnp.copy, tree)


def compile_timed(fn, *args, donate: tuple = ()):
    """(compiled, seconds): `jax.jit(fn, donate_argnums=donate).lower(*args).compile()`."""
    t = time.perf_counter()
    compiled = jax.jit(fn, donate_argnums=donate).lower(*args).compile()
    return compiled, time.perf_counter() - t


def median_ms(call: Callable[[], object], repeats: int, warmup: int = 1) -> Dict[str, object]:
    for _ in range(warmup):
        jax.block_until_ready(call())
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(call())
        times.append(1e3 * (time.perf_counter() - t))
    return {"ms": statistics.median(times), "all_ms": times}


def train_config(args):
    cfg = common.train_config(args.env, args.train_args, fixed=(
        "--loop.learning-starts", "--loop.num-envs", "--num-envs", "--loop.batch-size", "--loop.grad-updates-per-step",
        "--loop.steps-per-chunk", "--loop.num-eval-envs", "--buffer.capacity"))
    loop = dataclasses.replace(cfg.loop, learning_starts=0, **{
        k: v for k, v in (("num_envs", args.num_envs), ("batch_size", args.batch_size),
                          ("grad_updates_per_step", args.updates), ("steps_per_chunk", args.steps),
                          ("num_eval_envs", args.eval_envs)) if v is not None})
    buffer = cfg.buffer if args.capacity is None else dataclasses.replace(cfg.buffer, capacity=args.capacity)
    loop = dataclasses.replace(loop, total_steps=max(loop.total_steps, loop.num_envs * loop.steps_per_chunk * 4))
    return cfg.replace(loop=loop, buffer=buffer)


def programs(loop, carry):
    """The parts as pure functions, with the arguments to compile them for (see the module docstring)."""
    lc = loop.cfg.loop
    k, g = lc.steps_per_chunk, lc.grad_updates_per_step
    key = jax.random.PRNGKey(123)

    def env_k(env_state, key):
        def body(c, kk):
            actions = jax.random.uniform(kk, (loop.num_envs, loop.action_size), minval=-1.0, maxval=1.0)
            return loop.vec_env.step(c, actions)[0], None

        return jax.lax.scan(body, env_state, jax.random.split(key, k))[0]

    def insert_k(buf, record, done):
        return jax.lax.fori_loop(0, k, lambda i, b: loop.replay.add(b, record, done), buf)

    def sample_k(buf, key):  # every output is consumed, so none of the sampling is optimised away
        def body(acc, kk):
            batches = loop.replay.sample(buf, kk, g)
            return acc + sum(jnp.sum(x.astype(jnp.float32)) for x in jax.tree_util.tree_leaves(batches)), None

        return jax.lax.scan(body, jnp.zeros(()), jax.random.split(key, k))[0]

    def updates_k(agent, batches, key):
        def body(a, kk):
            return loop.agent.update_many(a, batches, kk)[0], None

        return jax.lax.scan(body, agent, jax.random.split(key, k))[0]

    tr = jax.eval_shape(loop.vec_env.step, carry.env, jnp.zeros((loop.num_envs, loop.action_size)))[1]
    record = {f: getattr(tr, f) for f in rb.FIELDS}
    batches = jax.eval_shape(lambda b, kk: loop.replay.sample(b, kk, g), carry.buffer, key)
    return {  # name: (fn, example args, donated args)
        "chunk": (loop.chunk, (carry, *flags(True, False), key), (0,)),
        "env": (env_k, (carry.env, key), (0,)),
        "insert": (insert_k, (carry.buffer, record, tr.done), (0,)),
        "sampling": (sample_k, (carry.buffer, key), ()),
        "updates": (updates_k, (carry.agent, batches, key), (0,)),
    }


def profile(args) -> dict:
    cfg = train_config(args)
    lc = cfg.loop
    k, g = lc.steps_per_chunk, lc.grad_updates_per_step
    trainer = Trainer(cfg)
    loop = trainer.loop
    trainer.check_fits()
    say = (lambda line: print(line, flush=True))
    say(f"{cfg.env}: {lc.num_envs} envs, batch {lc.batch_size}, G {g}, K {k}, {lc.num_eval_envs} eval envs; "
        f"{trainer.loop.plan.describe()}")
    carry = trainer.init()
    compiled, parts = {}, {}
    for name, (fn, example, donate) in programs(loop, carry).items():
        compiled[name], seconds = compile_timed(fn, *example, donate=donate)
        parts[name] = {"compile_s": seconds}
        say(f"{name}: compiled in {seconds:.1f} s")
    info = {"env": cfg.env, "num_envs": lc.num_envs, "batch_size": lc.batch_size, "updates_per_step": g,
            "steps_per_chunk": k, "num_eval_envs": lc.num_eval_envs, "eval_every": lc.eval_every,
            "buffer": trainer.loop.plan.describe(), "agent": dataclasses.asdict(cfg.agent)}
    if args.compile_only:
        return dict(info, parts=parts, compile_only=True)

    # The whole chunk first: it also fills the buffer the parts then work on.
    holder = {"c": carry}
    no_eval_key = jax.random.PRNGKey(123)

    def run_chunk():
        holder["c"], holder["m"], _ = compiled["chunk"](holder["c"], *flags(True, False), no_eval_key)
        return holder["m"]

    for _ in range(args.fill):
        jax.block_until_ready(run_chunk())
    parts["chunk"].update(median_ms(run_chunk, args.repeats, warmup=0), calls_per_chunk=1)
    say(f"chunk: {parts['chunk']['ms']:.2f} ms")
    carry = holder["c"]
    key = jax.random.PRNGKey(123)

    def timed(name, donated, rest, calls):
        """Times compiled[name](state, *rest), the state (its first argument) donated and replaced each call."""
        h = {"s": donated}

        def call():
            out = compiled[name](h["s"], *rest)
            if name in ("env", "insert", "updates"):  # their first argument is donated
                h["s"] = out
            return out

        parts[name].update(median_ms(call, args.repeats), calls_per_chunk=calls)
        say(f"{name}: {parts[name]['ms']:.2f} ms")

    timed("env", copy_tree(carry.env), (key,), k)
    _, tr = jax.jit(loop.vec_env.step)(copy_tree(carry.env), jnp.zeros((loop.num_envs, loop.action_size)))
    timed("insert", copy_tree(carry.buffer), ({f: getattr(tr, f) for f in rb.FIELDS}, tr.done), k)
    timed("sampling", carry.buffer, (key,), k)
    batches = jax.jit(loop.replay.sample, static_argnums=2)(carry.buffer, key, g)
    timed("updates", copy_tree(carry.agent), (batches, key), k)
    eval_key = jax.random.PRNGKey(7)
    per_chunk = min(1.0, loop.env_steps_per_chunk / lc.eval_every) if lc.eval_every else 0.0  # at most one per chunk

    def run_eval():  # the chunk's program, training off: the carry comes back unchanged
        holder["c"], _, ev = compiled["chunk"](holder["c"], *flags(False, True), eval_key)
        return ev

    parts["evaluate"] = dict(median_ms(run_eval, args.repeats), calls_per_chunk=per_chunk, compile_s=None)
    say(f"evaluate: {parts['evaluate']['ms']:.2f} ms")
    carry = holder["c"]

    # host: what the driver does between chunks, on the last chunk's metrics.
    metrics = holder["m"]
    report = ChunkReport(loop.agent.metric_shapes(), lc.eval_every, 0, loop.total_env_steps)

    def host():
        step = trainer.env_steps(carry)
        ms = [report.metrics(m, step) for m in trainer.split_metrics(metrics)]
        for m in ms:
            report.finish(m, step)
            json.dumps(dict(m, step=step, time=time.time()))
        return None

    parts["host"] = dict(median_ms(host, args.repeats), calls_per_chunk=1, compile_s=None)
    from tqc_jax.run.logger import RunLogger

    with tempfile.TemporaryDirectory() as tmp:
        logger = RunLogger(Path(tmp), {"profile": True}, tensorboard=True)
        row = [report.metrics(m, 0) for m in trainer.split_metrics(metrics)][0]
        counter = {"step": 0}

        def log():
            counter["step"] += 1
            logger.log(counter["step"], row)

        parts["logger"] = dict(median_ms(log, args.repeats), calls_per_chunk=1, compile_s=None)
        logger.close()
    say(f"host: {parts['host']['ms']:.3f} ms, logger {parts['logger']['ms']:.3f} ms")

    trace_error = None
    if args.trace:
        Path(args.trace).mkdir(parents=True, exist_ok=True)
        try:
            with jax.profiler.trace(args.trace):
                jax.block_until_ready(run_chunk())
                jax.block_until_ready(run_eval())
            say(f"trace of one chunk and one evaluation: {args.trace}")
        except Exception as e:  # noqa: BLE001 - a profiler that cannot start must not lose the timings
            trace_error = f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"
            say(f"no trace: {trace_error}")

    chunk_ms = parts["chunk"]["ms"]
    parts["rest"] = {"ms": chunk_ms - sum(parts[p]["ms"] for p in IN_CHUNK), "calls_per_chunk": 1, "compile_s": None}
    for name, p in parts.items():
        p["ms_per_chunk"] = p["ms"] if name in IN_CHUNK + ("chunk", "rest") else p["ms"] * p["calls_per_chunk"]
        p["share_of_chunk"] = p["ms_per_chunk"] / chunk_ms
    env_steps = loop.env_steps_per_chunk
    return dict(info, parts=parts, compile_only=False, trace=args.trace, trace_error=trace_error,
                chunk_env_steps_per_s=env_steps / (chunk_ms / 1e3),
                chunk_updates_per_s=k * g / (chunk_ms / 1e3),
                env_only_env_steps_per_s=env_steps / (parts["env"]["ms"] / 1e3),
                updates_only_updates_per_s=k * g / (parts["updates"]["ms"] / 1e3))


def use_compile_times(res: dict, path: str) -> None:
    """Replaces the compile column by the (uncached) compile times of an earlier --compile-only run of the same
    configuration (this run's own, cache loads when that run filled a persistent cache, are kept as load_s)."""
    earlier = json.loads(Path(path).read_text())
    keys = ("env", "num_envs", "batch_size", "updates_per_step", "steps_per_chunk", "num_eval_envs", "agent")
    diff = [k for k in keys if earlier.get(k) != json.loads(json.dumps(res.get(k)))]
    if diff:
        raise SystemExit(f"error: --compile-from {path} profiled another configuration ({', '.join(diff)} differ)")
    for name, p in res["parts"].items():
        if p.get("compile_s") is not None and name in earlier["parts"]:
            p["load_s"] = p["compile_s"]
            p["compile_s"] = earlier["parts"][name]["compile_s"]
    res["compile_from"] = {"file": str(path), "date": earlier.get("date"), "command": earlier.get("command")}


ROWS = ("env", "insert", "sampling", "updates", "rest", "chunk", "evaluate", "host", "logger")


def markdown(res: dict) -> str:
    lines = [f"{res['env']}: {res['num_envs']} envs, batch {res['batch_size']}, G {res['updates_per_step']}, "
             f"K {res['steps_per_chunk']}, {res['num_eval_envs']} eval episodes every {res['eval_every']:,} env steps "
             f"({res['device']}, jax {res['versions']['jax']}, {res['date']})", "",
             "| part | ms per call | calls per chunk | ms per chunk | share of the chunk | "
             + ("compile s (uncached, from --compile-from) |" if res.get("compile_from") else "compile s |"),
             "|---|---|---|---|---|---|"]
    for name in ROWS:
        p = res["parts"][name]
        calls = p["calls_per_chunk"]
        per_call = p["ms"] / calls if name in IN_CHUNK and calls else p["ms"]
        calls_txt = f"{calls:.3g}" if isinstance(calls, float) else str(calls)
        comp = "-" if p["compile_s"] is None else f"{p['compile_s']:.1f}"
        lines.append(f"| {name} | {per_call:,.3f} | {calls_txt} | {p['ms_per_chunk']:,.2f} | {p['share_of_chunk']:.1%} | {comp} |")
    lines += ["", f"chunk: {res['chunk_env_steps_per_s']:,.0f} env steps/s, {res['chunk_updates_per_s']:,.1f} updates/s; "
              f"env alone {res['env_only_env_steps_per_s']:,.0f} env steps/s; updates alone "
              f"{res['updates_only_updates_per_s']:,.1f} updates/s"]
    return "\n".join(lines) + "\n"


def main(argv: Optional[List[str]] = None):
    argv = sys.argv[1:] if argv is None else argv
    own, train_args = common.split_train_args(argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="FetchPush", help="env (and its preset)")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--updates", type=int, default=None, help="G: updates per vector step")
    p.add_argument("--steps", type=int, default=None, help="K: vector steps per chunk")
    p.add_argument("--eval-envs", type=int, default=None, help="episodes per evaluation")
    p.add_argument("--capacity", type=int, default=None, help="replay buffer transitions")
    p.add_argument("--fill", type=int, default=2, help="chunks run before timing (warm-up; they fill the buffer)")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--compile-only", action="store_true",
                   help="compile every part (timed) and stop: fills a persistent compilation cache for a later run")
    p.add_argument("--compile-from", default=None,
                   help="report the compile times of this earlier --compile-only JSON of the same configuration")
    p.add_argument("--trace", default=None, help="write a jax.profiler trace of one chunk and one evaluation here")
    p.add_argument("--out", default=None, help="JSON results (the markdown table goes next to it, .md)")
    args = p.parse_args(own)
    args.train_args = train_args
    if args.compile_only and (args.trace or args.compile_from):
        p.error("--compile-only times nothing: it takes neither --trace nor --compile-from")
    for name in ("num_envs", "batch_size", "updates", "steps", "eval_envs", "capacity", "repeats", "fill"):
        v = getattr(args, name)
        if v is not None and v < (0 if name == "fill" else 1):
            p.error(f"--{name.replace('_', '-')} must be {'non-negative' if name == 'fill' else 'positive'}, got {v}")
    res = dict(common.header(), command=common.command_line(), train_args=train_args)
    res.update(profile(args))
    if res["compile_only"]:
        print(json.dumps({n: round(p["compile_s"], 2) for n, p in res["parts"].items()}), flush=True)
        common.write(args.out, res)
        return res
    if args.compile_from:
        use_compile_times(res, args.compile_from)
    return common.finish(args.out, res, markdown(res))


if __name__ == "__main__":
    main()
