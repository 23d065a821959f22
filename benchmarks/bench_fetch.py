"""Throughput of the MJX Fetch envs: env steps/s per task and batch size, next to the raw mjx.step rate.

For every task and ``num_envs`` it times, after a separate (reported) compile:

* ``env``: the training loop's view, ``VectorEnv.step`` (time limit + auto-reset) under ``jax.vmap``, with
  uniform random actions drawn on the device, ``--steps`` env steps per jitted call (``lax.scan``);
* ``mjx``: plain ``mjx.step`` of the same MJX model (no J̇v term, no contact fixes, no env logic),
  ``--steps`` x 20 substeps per call, from the envs' reset states. env-steps/s equivalent = substeps/s / 20,
  so the ratio of the two shows the env's overhead (action/mocap logic, the weld J̇v term, the contact
  fixes, Slide's object-island solve, observations, resets);
* optionally (``--substep``) our physics substep alone, to split that overhead.

Each figure is the median over ``--repeats`` calls, timed with ``jax.block_until_ready``. It prints a table
and, with ``--out``, writes the numbers (and the device, versions and arguments) as JSON.

    python benchmarks/bench_fetch.py                      # all tasks, 1024 4096 16384 envs
    python benchmarks/bench_fetch.py --tasks Push --num-envs 64 256 --repeats 3 --out /tmp/fetch.json

Three comparisons (``--what``) time variants against each other in one run, every variant compiled first and
then timed in interleaved rounds (variant A, B, C, A, B, C, ...), so that a change of the machine's load
hits all of them alike; they report ratios to the first variant:

* ``reset``: the cheap reset (`FetchEnv.reset_to`) against the full position stage (`FetchEnv.reset_to_full`):
  StableHLO op counts of ``jit(env.reset)``, of the batched reset and of the vector env's step (whose
  auto-reset traces the reset), and the time of one batched reset of ``--num-envs`` envs;
* ``substeps``: env steps/s (``VectorEnv.step``, as ``env`` above) for each ``--substeps`` value;
* ``substep-cost``: one physics substep (`FetchEnv.substep`, vmapped) of every task, and of Slide with each
  of its extras switched off (`slide_variants`): StableHLO op count and substeps/s.

Import order matters on a CPU: ``envs`` is imported before JAX computes anything, so that the XLA CPU flag
MJX needs is set when (and only when) it is safe; never set XLA_FLAGS for a GPU run.
"""

from __future__ import annotations

import argparse
import json
import platform
import re
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import envs  # noqa: E402  (sets the CPU XLA flag before any JAX computation)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from mujoco import mjx  # noqa: E402

from envs.fetch import TASKS, make_fetch  # noqa: E402
from envs.fetch import model as fm  # noqa: E402
from envs.fetch.physics import BoxBoxContacts, make_step  # noqa: E402
from envs.wrappers import VectorEnv  # noqa: E402

_OP = re.compile(r"^\s*(?:%[^=]*=\s*)?\"?(?:stablehlo|chlo)\.")


def stablehlo_ops(fn, *args) -> dict:
    """Op count (lines that are StableHLO/CHLO operations), text size and trace+lower seconds of jit(fn)(*args)."""
    t0 = time.perf_counter()
    text = jax.jit(fn).lower(*args).as_text()
    lower_s = time.perf_counter() - t0
    return {"ops": sum(1 for line in text.splitlines() if _OP.match(line)), "bytes": len(text), "lower_s": lower_s}


def interleaved(calls: dict, repeats: int) -> dict:
    """Median seconds per call of each (already compiled) zero-argument function, timed round-robin."""
    times = {name: [] for name in calls}
    for _ in range(repeats):
        for name, call in calls.items():
            t0 = time.perf_counter()
            jax.block_until_ready(call())
            times[name].append(time.perf_counter() - t0)
    return {name: {"median_s": statistics.median(t), "times_s": t} for name, t in times.items()}


