"""The measured effect of two MJX-side choices of the Fetch envs, against the original (C MuJoCo) env.

1. The weld J̇v term (`envs.fetch.physics`): FetchReach under random actions with our substep and with plain
   ``mjx.step`` (which lacks the term), gripper position error vs the original after each env step.
2. Solver iterations: FetchPush under the scripted push (`envs.fetch.scripted`) at several
   (solver, line-search) iteration counts: the final object position error vs the original, next to C MuJoCo's
   own spread when the object starts 1 mm away (the chaos yardstick), and the success rates.

3. Substeps (``--sections substeps``, the env's ``substeps`` option): for each task and ``--substeps`` value,
   the fidelity tests themselves (tests/test_fetch_env.py, imported): their run (`compute_run`, their keys,
   B random-action and B scripted episodes, the original from the same states) with the env built at that
   substep count, and their per-task gates (reset, trajectories, scripted episodes, rewards) called on it:
   pass or fail, every measured value with its bound, and the scripted expert's final success in our env
   and in the original with its binomial standard error.

Every variant is one jitted ``vmap(scan(step))`` over ``--episodes`` episodes from our reset states; on a CPU
each compile takes 30-90 s. Results go to stdout and, with ``--out``, JSON.

    python benchmarks/fetch_mjx_ablation.py --episodes 16 --out docs/results/fetch/mjx_ablation_cpu.json
    python benchmarks/fetch_mjx_ablation.py --sections substeps --tasks Push --substeps 20 10 5 \
        --out docs/results/fetch/substeps_fidelity_cpu.json
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import envs  # noqa: E402,F401  (sets the CPU XLA flag MJX needs, only where safe)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

from envs.fetch import TASKS, make_fetch  # noqa: E402
from envs.fetch import model as fm  # noqa: E402
from envs.fetch.original import original_env, run_episode  # noqa: E402
from envs.fetch.scripted import scripted_policy  # noqa: E402

T = 50
SECTIONS = ("jdotv", "iterations", "substeps")


def _rollout(env, scripted):
    def one(state, actions):
        def body(s, xs):
            t, a = xs
            if scripted:
                a = scripted_policy(jnp, s.obs["observation"], s.obs["desired_goal"], t, env.task)
            s = env.step(s, a)
            return s, s.obs

        return jax.lax.scan(body, state, (jnp.arange(T), actions))[1]

    return jax.jit(jax.vmap(one))


def _orig_episode(orig, task, qpos, qvel, goal, actions, shift=0.0):
    """The original's observations after each of T steps (scripted when `actions` is None) and final success;
    `shift` moves the object in x at the start (C MuJoCo's own sensitivity)."""
    qpos = np.array(qpos, np.float64)
    if shift:
        qpos[orig.model.joint("object0:joint").qposadr[0]] += shift
    obs, _, successes = run_episode(orig, task, qpos, qvel, goal, actions, steps=T)
    return obs[1:], successes[-1]


def run_variant(task, episodes, scripted, seed, plain_mjx=False, **overrides):
    env = make_fetch(task, **overrides)
    if plain_mjx:
        env.substep = lambda d: mjx.step(env.mjx_model, d)
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    s0 = jax.jit(jax.vmap(env.reset))(keys)
    actions = jax.random.uniform(jax.random.PRNGKey(seed + 1), (episodes, T, 4), minval=-1.0, maxval=1.0)
    t0 = time.perf_counter()
    obs = jax.device_get(_rollout(env, scripted)(s0, actions))
    wall = time.perf_counter() - t0
    return env, s0, np.asarray(actions), obs, wall


def fidelity_measure():
    """tests/test_fetch_env.py as a module: the fidelity tests' rollout, error measure and tolerances."""
    import importlib

    tests = str(Path(__file__).resolve().parents[1] / "tests")
    if tests not in sys.path:
        sys.path.insert(0, tests)
    return importlib.import_module("test_fetch_env")


GATES = ("test_reset_observation_matches_original", "test_trajectories_track_original",
         "test_scripted_contact_rich_episodes", "test_rewards_and_success_match_original_away_from_threshold")
_REPORT = re.compile(r"^fidelity (.*): (\S+) \(bound (\S+), margin")


def substeps_fidelity(task, substeps, out=None, save=lambda: None):
    """Section 3 for one task: {substeps: measures}. The fidelity tests' own run (`compute_run`: their keys,
    their B random-action and B scripted episodes, the original's runs from the same states) with the env
    built at each substep count, then their per-task gates called on it; every ``fidelity ...`` line they
    print is recorded with its bound, and whether each gate passes."""
    import contextlib
    import io

    tfe = fidelity_measure()
    out = {} if out is None else out
    for ns in substeps:
        tfe.make_fetch = lambda t, _ns=ns, **kw: make_fetch(t, substeps=_ns, **kw)
        t0 = time.perf_counter()
        run = tfe.compute_run(task)
        wall = time.perf_counter() - t0
        row = {"gates": {}, "measures": {}, "compute_run_s": wall, "times": run["times"]}
        for gate in GATES:
            buf = io.StringIO()
            try:
                with contextlib.redirect_stdout(buf):
                    getattr(tfe, gate)(run)
                row["gates"][gate] = "pass"
            except AssertionError as e:
                row["gates"][gate] = "FAIL: " + (str(e).splitlines() or ["(an assert without a message)"])[0][:200]
            for line in buf.getvalue().splitlines():
                m = _REPORT.match(line.strip())
                if m:
                    row["measures"][m.group(1)] = {"value": float(m.group(2)), "bound": float(m.group(3))}
        succ_ours = np.asarray(run["scripted_success_ours"], float)
        succ_orig = np.array([s for _, s in run["scripted_orig"]], float)
        n = len(succ_ours)
        row.update(
            scripted_episodes=n,
            scripted_success_ours=float(succ_ours.mean()),
            scripted_success_original=float(succ_orig.mean()),
            scripted_success_se_ours=float(np.sqrt(succ_ours.mean() * (1 - succ_ours.mean()) / n)),
            scripted_success_se_original=float(np.sqrt(succ_orig.mean() * (1 - succ_orig.mean()) / n)),
            scripted_success_agree=float(np.mean(succ_ours == succ_orig)),
        )
        out[ns] = row
        save()
        failed = [g for g, v in row["gates"].items() if v != "pass"]
        print(f"{task:<13} substeps {ns:>2}: gates {'all pass' if not failed else 'FAIL ' + str(failed)}; "
              f"scripted success ours {row['scripted_success_ours']:.3f} original "
              f"{row['scripted_success_original']:.3f} (n={n}) [{wall:.0f}s]", flush=True)
        for label, m in row["measures"].items():
            print(f"    {label}: {m['value']:.3g} (bound {m['bound']:.3g})", flush=True)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sections", nargs="+", choices=SECTIONS, default=["jdotv", "iterations"],
                   help="which comparisons to run (substeps: section 3, not run by default)")
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--iterations", nargs="+", default=["4/8", "16/16", "100/50"],
                   help="solver/line-search iteration pairs for the Push comparison")
    p.add_argument("--tasks", nargs="+", choices=list(TASKS), default=list(TASKS), help="tasks of section 3")
    p.add_argument("--substeps", nargs="+", type=int, default=[20, 10, 5], help="substep counts of section 3")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if args.episodes <= 0:
        p.error(f"--episodes must be positive, got {args.episodes}")
    for n in args.substeps:
        try:
            fm.check_substeps(n)
        except ValueError as e:
            p.error(str(e))
    results = {"jax": jax.__version__, "mujoco": mujoco.__version__, "device": str(jax.devices()[0]),
               "episodes": args.episodes, "seed": args.seed, "sections": args.sections}
    if "substeps" in args.sections:
        import os

        results["load_average_at_start"] = os.getloadavg()
        results["substeps"] = {}
        for task in args.tasks:
            results["substeps"][task] = {}
            substeps_fidelity(task, args.substeps, out=results["substeps"][task], save=lambda: _write(args.out, results))
        results["load_average_at_end"] = os.getloadavg()
    if "jdotv" in args.sections:
        reach_jdotv(args, results)
    if "iterations" in args.sections:
        push_iterations(args, results)
    _write(args.out, results)
    return results


