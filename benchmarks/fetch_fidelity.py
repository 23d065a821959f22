"""What our model edits do to the Fetch physics, measured with C MuJoCo alone (no MJX, no JAX compile).

The MJX Fetch envs differ from ``Fetch*-v4`` in two separable ways: (1) the model (the collision edits of
`envs.fetch.model.MJX_EDITS` and the lowered solver iterations), and (2) the simulator (MJX in float32, with
our weld J̇v term and contact handling). The fidelity tests measure (1)+(2) together. This script isolates
(1): it runs the original env's own step logic (Gymnasium-Robotics, C MuJoCo, float64) on

* ``original``: the shipped model, solver 100 / line search 50 (the reference);
* ``edited-100``: our edited model at the original's solver iterations;
* ``edited``: our edited model at the MJX env's default iterations;
* ``original+1mm``: the shipped model with the object moved 1 mm in x at reset: C MuJoCo's own sensitivity,
  the yardstick for contact-rich (chaotic) episodes;

from the same reset states (the original's ``reset(seed=i)``), with the same random actions and with the
closed-loop `envs.fetch.scripted.scripted_policy`, and reports per task the final gripper and object position
errors against ``original`` (median and max over episodes) and the success rates.

    python benchmarks/fetch_fidelity.py --episodes 32 --out docs/results/fetch/fidelity_c.json
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import common  # noqa: E402  (benchmarks/common.py: the results file's writer)
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from envs.fetch import TASKS  # noqa: E402
from envs.fetch import model as fm  # noqa: E402
from envs.fetch.env import DEFAULT_LS_ITERATIONS, DEFAULT_SOLVER_ITERATIONS  # noqa: E402
from envs.fetch.original import original_env, run_episode  # noqa: E402

T = 50


def _with_model(env, model):
    """The env's step logic on another model with the same qpos layout."""
    assert (model.nq, model.nv, model.nu) == (env.model.nq, env.model.nv, env.model.nu)
    env.model, env.data = model, mujoco.MjData(model)
    return env


def _episode(env, task, qpos, qvel, goal, actions=None):
    """Runs one episode from a reset state; returns (grip positions (T+1,3), object positions, final success)."""
    obs, _, successes = run_episode(env, task, qpos, qvel, goal, actions, steps=T)
    return np.array([o["observation"][:3] for o in obs]), np.array([o["achieved_goal"] for o in obs]), successes[-1]


def measure(task, episodes, seed):
    base = original_env(task)
    spec = fm.task_spec(task)
    obj_adr = base.model.joint(fm.OBJECT_JOINT).qposadr[0] if spec.has_object else None
    resets = []
    for i in range(episodes):
        base.reset(seed=seed + i)
        resets.append((base.data.qpos.copy(), base.data.qvel.copy(), base.goal.copy()))
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (episodes, T, 4))

    variants = {
        "original": (fm.original_model(task), False),
        "edited-100": (fm.mjx_model(task, 100, 50), False),
        "edited": (fm.mjx_model(task, DEFAULT_SOLVER_ITERATIONS, DEFAULT_LS_ITERATIONS), False),
    }
    if spec.has_object:
        variants["original+1mm"] = (fm.original_model(task), True)
    for _, (m, _) in variants.items():
        fm.reset_mocap_welds(m)

    out = {}
    for policy in ("random", "scripted"):
        runs = {}
        for name, (model, shift) in variants.items():
            env = _with_model(original_env(task), model)
            res = []
            for i, (q, v, g) in enumerate(resets):
                q = q.copy()
                if shift:
                    q[obj_adr] += 1e-3
                res.append(_episode(env, task, q, v, g, actions[i] if policy == "random" else None))
            runs[name] = res
        ref = runs["original"]
        table = {}
        for name, res in runs.items():
            grip_err = np.array([np.linalg.norm(r[0][-1] - o[0][-1]) for r, o in zip(res, ref)])
            obj_err = np.array([np.linalg.norm(r[1][-1] - o[1][-1]) for r, o in zip(res, ref)]) if spec.has_object else None
            travel = np.array([np.linalg.norm(r[1][-1] - r[1][0]) for r in res]) if spec.has_object else None
            row = {
                "grip_final_err_median": float(np.median(grip_err)),
                "grip_final_err_max": float(grip_err.max()),
                "success": float(np.mean([r[2] for r in res])),
            }
            if spec.has_object:
                row.update(
                    obj_final_err_median=float(np.median(obj_err)),
                    obj_final_err_max=float(obj_err.max()),
                    obj_travel_mean=float(travel.mean()),
                )
            table[name] = row
        out[policy] = table
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    p.add_argument("--episodes", type=int, default=32)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    if args.episodes <= 0:
        p.error(f"--episodes must be positive, got {args.episodes}")
    results = {"mujoco": mujoco.__version__, "episodes": args.episodes, "seed": args.seed, "tasks": {}}
    print(f"# C MuJoCo {mujoco.__version__}, {args.episodes} episodes per task and policy; errors vs 'original' (m)")
    print(f"{'task':<13} {'policy':<9} {'variant':<13} {'grip med':>9} {'grip max':>9} {'obj med':>9} {'obj max':>9} "
          f"{'travel':>7} {'success':>7}")
    for task in args.tasks:
        res = measure(task, args.episodes, args.seed)
        results["tasks"][task] = res
        for policy, table in res.items():
            for name, r in table.items():
                print(f"{task:<13} {policy:<9} {name:<13} {r['grip_final_err_median']:>9.2e} {r['grip_final_err_max']:>9.2e} "
                      f"{r.get('obj_final_err_median', float('nan')):>9.2e} {r.get('obj_final_err_max', float('nan')):>9.2e} "
                      f"{r.get('obj_travel_mean', float('nan')):>7.3f} {r['success']:>7.2f}", flush=True)
        common.write(args.out, results)
    return results


if __name__ == "__main__":
    main()