def _time_calls(fn, carry, repeats):
    """Median wall time of `repeats` calls of fn(carry) -> carry (the carry is threaded through)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        carry = fn(carry)
        jax.block_until_ready(carry)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times, carry


def random_steps(env, num_envs, steps):
    """(the vector env, `run((vstate, key)) -> (vstate, key)`: `steps` vector env steps with uniform random
    actions), what the env benchmarks compile."""
    venv = VectorEnv(env, num_envs)

    def run(carry):
        vstate, key = carry

        def body(c, _):
            vs, k = c
            k, k_act = jax.random.split(k)
            actions = jax.random.uniform(k_act, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            vs, _ = venv.step(vs, actions)
            return (vs, k), None

        (vstate, key), _ = jax.lax.scan(body, (vstate, key), None, length=steps)
        return vstate, key

    return venv, run


def compile_env_steps(env, num_envs, steps, seed):
    """(compiled `steps` vector env steps with random actions, its first carry, compile seconds)."""
    venv, run = random_steps(env, num_envs, steps)
    key = jax.random.PRNGKey(seed)
    carry = (jax.jit(venv.reset)(key), key)
    jax.block_until_ready(carry)
    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(carry).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(carry))  # warm-up
    return compiled, carry, compile_s


def bench_env(env, num_envs, steps, repeats, seed):
    venv, run = random_steps(env, num_envs, steps)
    key = jax.random.PRNGKey(seed)
    vstate = jax.jit(venv.reset)(key)
    carry = (vstate, key)
    jax.block_until_ready(carry)
    t0 = time.perf_counter()
    compiled = jax.jit(run, donate_argnums=0).lower(carry).compile()
    compile_s = time.perf_counter() - t0
    carry = compiled(carry)  # warm-up
    jax.block_until_ready(carry)
    med, all_t, _ = _time_calls(compiled, carry, repeats)
    return {"compile_s": compile_s, "median_s": med, "times_s": all_t, "steps_per_s": num_envs * steps / med}


def bench_physics(env, num_envs, substeps, repeats, seed, ours: bool):
    """Raw `mjx.step` (ours=False) or our substep (ours=True) on the envs' reset data, mocap held."""
    m = env.mjx_model
    step = env.substep if ours else (lambda d: mjx.step(m, d))

    def run(data):
        return jax.lax.fori_loop(0, substeps, lambda _, d: jax.vmap(step)(d), data)

    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(seed), num_envs))
    data = states.data
    # hold the mocap where the gripper is, as an action of 0 would
    data = data.replace(
        mocap_pos=data.mocap_pos.at[:, 0].set(data.xpos[:, env.grip_body]),
        mocap_quat=data.mocap_quat.at[:, 0].set(data.xquat[:, env.grip_body] + jnp.asarray([1.0, 0.0, 1.0, 0.0])),
    )
    jax.block_until_ready(data)
    t0 = time.perf_counter()
    compiled = jax.jit(run, donate_argnums=0).lower(data).compile()
    compile_s = time.perf_counter() - t0
    data = compiled(data)
    jax.block_until_ready(data)
    med, all_t, _ = _time_calls(compiled, data, repeats)
    rate = num_envs * substeps / med
    return {
        "compile_s": compile_s,
        "median_s": med,
        "times_s": all_t,
        "substeps_per_s": rate,
        "env_step_equivalent_per_s": rate / env.n_substeps,
    }


# ---------------------------------------------------------------------------------------------------------
# Comparisons (--what reset | substeps | substep-cost)


def with_full_reset(env):
    """`env` resetting through the full position stage (`FetchEnv.reset_to_full`): the reference reset."""
    import copy

    ref = copy.copy(env)
    ref.reset = lambda key: env.reset_to_full(*env.sample_reset(key))
    return ref


