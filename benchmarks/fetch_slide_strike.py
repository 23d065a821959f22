"""FetchSlide's strike response: where a puck goes when the closed hand hits it, in our MJX env and in the original.

A grid of controlled strikes from the setup state: the puck placed `--ahead` in front of the gripper (+x) at
a lateral offset b (the impact parameter: the puck centre's y minus the grip's), the hand first raised or
lowered by `dz`, then driven in +x at a constant action `ax` for `--strike-steps` steps, then held still. The
same action sequences run in our env (MJX), in the original ``FetchSlide-v4`` (C MuJoCo, float64) and, with
``--c-edited``, in the original's step code on our edited model (C MuJoCo at the original's 100/50
iterations: the model edits alone). Reported per strike: the puck's launch speed (its largest speed once the
hand is 7 cm away), its travel and direction after 50 steps, and the differences to the original.

    python benchmarks/fetch_slide_strike.py --out docs/results/fetch/slide_strike_cpu.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import common  # noqa: E402  (benchmarks/common.py: the results file's writer)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402
from envs.fetch import model as fm  # noqa: E402
from envs.fetch.original import load_state, original_env  # noqa: E402

T = 50
OBJ, OBJ_VEL, GRIP, GRIP_VEL = slice(3, 6), slice(14, 17), slice(0, 3), slice(20, 23)


def strike_actions(ax: float, dz_steps: int, az: float, strike_steps: int, ay: float = 0.0) -> np.ndarray:
    """(T, 4): `dz_steps` of vertical motion `az`, `strike_steps` of (ax, ay, 0), then zeros (hold)."""
    a = np.zeros((T, 4), np.float32)
    a[:dz_steps, 2] = az
    a[dz_steps:dz_steps + strike_steps, 0] = ax
    a[dz_steps:dz_steps + strike_steps, 1] = ay
    return a


def grid(args):
    rows = []
    for b, ax, dz in itertools.product(args.offsets, args.speeds, args.heights):
        # dz: the hand's height change before the strike, in 2 steps (the mocap moves 0.05 x a per step)
        az = float(np.clip(dz / (2 * fm.POS_CTRL_SCALE), -1, 1))
        rows.append(dict(b=b, ax=ax, dz=dz, actions=strike_actions(ax, 2 if dz else 0, az, args.strike_steps)))
    return rows


def mjx_runs(env, xy, goal, actions):
    reset_to = jax.jit(jax.vmap(env.reset_to))

    def one(state, acts):
        def body(s, a):
            s = env.step(s, a)
            return s, s.obs["observation"]

        return jax.lax.scan(body, state, acts)

    s0 = reset_to(jnp.asarray(xy, jnp.float32), jnp.asarray(goal, jnp.float32))
    _, obs = jax.jit(jax.vmap(one))(s0, jnp.asarray(actions))
    obs = np.concatenate([np.asarray(s0.obs["observation"])[:, None], np.asarray(obs)], 1)
    return obs, np.asarray(s0.data.qpos, np.float64), np.asarray(s0.data.qvel, np.float64)


def c_runs(qpos, qvel, goal, actions, model=None):
    orig = original_env("Slide")
    if model is not None:
        fm.reset_mocap_welds(model)
        orig.model, orig.data = model, mujoco.MjData(model)
    out = []
    for q, v, g, acts in zip(qpos, qvel, goal, actions):
        o = load_state(orig, q, v, g)
        obs = [o["observation"]]
        for a in acts:
            o, *_ = orig.step(a)
            obs.append(o["observation"])
        out.append(obs)
    return np.array(out)


def response(obs):
    """Per strike: launch speed (max puck speed once the hand is >= 7 cm away), travel and direction at T."""
    puck, grip = obs[:, :, OBJ], obs[:, :, GRIP]
    vel = (obs[:, :, OBJ_VEL] + obs[:, :, GRIP_VEL]) / 0.04
    speed = np.linalg.norm(vel[..., :2], axis=-1)
    away = np.linalg.norm(puck - grip, axis=-1) >= 0.07
    launch = np.where(away, speed, 0.0).max(1)
    d = puck[:, -1, :2] - puck[:, 0, :2]
    return {
        "launch_speed": launch,
        "travel": np.linalg.norm(d, axis=-1),
        "direction_deg": np.degrees(np.arctan2(d[:, 1], d[:, 0])),
        "final_z": puck[:, -1, 2],
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--offsets", type=float, nargs="+", default=[0.0, 0.01, 0.02, 0.025, 0.03, 0.035, 0.04])
    p.add_argument("--speeds", type=float, nargs="+", default=[0.6, 1.0])
    p.add_argument("--heights", type=float, nargs="+", default=[0.0, 0.01, 0.02])
    p.add_argument("--ahead", type=float, default=0.08)
    p.add_argument("--strike-steps", type=int, default=8)
    p.add_argument("--variant", action="append", default=[],
                   help="NAME=JSON: our env with envs.make overrides (repeatable); 'mjx' (default env) always runs")
    p.add_argument("--c-edited", action="store_true", help="also C MuJoCo on our edited model, 100/50 iterations")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)

    rows = grid(args)
    env = envs.make("FetchSlide")
    grip0 = np.asarray(env.initial_gripper_xpos)
    xy = np.array([[grip0[0] + args.ahead, grip0[1] + r["b"]] for r in rows])
    goal = np.array([[grip0[0] + 0.5, grip0[1], float(env.height_offset)]] * len(rows))
    actions = np.stack([r["actions"] for r in rows])

    results = {"grid": [{k: v for k, v in r.items() if k != "actions"} for r in rows], "runs": {}}
    obs_mjx, qpos, qvel = mjx_runs(env, xy, goal, actions)
    runs = {"orig": c_runs(qpos, qvel, goal, actions), "mjx": obs_mjx}
    if args.c_edited:
        runs["c_edited_100"] = c_runs(qpos, qvel, goal, actions, fm.mjx_model("Slide", 100, 50))
    for spec in args.variant:
        name, _, kw = spec.partition("=")
        runs[name] = mjx_runs(envs.make("FetchSlide", **json.loads(kw or "{}")), xy, goal, actions)[0]

    ref = response(runs["orig"])
    print(f"{'run':<14} {'b':>6} {'ax':>4} {'dz':>5} {'launch':>7} {'orig':>7} {'travel':>7} {'orig':>7} {'dir':>6} {'orig':>6}")
    for name, obs in runs.items():
        r = response(obs)
        results["runs"][name] = {k: v.tolist() for k, v in r.items()}
        hit = ref["travel"] > 0.02
        dl = (r["launch_speed"] - ref["launch_speed"])[hit]
        dt = (r["travel"] - ref["travel"])[hit]
        dd = (r["direction_deg"] - ref["direction_deg"])[hit]
        results["runs"][name]["summary"] = {
            "launch_diff_mean": float(dl.mean()), "launch_diff_abs_median": float(np.median(np.abs(dl))),
            "travel_diff_mean": float(dt.mean()), "travel_diff_abs_median": float(np.median(np.abs(dt))),
            "direction_diff_abs_median_deg": float(np.median(np.abs(dd))),
        }
        if name != "orig":
            for i, row in enumerate(rows):
                print(f"{name:<14} {row['b']:>6.3f} {row['ax']:>4.1f} {row['dz']:>5.3f} {r['launch_speed'][i]:>7.3f} "
                      f"{ref['launch_speed'][i]:>7.3f} {r['travel'][i]:>7.3f} {ref['travel'][i]:>7.3f} "
                      f"{r['direction_deg'][i]:>6.1f} {ref['direction_deg'][i]:>6.1f}")
        print(f"{name:<14} summary (strikes that moved the original's puck > 2 cm, n={int(hit.sum())}): "
              + " ".join(f"{k}={v:.3g}" for k, v in results["runs"][name]["summary"].items()), flush=True)
    common.write(args.out, results)
    return results


if __name__ == "__main__":
    main()
