"""PointMaze throughput: env steps/s of the batched, auto-resetting env, per map and physics back end.

What is timed (all under one `jax.jit`, `steps_per_call` steps per call via `lax.scan`, buffers donated):

* ``env``: `envs.VectorEnv` (TimeLimit + auto-reset) over `num_envs` copies of
  `PointMaze_<map>` with ``physics="analytic"`` or ``"mjx"``; actions are read from a pre-drawn
  (steps_per_call, num_envs, 2) array, as a policy's outputs would be.
* ``mjx_step``: the raw rate of `jax.vmap(mjx.step)` on the same MuJoCo model (ball at random free
  positions, random controls), for reference: the floor of any MJX-based PointMaze.

Compile time (lower + compile) is reported separately; the rate is num_envs * steps_per_call / the
median wall time of `repeats` calls, each ended by `jax.block_until_ready`.

    python benchmarks/bench_point_maze.py                       # GPU defaults: 1024 4096 16384 envs
    python benchmarks/bench_point_maze.py --num-envs 64 256 --steps-per-call 20 --repeats 3 \
        --mjx-num-envs 64 --out /tmp/pm_cpu.json                 # a small CPU run

`import envs` comes first: it sets the CPU-only XLA flag MJX needs on jax 0.10 CPU, and only there.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
import warnings

import envs  # noqa: I001  (must precede any JAX computation: XLA flags)
import jax
import jax.numpy as jnp
import numpy as np

from envs.point_maze import MAZES, PHYSICS, layout, make_point_maze


def _time_calls(fn, state, args, repeats: int):
    """Compiles fn(state, *args) -> state, warms up once, then times `repeats` calls."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn, donate_argnums=0).lower(state, *args).compile()
    compile_s = time.perf_counter() - t0
    state = jax.block_until_ready(compiled(state, *args))  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        state = jax.block_until_ready(compiled(state, *args))
        times.append(time.perf_counter() - t0)
    return compile_s, times


def bench_env(maze: str, physics: str, num_envs: int, steps: int, repeats: int, seed: int) -> dict:
    venv = envs.VectorEnv(make_point_maze(maze, "sparse", physics=physics), num_envs)
    k_reset, k_act = jax.random.split(jax.random.PRNGKey(seed))
    state = jax.jit(venv.reset)(k_reset)
    actions = jax.random.uniform(k_act, (steps, num_envs, 2), minval=-1.0, maxval=1.0)

    def run(vstate, actions):
        # The carried state holds every computed quantity (obs, reward, episode return, success).
        return jax.lax.scan(lambda vs, a: (venv.step(vs, a)[0], None), vstate, actions)[0]

    compile_s, times = _time_calls(run, state, (actions,), repeats)
    return _record("env", maze, physics, num_envs, steps, compile_s, times)


def bench_mjx_step(maze: str, num_envs: int, steps: int, repeats: int, seed: int) -> dict:
    from mujoco import mjx

    from envs.point_maze.mjx_physics import MjxPhysics

    phys = MjxPhysics(layout(maze))
    model, d0 = phys.model, phys.template
    rng = np.random.default_rng(seed)
    cells = layout(maze).free_xy
    qpos = cells[rng.integers(len(cells), size=num_envs)] + rng.uniform(-0.4, 0.4, (num_envs, 2))
    ctrl = rng.uniform(-1, 1, (num_envs, 2))
    batch = jax.vmap(lambda q, c: d0.replace(qpos=q, ctrl=c))(jnp.asarray(qpos, jnp.float32), jnp.asarray(ctrl, jnp.float32))
    step = jax.vmap(mjx.step, in_axes=(None, 0))

    def run(d):
        return jax.lax.fori_loop(0, steps, lambda _, d: step(model, d), d)

    compile_s, times = _time_calls(run, batch, (), repeats)
    return _record("mjx_step", maze, "mjx", num_envs, steps, compile_s, times)


def _record(kind, maze, physics, num_envs, steps, compile_s, times) -> dict:
    median = statistics.median(times)
    return {
        "kind": kind,
        "maze": maze,
        "physics": physics,
        "num_envs": num_envs,
        "steps_per_call": steps,
        "compile_s": round(compile_s, 3),
        "median_s": median,
        "min_s": min(times),
        "repeats": len(times),
        "steps_per_s": num_envs * steps / median,
    }


