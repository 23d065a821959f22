"""TQC core throughput: updates/s of the default update, and env steps/s of the whole training loop.

    python benchmarks/bench_core.py --out results/core.json                       # GPU defaults
    python benchmarks/bench_core.py --batches 256 --envs halfcheetah --num-envs 64 256 --chunk 5   # CPU

* updates/s: `TQC.update_many` (G updates per call, one `lax.scan`) with the default TQCConfig (N=25,
  N_c=3, d=2, 256x256) at each batch size, synthetic inputs of the env's sizes.
* loop env steps/s: one jitted chunk of the real loop (vector env step + buffer insert + G updates at the
  given batch) after warm-up; also the env alone (vector step + auto-reset, random actions) and the
  update alone at the same sizes, so the loop's overhead is visible: loop / (env-only + update-only).
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import common  # noqa: F401  (sets up XLA flags before jax)
import jax
import jax.numpy as jnp

import envs
from tqc_jax.config import BufferConfig, LoopConfig, TQCConfig, TrainConfig
from tqc_jax.agents.common import Batch
from tqc_jax.agents.tqc import TQC
from tqc_jax.training.programs import Trainer


def bench_updates(obs_size: int, act_size: int, batch: int, g: int, repeats: int) -> dict:
    agent = TQC(TQCConfig(), obs_size, act_size)
    state = agent.init(jax.random.PRNGKey(0))
    k = jax.random.split(jax.random.PRNGKey(1), 5)
    batches = Batch(
        obs=jax.random.normal(k[0], (g, batch, obs_size)),
        action=jax.random.uniform(k[1], (g, batch, act_size), minval=-1, maxval=1),
        reward=jax.random.normal(k[2], (g, batch)),
        terminated=(jax.random.uniform(k[3], (g, batch)) < 0.01).astype(jnp.float32),
        next_obs=jax.random.normal(k[4], (g, batch, obs_size)),
    )
    fn = jax.jit(agent.update_many, donate_argnums=0)
    holder = {"s": state}

    def call():
        holder["s"], m = fn(holder["s"], batches, jax.random.PRNGKey(2))
        return m

    first, med, _ = common.time_fn(call, repeats)
    return {"batch": batch, "updates_per_call": g, "compile_s": first, "s_per_call": med, "updates_per_s": g / med}


def bench_env_only(env_name: str, n: int, k: int, repeats: int) -> dict:
    vec = envs.VectorEnv(envs.make(env_name), n)
    a = vec.action_size

    def run(vs, key):
        def body(c, _):
            vs, key = c
            key, ka = jax.random.split(key)
            vs, tr = vec.step(vs, jax.random.uniform(ka, (n, a), minval=-1, maxval=1))
            return (vs, key), tr.reward.mean()

        (vs, key), r = jax.lax.scan(body, (vs, key), None, length=k)
        return vs, key

    fn = jax.jit(run, donate_argnums=0)
    holder = {"vs": jax.jit(vec.reset)(jax.random.PRNGKey(0)), "key": jax.random.PRNGKey(1)}

    def call():
        holder["vs"], holder["key"] = fn(holder["vs"], holder["key"])
        return holder["vs"]

    first, med, _ = common.time_fn(call, repeats)
    return {"compile_s": first, "env_steps_per_s": k * n / med}


def bench_loop(env_name: str, n: int, k: int, batch: int, g: int, repeats: int) -> dict:
    cfg = TrainConfig(
        env=env_name,
        agent=TQCConfig(),
        buffer=BufferConfig(capacity=max(1_000_000, n * 4 * k), max_memory_fraction=0.6),
        loop=LoopConfig(num_envs=n, total_steps=n * k * (repeats + 2), learning_starts=0, batch_size=batch,
                        grad_updates_per_step=g, steps_per_chunk=k, eval_every=0),
    )
    trainer = Trainer(cfg)
    holder = {"c": trainer.init()}

    def call():
        holder["c"], m = trainer.chunk(holder["c"])
        return m

    first, med, _ = common.time_fn(call, repeats)
    return {"compile_s": first, "env_steps_per_s": k * n / med, "updates_per_s": k * g / med,
            "buffer": trainer.loop.plan.describe()}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batches", type=int, nargs="+", default=[256, 1024, 4096])
    p.add_argument("--updates-per-call", type=int, default=8)
    p.add_argument("--envs", nargs="+", default=["halfcheetah", "ant"])
    p.add_argument("--num-envs", type=int, nargs="+", default=[256, 1024, 4096, 16384])
    p.add_argument("--loop-batch", type=int, default=4096)
    p.add_argument("--loop-updates", type=int, default=8, help="G: updates per vector step in the loop benchmark")
    p.add_argument("--chunk", type=int, default=20, help="vector steps per timed chunk")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--skip-updates", action="store_true")
    p.add_argument("--skip-loop", action="store_true")
    p.add_argument("--out", default=None)
    args = p.parse_args()

    res = dict(common.header(), args=vars(args), updates=[], loop=[])
    print(f"device: {res['device']} | jax {res['versions']['jax']} | mujoco {res['versions']['mujoco']}", flush=True)
    sizes = {}
    for name in args.envs:
        e = envs.make(name)
        sizes[name] = (int(e.observation_size), int(e.action_size))
    if not args.skip_updates:
        obs_size, act_size = sizes[args.envs[0]] if args.envs else (27, 8)
        for b in args.batches:
            r = bench_updates(obs_size, act_size, b, args.updates_per_call, args.repeats)
            r.update(obs_size=obs_size, action_size=act_size)
            res["updates"].append(r)
            print(f"update  batch {b:6d}: {r['updates_per_s']:10.1f} updates/s  (compile {r['compile_s']:.1f} s)", flush=True)
            common.write(args.out, res)
    if not args.skip_loop:
        for name in args.envs:
            for n in args.num_envs:
                row = {"env": name, "num_envs": n, "batch": args.loop_batch, "updates_per_step": args.loop_updates,
                       "chunk": args.chunk}
                try:
                    row["env_only"] = bench_env_only(name, n, args.chunk, args.repeats)
                    row["update_only"] = bench_updates(*sizes[name], args.loop_batch, args.loop_updates, args.repeats)
                    row["loop"] = bench_loop(name, n, args.chunk, args.loop_batch, args.loop_updates, args.repeats)
                    t_env = 1.0 / row["env_only"]["env_steps_per_s"] * n  # s per vector step
                    t_upd = args.loop_updates / row["update_only"]["updates_per_s"]
                    ideal = n / (t_env + t_upd)
                    row["ideal_env_steps_per_s"] = ideal
                    row["loop_over_ideal"] = row["loop"]["env_steps_per_s"] / ideal
                    print(
                        f"loop {name:12s} {n:6d} envs: {row['loop']['env_steps_per_s']:12,.0f} env steps/s "
                        f"(env alone {row['env_only']['env_steps_per_s']:12,.0f}, update alone "
                        f"{row['update_only']['updates_per_s']:8,.0f}/s, loop/ideal {row['loop_over_ideal']:.2f}; "
                        f"compile {row['loop']['compile_s']:.0f} s)",
                        flush=True,
                    )
                except Exception as e:  # noqa: BLE001 - record OOM etc. and go on with the other sizes
                    row["error"] = f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"
                    print(f"loop {name} {n}: {row['error']}", flush=True)
                res["loop"].append(row)
                common.write(args.out, res)
    common.write(args.out, res)


if __name__ == "__main__":
    main()