def _write(out, results):
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(results, indent=2, default=str))


def reach_jdotv(args, results):
    # 1. J̇v term on Reach.
    orig = original_env("Reach")
    reach = {}
    for name, plain in (("ours (with J̇v)", False), ("plain mjx.step", True)):
        env, s0, acts, obs, wall = run_variant("Reach", args.episodes, False, args.seed, plain_mjx=plain)
        q0, v0, g = (np.asarray(x) for x in (s0.data.qpos, s0.data.qvel, s0.obs["desired_goal"]))
        errs = []
        for b in range(args.episodes):
            o_obs, _ = _orig_episode(orig, "Reach", q0[b], v0[b], g[b], acts[b])
            theirs = np.stack([o["observation"][:3] for o in o_obs])
            errs.append(np.linalg.norm(obs["observation"][b, :, :3] - theirs, axis=-1))
        errs = np.array(errs)  # (episodes, T)
        reach[name] = {"grip_err_after_1_step_median": float(np.median(errs[:, 0])),
                       "grip_err_after_10_steps_median": float(np.median(errs[:, 9])),
                       "grip_err_final_median": float(np.median(errs[:, -1])),
                       "grip_err_max": float(errs.max()), "compile_and_run_s": wall}
        print(f"Reach random, {name:<16}: gripper error median after 1 / 10 / 50 steps "
              f"{np.median(errs[:, 0]):.2e} / {np.median(errs[:, 9]):.2e} / {np.median(errs[:, -1]):.2e} m, "
              f"max {errs.max():.2e} m", flush=True)
    results["reach_jdotv"] = reach