def _environment() -> dict:
    dev = jax.devices()[0]
    return {
        "jax": jax.__version__,
        "python": platform.python_version(),
        "backend": jax.default_backend(),
        "device": getattr(dev, "device_kind", str(dev)),
        "device_count": jax.device_count(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "host": platform.node(),
        "cpu_count": os.cpu_count(),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mazes", nargs="+", default=list(MAZES), choices=MAZES)
    p.add_argument("--physics", nargs="+", default=list(PHYSICS), choices=PHYSICS)
    p.add_argument("--num-envs", nargs="+", type=int, default=[1024, 4096, 16384], help="env batch sizes (analytic)")
    p.add_argument(
        "--mjx-num-envs", nargs="+", type=int, default=None,
        help="batch sizes for the MJX env and raw mjx.step (default: same as --num-envs)",
    )
    p.add_argument("--steps-per-call", type=int, default=100, help="env steps per jitted call (lax.scan length)")
    p.add_argument("--mjx-steps-per-call", type=int, default=None, help="default: --steps-per-call")
    p.add_argument("--repeats", type=int, default=10, help="timed calls; the median is reported")
    p.add_argument("--no-mjx-step", action="store_true", help="skip the raw mjx.step reference")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--time-budget-s", type=float, default=None,
        help="start no new measurement after this many seconds (the rest are listed as skipped)",
    )
    p.add_argument("--out", default="bench_point_maze.json", help="JSON results path (rewritten after every measurement)")
    args = p.parse_args(argv)
    mjx_sizes = args.mjx_num_envs or args.num_envs
    mjx_steps = args.mjx_steps_per_call or args.steps_per_call
    warnings.filterwarnings("ignore", message=".*donated buffers.*")

    env_info = _environment()
    print(f"# {env_info['device']} ({env_info['backend']}), jax {env_info['jax']}, python {env_info['python']}", flush=True)
    results, skipped = [], []
    # Cheapest and most important first (the analytic env on every map), so that a run cut short by a
    # time limit still has them; the JSON is rewritten after every measurement.
    jobs = []
    if "analytic" in args.physics:
        jobs += [("env", m, "analytic", n, args.steps_per_call) for m in args.mazes for n in args.num_envs]
    if "mjx" in args.physics:
        jobs += [("env", m, "mjx", n, mjx_steps) for m in args.mazes for n in mjx_sizes]
    if not args.no_mjx_step:
        jobs += [("mjx_step", m, "mjx", n, mjx_steps) for m in args.mazes for n in mjx_sizes]

    def write():
        with open(args.out, "w") as f:
            json.dump({"environment": env_info, "args": vars(args), "results": results, "skipped": skipped}, f, indent=1)

    t_start = time.perf_counter()
    header = f"{'kind':9s} {'maze':7s} {'physics':8s} {'num_envs':>9s} {'steps/call':>10s} {'compile s':>9s} {'median ms':>10s} {'steps/s':>14s}"
    print(header)
    print("-" * len(header), flush=True)
    for kind, maze, physics, n, steps in jobs:
        if args.time_budget_s is not None and time.perf_counter() - t_start > args.time_budget_s:
            skipped.append({"kind": kind, "maze": maze, "physics": physics, "num_envs": n, "steps_per_call": steps})
            continue
        if kind == "env":
            rec = bench_env(maze, physics, n, steps, args.repeats, args.seed)
        else:
            rec = bench_mjx_step(maze, n, steps, args.repeats, args.seed)
        results.append(rec)
        print(
            f"{kind:9s} {maze:7s} {physics:8s} {n:9d} {steps:10d} {rec['compile_s']:9.2f} "
            f"{rec['median_s'] * 1e3:10.2f} {rec['steps_per_s']:14,.0f}",
            flush=True,
        )
        write()
    write()
    if skipped:
        print(f"# time budget reached: skipped {len(skipped)} measurements (listed in the JSON)")
    print(f"# wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