def compare_reset(task, num_envs, repeats, seed, overrides, steps=0):
    """Op counts and batched-reset time of the cheap reset vs the full position stage (ratios full / cheap);
    with `steps` > 0 also the vector env's env steps/s over calls of `steps` steps (auto-resets included)."""
    env = make_fetch(task, **overrides)
    variants = {"full": with_full_reset(env), "cheap": env}
    key = jax.random.PRNGKey(seed)
    keys = jax.random.split(key, num_envs)
    row = {"task": task, "num_envs": num_envs, "variants": {}}
    calls = {}
    for name, e in variants.items():
        t0 = time.perf_counter()
        jax.block_until_ready(jax.jit(e.reset)(key))  # the cheap reset's one-time position stage included
        first_s = time.perf_counter() - t0
        venv = VectorEnv(e, num_envs)
        vstate = jax.jit(venv.reset)(key)
        actions = jnp.zeros((num_envs, 4))
        r = {
            "reset": stablehlo_ops(e.reset, key),
            "batched_reset": stablehlo_ops(jax.vmap(e.reset), keys),
            "vector_step": stablehlo_ops(venv.step, vstate, actions),
        }
        t0 = time.perf_counter()
        compiled = jax.jit(jax.vmap(e.reset)).lower(keys).compile()
        r["batched_reset"]["compile_s"] = time.perf_counter() - t0
        r["reset"]["first_call_s"] = first_s
        jax.block_until_ready(compiled(keys))
        calls[name] = (lambda c=compiled: c(keys))
        if steps:
            env_run, carry, r["env_steps_compile_s"] = compile_env_steps(e, num_envs, steps, seed)
            calls[name + ":env"] = (lambda c=env_run, x=carry: c(x))
        row["variants"][name] = r
        print(f"{task:<13} {name:<6} ops: reset {r['reset']['ops']:>6}, batched reset {r['batched_reset']['ops']:>6}, "
              f"vector step {r['vector_step']['ops']:>6}; batched reset compile {r['batched_reset']['compile_s']:.1f}s",
              flush=True)
    timed = interleaved(calls, repeats)
    for name in variants:
        row["variants"][name]["batched_reset"].update(timed[name])
        if steps:
            row["variants"][name]["env_steps"] = dict(timed[name + ":env"], steps=steps,
                                                      steps_per_s=num_envs * steps / timed[name + ":env"]["median_s"])
    full, cheap = row["variants"]["full"], row["variants"]["cheap"]
    row["ratio_full_over_cheap"] = {
        "reset_ops": full["reset"]["ops"] / cheap["reset"]["ops"],
        "batched_reset_ops": full["batched_reset"]["ops"] / cheap["batched_reset"]["ops"],
        "vector_step_ops": full["vector_step"]["ops"] / cheap["vector_step"]["ops"],
        "batched_reset_s": full["batched_reset"]["median_s"] / cheap["batched_reset"]["median_s"],
        "batched_reset_compile_s": full["batched_reset"]["compile_s"] / cheap["batched_reset"]["compile_s"],
        "first_reset_call_s": full["reset"]["first_call_s"] / cheap["reset"]["first_call_s"],
    }
    if steps:
        row["ratio_full_over_cheap"]["env_steps_s"] = full["env_steps"]["median_s"] / cheap["env_steps"]["median_s"]
    print(f"{task:<13} full/cheap: " + ", ".join(f"{k} {v:.2f}" for k, v in row["ratio_full_over_cheap"].items()),
          flush=True)
    return row


def compare_substeps(task, substeps, num_envs, steps, repeats, seed, overrides):
    """Env steps/s of the vector env at each substep count (ratios to the first)."""
    calls, row = {}, {"task": task, "num_envs": num_envs, "steps": steps, "variants": {}}
    for n in substeps:
        env = make_fetch(task, substeps=n, **overrides)
        compiled, carry, compile_s = compile_env_steps(env, num_envs, steps, seed)
        calls[n] = (lambda c=compiled, x=carry: c(x))
        row["variants"][n] = {"compile_s": compile_s}
        print(f"{task:<13} substeps {n:>2}: compiled in {compile_s:.1f}s", flush=True)
    timed = interleaved(calls, repeats)
    base = substeps[0]
    for n in substeps:
        v = row["variants"][n]
        v.update(timed[n])
        v["steps_per_s"] = num_envs * steps / v["median_s"]
        v["speedup_vs_first"] = timed[base]["median_s"] / v["median_s"]
        print(f"{task:<13} substeps {n:>2}: {v['steps_per_s']:>9,.0f} env steps/s, x{v['speedup_vs_first']:.2f} "
              f"vs {base}", flush=True)
    return row


def slide_variants(overrides):
    """Slide's substep with each of its extras switched off: (name, edited model, contact fixes, island).

    * ``full``: the env's substep (E4 puck geometry, `FootprintGate`, `ObjectIsland`);
    * ``no_island``: without the object-island re-solve;
    * ``no_gate``: without the table-top footprint gate (the plane then extends beyond the table);
    * ``no_E4``: the puck a plain prism mesh on the table box (no foot, table-top plane or hand sphere; the
      physics is then not Slide's, only its cost is of interest), no gate, no island.
    """
    from envs.fetch.physics import ObjectIsland

    it = overrides.get("solver_iterations", 4)
    ls = overrides.get("ls_iterations", 8)
    m = fm.mjx_model("Slide", it, ls)
    gate = fm.table_top_gate(m)
    island = ObjectIsland(m, fm.OBJECT_JOINT)
    box = BoxBoxContacts(m)
    out = [("full", m, [box, gate], island), ("no_island", m, [box, gate], None), ("no_gate", m, [box], island)]
    out.append(("no_E4", prism_slide_model(it, ls), None, None))
    return out