def push_iterations(args, results):
    # 2. Solver iterations on Push (scripted).
    orig = original_env("Push")
    push = {}
    shift_done = None
    for pair in args.iterations:
        it, ls = (int(x) for x in pair.split("/"))
        env, s0, acts, obs, wall = run_variant("Push", args.episodes, True, args.seed, solver_iterations=it,
                                               ls_iterations=ls)
        q0, v0, g = (np.asarray(x) for x in (s0.data.qpos, s0.data.qvel, s0.obs["desired_goal"]))
        err, succ_o, succ_ours, spread = [], [], [], []
        for b in range(args.episodes):
            o_obs, so = _orig_episode(orig, "Push", q0[b], v0[b], g[b], None)
            err.append(np.linalg.norm(obs["achieved_goal"][b, -1] - o_obs[-1]["achieved_goal"]))
            succ_o.append(so)
            succ_ours.append(float(np.linalg.norm(obs["achieved_goal"][b, -1] - g[b]) < 0.05))
            if shift_done is None:
                s_obs, _ = _orig_episode(orig, "Push", q0[b], v0[b], g[b], None, shift=1e-3)
                spread.append(np.linalg.norm(s_obs[-1]["achieved_goal"] - o_obs[-1]["achieved_goal"]))
        if shift_done is None:
            shift_done = float(np.median(spread))
        push[pair] = {"obj_final_err_median": float(np.median(err)), "obj_final_err_max": float(np.max(err)),
                      "success_ours": float(np.mean(succ_ours)), "success_original": float(np.mean(succ_o)),
                      "compile_and_run_s": wall}
        print(f"Push scripted, iterations {pair:<7}: object final error median {np.median(err):.4f} max "
              f"{np.max(err):.4f} m; success ours {np.mean(succ_ours):.2f} original {np.mean(succ_o):.2f}; "
              f"C spread under a 1 mm shift, median {shift_done:.4f} m", flush=True)
    results["push_iterations"] = push
    results["push_c_spread_1mm_median"] = shift_done


if __name__ == "__main__":
    main()
