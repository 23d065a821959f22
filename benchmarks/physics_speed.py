"""Env steps/s of hopper, walker2d and halfcheetah under each `physics` option, in one process, side by side.

    python benchmarks/physics_speed.py --envs hopper walker2d halfcheetah --physics default playground cheap \\
        --num-envs 128 --seeds 5 --steps 1000 --repeats 5 --out physics_speed.json

The raw env step through the project's env interface, as the training program takes it: `envs.VectorEnv` of
`--num-envs` envs with auto-reset, vmapped over `--seeds` seeds (the reset's predicate reduced over the seed axis,
as `tqc_jax.training.programs` does), uniform random actions, `--steps` vector steps per jitted call (a
`lax.scan`). The envs are measured one at a time: each of an env's programs (one per option) is compiled and run
once first (its warm-up, timed apart as compile_s and left out), then the repeats go round that env's programs in
turn (repeat 1 of each, then repeat 2 of each, ...), so each option is measured under the same conditions as the
others; env steps/s is the median repeat's. `--out` is rewritten after every env: a call stopped by its time
limit keeps the envs it finished (on the H200 of 2026-12-25 each program took 42-68 s to compile and warm up, and
a call that compiled all nine first was stopped before it timed any). Beside the speed, each
program's random-policy statistics over its timed calls (mean reward per env step, episodes ended per 1,000 env
steps, all states finite) show how far the option moves the physics. `--out` writes JSON and a markdown table
(.md) with each option's speed as a multiple of the default's (`docs/ENV_LOCOMOTION.md`).
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time

import common  # noqa: F401  (sets up XLA flags before jax)
import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.locomotion import PHYSICS, check_physics
from tqc_jax.training.programs import SEED_AXIS


def make_program(env_name: str, physics: str, num_envs: int, seeds: int, steps: int):
    """(reset(key) -> carry, run(carry) -> (carry, stats)): `steps` vector steps of `seeds` x `num_envs` envs."""
    env = envs.make(env_name, **({} if physics == "default" else {"physics": physics}))
    vec = envs.VectorEnv(env, num_envs)
    step = jax.vmap(functools.partial(vec.step, axis_names=(SEED_AXIS,)), axis_name=SEED_AXIS)

    def reset(key):
        k_reset, k_act = jax.random.split(key)
        return jax.vmap(vec.reset)(jax.random.split(k_reset, seeds)), k_act

    def body(carry, _):
        vs, key = carry
        key, k_act = jax.random.split(key)
        action = jax.random.uniform(k_act, (seeds, num_envs, vec.action_size), minval=-1.0, maxval=1.0)
        vs, tr = step(vs, action)
        return (vs, key), (tr.reward.mean(), tr.done.sum(), jnp.all(jnp.isfinite(tr.next_obs)))

    def run(carry):
        carry, (reward, done, finite) = jax.lax.scan(body, carry, None, length=steps)
        # Brax's step leaves some leaves weak-typed (done, metrics) where its reset does not: cast them back, so
        # that every call takes the types of the first and the program compiles once.
        carry = jax.tree_util.tree_map(lambda x: jnp.asarray(x, x.dtype), carry)
        return carry, {"reward": reward.mean(), "episodes_ended": done.sum(), "finite": jnp.all(finite)}

    return jax.jit(reset), jax.jit(run, donate_argnums=0)


def measure(programs: dict, repeats: int) -> dict:
    """{name: (compile_s, [seconds per timed call], stats of the timed calls)}, the repeats interleaved."""
    carries, out = {}, {}
    for name, (reset, run) in programs.items():
        t0 = time.perf_counter()
        carry, stats = run(reset(jax.random.PRNGKey(0)))
        jax.block_until_ready((carry, stats))
        carries[name], out[name] = carry, (time.perf_counter() - t0, [], [])
        print(f"  {name}: compiled and warmed up in {out[name][0]:.1f} s", flush=True)
    for _ in range(repeats):
        for name, (_, run) in programs.items():
            t0 = time.perf_counter()
            carries[name], stats = run(carries[name])
            jax.block_until_ready(stats)
            out[name][1].append(time.perf_counter() - t0)
            out[name][2].append(jax.device_get(stats))
    return out


def summarise(name_parts: dict, measured: dict, args) -> dict:
    rows = {}
    per_call = args.steps * args.num_envs * args.seeds  # env steps of one timed call, summed over seeds
    for name, (compile_s, times, stats) in measured.items():
        env_name, physics = name_parts[name]
        med = statistics.median(times)
        rows[name] = {
            "env": env_name, "physics": physics, "compile_s": compile_s, "times_s": times, "median_s": med,
            "env_steps_per_s": per_call / med, "env_steps_per_s_per_seed": per_call / args.seeds / med,
            "reward_per_step": float(np.mean([s["reward"] for s in stats])),
            "episodes_ended_per_1000": 1000.0 * sum(int(s["episodes_ended"]) for s in stats) / (per_call * len(stats)),
            "finite": bool(all(bool(s["finite"]) for s in stats)),
        }
    for row in rows.values():
        base = rows.get(f"{row['env']}:default")
        row["speed_vs_default"] = row["env_steps_per_s"] / base["env_steps_per_s"] if base else None
    return rows


def markdown(rows: dict, args, device: str) -> str:
    lines = [f"Env steps/s on {device}: {args.num_envs} envs x {args.seeds} seeds vmapped, random actions, "
             f"{args.steps} vector steps per call, median of {args.repeats} interleaved repeats (warm-up excluded)\n",
             "| env | physics | env steps/s (all seeds) | per seed | x default | compile + warm-up (s) | reward / step | "
             "episodes ended / 1000 steps | finite |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows.values():
        x = f"{r['speed_vs_default']:.2f}" if r["speed_vs_default"] is not None else "n/a"
        lines.append(f"| {r['env']} | {r['physics']} | {r['env_steps_per_s']:,.0f} | {r['env_steps_per_s_per_seed']:,.0f} "
                     f"| {x} | {r['compile_s']:.1f} | {r['reward_per_step']:.3f} | {r['episodes_ended_per_1000']:.2f} | "
                     f"{'yes' if r['finite'] else '**no**'} |")
    return "\n".join(lines) + "\n"


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=["hopper", "walker2d", "halfcheetah"])
    p.add_argument("--physics", nargs="+", default=list(PHYSICS), choices=PHYSICS)
    p.add_argument("--num-envs", type=int, default=128)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--steps", type=int, default=1000, help="vector steps per timed call")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default=None, help="JSON here, the table beside it (.md); rewritten after every env")
    args = p.parse_args(argv)
    for flag in ("num_envs", "seeds", "steps", "repeats"):
        if getattr(args, flag) <= 0:
            p.error(f"--{flag.replace('_', '-')} must be positive, got {getattr(args, flag)}")
    for env_name in args.envs:
        for physics in args.physics:
            try:
                check_physics(env_name, physics)
            except ValueError as e:
                p.error(f"--envs {env_name} --physics {physics}: {e}")
    return args


def main(argv=None) -> dict:
    args = parse(argv)
    parts = {f"{e}:{ph}": (e, ph) for e in args.envs for ph in args.physics}
    print(f"{len(parts)} programs: {', '.join(parts)}", flush=True)
    head, measured, res = common.header(), {}, {}
    for env_name in args.envs:  # one env at a time, its options side by side; the files rewritten after each
        group = {name: make_program(e, ph, args.num_envs, args.seeds, args.steps)
                 for name, (e, ph) in parts.items() if e == env_name}
        measured.update(measure(group, args.repeats))
        done = {name: parts[name] for name in measured}
        rows = summarise(done, measured, args)
        res = dict(head, command=common.command_line(), git_rev=common.git_rev(), args=vars(args), results=rows,
                   envs_done=[e for e in args.envs if any(d[0] == e for d in done.values())])
        common.finish(args.out, res, markdown(rows, args, head["device"]))
    return res


if __name__ == "__main__":
    main()
