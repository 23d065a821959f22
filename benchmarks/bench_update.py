"""Updates/s of the TQC update of a preset's networks, for each speed option of the update.

    python benchmarks/bench_update.py --env FetchPush --batches 4096 --out results/update.json        # GPU
    python benchmarks/bench_update.py --env FetchPush --batches 256 1024 --repeats 3                  # CPU
    python benchmarks/bench_update.py --env FetchPush ... -- --agent.n-quantiles 50   # train.py flags after --

The agent is the preset's (`tqc_jax/config/presets.py`; for FetchPush: 2 critics x 25 atoms, d = 2, 512x512x512
actor and critics, the env's observation and action sizes), `agent.update_many` of `--updates` G updates
per jitted call (one `lax.scan`, state donated) on synthetic batches. Variants:

* ``default``: the preset as it is (truncation "sort", compute_dtype "float32");
* ``top_k``: truncation "top_k"; ``bf16``: compute_dtype "bfloat16"; ``top_k+bf16``: both;
* ``tf32``: the default config compiled under `jax.default_matmul_precision("tensorfloat32")`;
* ``highest``: the default config under `jax.default_matmul_precision("highest")` (true float32 matmuls).

Each is compiled ahead of time (timed) and called once; then every variant is timed in `--repeats`
interleaved rounds (one call of each per round, ending with `jax.block_until_ready`; median per variant), so
that a change in the machine's load affects all variants alike. `matmul_precision` records whether a float32 matmul at the default precision
is reduced (TF32) on this device: its relative error against float64 on random 512x512 matrices, next to
those of "highest" and "tensorfloat32" (TF32 keeps 10 mantissa bits: errors ~1e-4..1e-3 instead of ~1e-7).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import sys
import time
from typing import List, Optional

import common  # sets up XLA flags before jax
import jax
import jax.numpy as jnp
import numpy as np

from tqc_jax.training.loop import Loop, make_agent
from tqc_jax.agents.common import Batch

VARIANTS = {  # name: (agent config changes, matmul precision or None)
    "default": ({}, None),
    "top_k": ({"truncation": "top_k"}, None),
    "bf16": ({"compute_dtype": "bfloat16"}, None),
    "top_k+bf16": ({"truncation": "top_k", "compute_dtype": "bfloat16"}, None),
    "tf32": ({}, "tensorfloat32"),
    "highest": ({}, "highest"),
}


def matmul_precision() -> dict:
    """Relative error of a float32 512x512 matmul against float64: at the default precision, at "highest" and
    "tensorfloat32", and of the same product with bfloat16 inputs (for scale). `default_is_reduced` says
    whether the default rounds more than 10x worse than "highest" (on Hopper: TF32 tensor cores)."""
    rng = np.random.default_rng(0)
    a, b = (rng.standard_normal((512, 512)).astype(np.float32) for _ in range(2))
    ref = a.astype(np.float64) @ b.astype(np.float64)

    def err(c):
        return float(np.linalg.norm(np.asarray(c, np.float64) - ref) / np.linalg.norm(ref))

    out = {"default": err(jax.jit(jnp.matmul)(a, b))}
    for name in ("highest", "tensorfloat32"):
        with jax.default_matmul_precision(name):
            out[name] = err(jax.jit(jnp.matmul)(a, b))
    out["bfloat16_inputs"] = err(jax.jit(lambda x, y: jnp.matmul(x.astype(jnp.bfloat16), y.astype(jnp.bfloat16),
                                                                 preferred_element_type=jnp.float32))(a, b))
    out["default_is_reduced"] = bool(out["default"] > 10 * out["highest"])
    return out


def synthetic_batches(key, g: int, batch: int, obs_size: int, act_size: int) -> Batch:
    k = jax.random.split(key, 5)
    return Batch(
        obs=jax.random.normal(k[0], (g, batch, obs_size)),
        action=jax.random.uniform(k[1], (g, batch, act_size), minval=-1, maxval=1),
        reward=-(jax.random.uniform(k[2], (g, batch)) < 0.9).astype(jnp.float32),  # sparse -1/0 like Fetch
        terminated=jnp.zeros((g, batch)),
        next_obs=jax.random.normal(k[4], (g, batch, obs_size)),
    )


def build_variant(loop: Loop, name: str, batch: int, g: int) -> dict:
    """The compiled `update_many` of one variant (`loop`: the preset's loop, for its env sizes and normaliser)."""
    changes, precision = VARIANTS[name]
    cfg = loop.cfg
    agent = make_agent(cfg.replace(agent=dataclasses.replace(cfg.agent, **changes)), loop.obs_size, loop.action_size)
    state = agent.init(jax.random.PRNGKey(0), loop.init_norm())
    batches = synthetic_batches(jax.random.PRNGKey(1), g, batch, loop.obs_size, loop.action_size)
    ctx = contextlib.nullcontext() if precision is None else jax.default_matmul_precision(precision)
    with ctx:
        t = time.perf_counter()
        fn = jax.jit(agent.update_many, donate_argnums=0).lower(state, batches, jax.random.PRNGKey(2)).compile()
        compile_s = time.perf_counter() - t
    holder = {"s": state}

    def call():
        holder["s"], m = fn(holder["s"], batches, jax.random.PRNGKey(2))
        return m

    return {"call": call, "row": {"variant": name, "batch": batch, "updates_per_call": g, "compile_s": compile_s,
                                  "obs_size": loop.obs_size, "action_size": loop.action_size,
                                  "agent_changes": changes, "matmul_precision": precision}}


def bench_batch(loop: Loop, names: List[str], batch: int, g: int, repeats: int, res: dict) -> List[dict]:
    """Every variant compiled, warmed up, then timed in interleaved rounds (one call of each per round), so
    that a change in the machine's load hits all variants alike; median per variant."""
    built = {}
    for name in names:
        try:
            built[name] = build_variant(loop, name, batch, g)
            jax.block_until_ready(built[name]["call"]())
        except Exception as e:  # noqa: BLE001 - record (e.g. out of memory) and go on with the others
            print(f"{name:11s} batch {batch:5d}: {type(e).__name__}: {str(e).splitlines()[0][:300]}", flush=True)
            res.setdefault("errors", []).append({"variant": name, "batch": batch, "error": f"{type(e).__name__}: {e}"[:1000]})
            built.pop(name, None)
    times = {name: [] for name in built}
    metrics = {}
    for _ in range(repeats):
        for name, b in built.items():
            t = time.perf_counter()
            metrics[name] = jax.block_until_ready(b["call"]())
            times[name].append(time.perf_counter() - t)
    rows = []
    for name, b in built.items():
        med = float(np.median(times[name]))
        rows.append(dict(b["row"], s_per_call=med, updates_per_s=g / med, all_s=times[name],
                         critic_loss=float(metrics[name]["critic_loss"])))
        print(f"{name:11s} batch {batch:5d}: {g / med:9.1f} updates/s (compile {b['row']['compile_s']:.1f} s)", flush=True)
    return rows


def markdown(res: dict) -> str:
    mp = res["matmul_precision"]
    lines = [f"{res['env']} networks (actor {res['actor_hidden']}, critics {res['n_critics']} x {res['critic_hidden']}, "
             f"{res['n_quantiles']} atoms, d = {res['drop_per_critic']}), {res['args']['updates']} updates per call; "
             f"{res['device']}, jax {res['versions']['jax']}, {res['date']}", "",
             "| variant | batch | updates/s | vs default | compile s |", "|---|---|---|---|---|"]
    base = {r["batch"]: r["updates_per_s"] for r in res["rows"] if r["variant"] == "default"}
    for r in res["rows"]:
        rel = f"{r['updates_per_s'] / base[r['batch']]:.2f}x" if r["batch"] in base else "-"
        lines.append(f"| {r['variant']} | {r['batch']} | {r['updates_per_s']:,.1f} | {rel} | {r['compile_s']:.1f} |")
    kind = "reduced precision (TF32-like)" if mp["default_is_reduced"] else "full float32"
    lines += ["", f"float32 matmuls at the default precision are {kind} on this device (relative error vs float64 "
              f"of a 512x512 product: default {mp['default']:.1e}, highest {mp['highest']:.1e}, tensorfloat32 "
              f"{mp['tensorfloat32']:.1e}, bfloat16 inputs {mp['bfloat16_inputs']:.1e})"]
    return "\n".join(lines) + "\n"


def main(argv: Optional[List[str]] = None):
    own, train_args = common.split_train_args(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="FetchPush", help="the preset whose networks (and env sizes) are timed")
    p.add_argument("--batches", type=int, nargs="+", default=[4096])
    p.add_argument("--updates", type=int, default=8, help="G: updates per jitted call")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default=None, help="JSON results (the markdown table goes next to it, .md)")
    args = p.parse_args(own)
    for name in ("updates", "repeats"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be positive, got {getattr(args, name)}")
    if any(b < 1 for b in args.batches):
        p.error(f"--batches must be positive, got {args.batches}")
    cfg = common.train_config(args.env, train_args)
    if cfg.algo != "tqc":
        p.error(f"bench_update times the TQC update; got --algo {cfg.algo}")
    a = cfg.agent
    res = dict(common.header(), command=common.command_line(), args=vars(args), train_args=train_args, env=cfg.env,
               actor_hidden=list(a.actor_hidden), critic_hidden=list(a.critic_hidden), n_critics=a.n_critics,
               n_quantiles=a.n_quantiles, drop_per_critic=a.drop_per_critic, rows=[])
    res["matmul_precision"] = matmul_precision()
    print(f"device: {res['device']} | jax {res['versions']['jax']} | matmul precision {res['matmul_precision']}",
          flush=True)
    loop = Loop(cfg)  # builds the env only to read its sizes
    for b in args.batches:
        res["rows"] += bench_batch(loop, args.variants, b, args.updates, args.repeats, res)
        common.write(args.out, res)
    return common.finish(args.out, res, markdown(res))


if __name__ == "__main__":
    main()