def prism_slide_model(solver_iterations, ls_iterations):
    """Slide's edited model without E4: the puck a plain 16-gon prism mesh that touches the table box and the
    hand directly (all margins 0, as MJX requires for mesh pairs). Same bodies and joints, so states copy."""
    spec = fm.mjx_spec("Slide")
    for name in (fm.PUCK_FOOT_GEOM, fm.TABLE_TOP_GEOM, fm.PUCK_HAND_GEOM):
        spec.delete(spec.geom(name))
    for pair in list(spec.pairs):
        spec.delete(pair)
    puck_body = fm.original_model("Slide").body(fm.original_model("Slide").geom(fm.OBJECT_GEOM).bodyid[0]).name
    for ex in list(spec.excludes):
        if puck_body in (ex.bodyname1, ex.bodyname2):
            spec.delete(ex)
    for geom in spec.geoms:
        geom.margin = 0.0
    model = spec.compile()
    fm.reset_mocap_welds(model)
    model.opt.iterations, model.opt.ls_iterations = solver_iterations, ls_iterations
    return model


def compare_substep_cost(tasks, num_envs, substeps, repeats, seed, overrides):
    """One vmapped physics substep per task and per Slide variant: op counts and substeps/s (ratio to Push)."""
    from mujoco import mjx as mjx_lib

    rows, calls = {}, {}
    reset_data = {}
    for task in tasks:
        env = make_fetch(task, **overrides)
        states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(seed), num_envs))
        data = states.data.replace(
            mocap_pos=states.data.mocap_pos.at[:, 0].set(states.data.xpos[:, env.grip_body]),
            mocap_quat=states.data.mocap_quat.at[:, 0].set(states.data.xquat[:, env.grip_body] + jnp.asarray(fm.ROT_CTRL)),
        )
        reset_data[task] = data
        variants = [(task, env.substep)]
        if task == "Slide":
            for name, m, fixes, island in slide_variants(overrides):
                if name == "full":
                    continue
                mx = mjx_lib.put_model(m)
                if fixes is None:
                    fixes = [BoxBoxContacts(m)]
                variants.append((f"Slide:{name}", make_step(m, mx, contact_fixes=fixes, island=island)))
        for name, step in variants:
            d = data
            if name == "Slide:no_E4":
                # same qpos layout (bodies and joints unchanged): rebuild the data on the variant's model
                m = prism_slide_model(overrides.get("solver_iterations", 4), overrides.get("ls_iterations", 8))
                d0 = mjx_lib.make_data(mjx_lib.put_model(m))
                d = jax.vmap(lambda q, v, mp, mq: d0.replace(qpos=q, qvel=v, mocap_pos=mp, mocap_quat=mq))(
                    data.qpos, data.qvel, data.mocap_pos, data.mocap_quat)

            def run(dd, step=step):
                return jax.lax.fori_loop(0, substeps, lambda _, x: jax.vmap(step)(x), dd)

            ops = stablehlo_ops(jax.vmap(step), d)
            t0 = time.perf_counter()
            compiled = jax.jit(run).lower(d).compile()
            compile_s = time.perf_counter() - t0
            d1 = compiled(d)  # warm-up; timed calls start from the stepped state (contacts active)
            jax.block_until_ready(d1)
            calls[name] = (lambda c=compiled, x=d1: c(x))
            ncon = int(d._impl.contact.dist.shape[-1]) if hasattr(d._impl, "contact") else None
            nefc = int(d._impl.efc_J.shape[-2])
            rows[name] = {"substep_ops": ops["ops"], "substep_bytes": ops["bytes"], "compile_s": compile_s,
                          "ncon": ncon, "nefc": nefc}
            print(f"{name:<16} substep ops {ops['ops']:>6}, contacts {ncon}, constraint rows {nefc}, "
                  f"compile {compile_s:.1f}s", flush=True)
    timed = interleaved(calls, repeats)
    base = "Push" if "Push" in rows else next(iter(rows))
    for name, r in rows.items():
        r.update(timed[name])
        r["substeps_per_s"] = num_envs * substeps / r["median_s"]
        r["time_ratio_to_" + base] = r["median_s"] / timed[base]["median_s"]
        r["ops_ratio_to_" + base] = r["substep_ops"] / rows[base]["substep_ops"]
        print(f"{name:<16} {r['substeps_per_s']:>9,.0f} substeps/s, time x{r['time_ratio_to_' + base]:.2f} and ops "
              f"x{r['ops_ratio_to_' + base]:.2f} of {base}", flush=True)
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    p.add_argument("--num-envs", nargs="+", type=int, default=[1024, 4096, 16384])
    p.add_argument("--steps", type=int, default=20, help="env steps per timed call (x20 substeps for mjx)")
    p.add_argument("--repeats", type=int, default=5, help="timed calls per measurement (median reported)")
    p.add_argument("--solver-iterations", type=int, default=None, help="override (env default if unset)")
    p.add_argument("--ls-iterations", type=int, default=None, help="override (env default if unset)")
    p.add_argument("--no-mjx", action="store_true", help="skip the raw mjx.step measurement")
    p.add_argument("--substep", action="store_true", help="also time our physics substep alone")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--what", choices=["throughput", "reset", "substeps", "substep-cost"], default="throughput",
                   help="throughput (default): env and mjx.step rates; or one of the comparisons above")
    p.add_argument("--substeps", nargs="+", type=int, default=[20, 10, 5],
                   help="--what substeps: the substep counts to compare (ratios to the first)")
    p.add_argument("--env-steps", type=int, default=0,
                   help="--what reset: also time the vector env over calls of this many steps (50: one auto-reset each)")
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    args = p.parse_args(argv)
    if min(args.num_envs) <= 0 or args.steps <= 0 or args.repeats <= 0:
        p.error("--num-envs, --steps and --repeats must be positive")
    for n in args.substeps:
        try:
            fm.check_substeps(n)
        except ValueError as e:
            p.error(str(e))

    overrides = {}
    if args.solver_iterations is not None:
        overrides["solver_iterations"] = args.solver_iterations
    if args.ls_iterations is not None:
        overrides["ls_iterations"] = args.ls_iterations

    dev = jax.devices()[0]
    meta = {
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
        "jax": jax.__version__,
        "python": platform.python_version(),
        "args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
    }
    try:
        import mujoco

        meta["mujoco"] = mujoco.__version__
    except Exception:  # pragma: no cover
        pass
    print(f"# device {meta['device']}, jax {meta['jax']}, mujoco {meta.get('mujoco')}", flush=True)
    if args.what != "throughput":
        import os

        meta["load_average_at_start"] = os.getloadavg()
        n = args.num_envs[0]
        if args.what == "reset":
            rows = [compare_reset(t, n, args.repeats, args.seed, overrides, steps=args.env_steps) for t in args.tasks]
        elif args.what == "substeps":
            rows = [compare_substeps(t, args.substeps, n, args.steps, args.repeats, args.seed, overrides)
                    for t in args.tasks]
        else:
            rows = compare_substep_cost(args.tasks, n, args.steps, args.repeats, args.seed, overrides)
        meta["load_average_at_end"] = os.getloadavg()
        if args.out:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps({"meta": meta, "results": rows}, indent=2, default=str))
            print(f"# wrote {args.out}")
        return rows

    rows = []
    header = (
        f"{'task':<13} {'envs':>6} {'env steps/s':>12} {'env compile':>11} "
        f"{'mjx substeps/s':>15} {'= env steps/s':>13} {'env/mjx':>7} {'mjx compile':>11}"
        + (f" {'substep env-eq/s':>16}" if args.substep else "")
    )
    print(header)
    for task in args.tasks:
        env = make_fetch(task, **overrides)
        for n in args.num_envs:
            row = {"task": task, "num_envs": n, "solver_iterations": env.solver_iterations, "ls_iterations": env.ls_iterations}
            row["env"] = bench_env(env, n, args.steps, args.repeats, args.seed)
            if not args.no_mjx:
                row["mjx_step"] = bench_physics(env, n, args.steps * env.n_substeps, args.repeats, args.seed, ours=False)
            if args.substep:
                row["substep"] = bench_physics(env, n, args.steps * env.n_substeps, args.repeats, args.seed, ours=True)
            rows.append(row)
            e = row["env"]
            line = f"{task:<13} {n:>6} {e['steps_per_s']:>12,.0f} {e['compile_s']:>10.1f}s"
            if "mjx_step" in row:
                r = row["mjx_step"]
                ratio = e["steps_per_s"] / r["env_step_equivalent_per_s"]
                line += f" {r['substeps_per_s']:>15,.0f} {r['env_step_equivalent_per_s']:>13,.0f} {ratio:>7.2f} {r['compile_s']:>10.1f}s"
            else:
                line += f" {'-':>15} {'-':>13} {'-':>7} {'-':>11}"
            if "substep" in row:
                line += f" {row['substep']['env_step_equivalent_per_s']:>16,.0f}"
            print(line, flush=True)
            if args.out:  # keep partial results if a later size runs out of memory
                args.out.parent.mkdir(parents=True, exist_ok=True)
                args.out.write_text(json.dumps({"meta": meta, "results": rows}, indent=2))
    if args.out:
        print(f"# wrote {args.out}")
    return rows


if __name__ == "__main__":
    main()
