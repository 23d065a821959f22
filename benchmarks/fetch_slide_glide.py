"""FetchSlide's free glide: the puck launched across the table with the hand away, in our MJX env and the original.

From the setup state, the puck is placed at `--start` and given a horizontal velocity (speed v, heading psi)
and the hand is held still (zero actions); the puck then slides on friction alone for 50 env steps (2 s).
Runs the same initial states in our env (MJX), in the original ``FetchSlide-v4`` (C MuJoCo) and in C MuJoCo
on our edited model (100/50 iterations), and reports per glide the travel, the speed after each env step,
the mean deceleration while sliding (m/s^2; Coulomb with friction 0.1: mu g = 0.98 along a pyramid edge), the
heading change and where the puck ended (on the table or on the floor: the table's edge).

    python benchmarks/fetch_slide_glide.py --out docs/results/fetch/slide_glide_cpu.json
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402
from envs.fetch import model as fm  # noqa: E402
from envs.fetch.original import load_state, original_env  # noqa: E402

T = 50
OBJ, OBJ_VEL, GRIP_VEL = slice(3, 6), slice(14, 17), slice(20, 23)


def initial_states(env, starts, velocities):
    """qpos/qvel (n, nq/nv) of the setup state with the puck at `starts` (n, 2) moving at `velocities` (n, 2)."""
    m = env.mj_model
    jnt = m.joint(fm.OBJECT_JOINT)
    qa, va = int(jnt.qposadr[0]), int(jnt.dofadr[0])
    s0 = jax.jit(jax.vmap(env.reset_to))(jnp.asarray(starts, jnp.float32), jnp.zeros((len(starts), 3), jnp.float32))
    qpos = np.asarray(s0.data.qpos, np.float64)
    qvel = np.asarray(s0.data.qvel, np.float64).copy()
    qvel[:, va:va + 2] = velocities
    return s0, qpos, qvel, va


def mjx_glides(env, s0, qvel):
    data = s0.data.replace(qvel=jnp.asarray(qvel, s0.data.qvel.dtype))
    state = s0.replace(data=data)

    def one(s):
        def body(s, _):
            s = env.step(s, jnp.zeros(4))
            return s, s.obs["observation"]

        return jax.lax.scan(body, s, None, length=T)

    _, obs = jax.jit(jax.vmap(one))(state)
    return np.asarray(obs)


def c_glides(qpos, qvel, model=None):
    orig = original_env("Slide")
    if model is not None:
        fm.reset_mocap_welds(model)
        orig.model, orig.data = model, mujoco.MjData(model)
    out = []
    for q, v in zip(qpos, qvel):
        load_state(orig, q, v, np.zeros(3))
        out.append([orig.step(np.zeros(4, np.float32))[0]["observation"] for _ in range(T)])
    return np.array(out)


def stats(obs, start, v0):
    puck = obs[:, :, OBJ]
    vel = (obs[:, :, OBJ_VEL] + obs[:, :, GRIP_VEL]) / 0.04
    speed = np.linalg.norm(vel[..., :2], axis=-1)
    d = puck[:, -1, :2] - start
    travel = np.linalg.norm(d, axis=-1)
    # mean deceleration while sliding: (v0 - v(t)) / t over the steps where the puck still moves > 0.1 m/s
    decel = []
    for i in range(len(obs)):
        moving = np.nonzero(speed[i] > 0.1)[0]
        t = moving[-1] if len(moving) else 0
        decel.append((np.linalg.norm(v0[i]) - speed[i, t]) / (0.04 * (t + 1)))
    return {"travel": travel, "decel": np.array(decel), "heading_deg": np.degrees(np.arctan2(d[:, 1], d[:, 0])),
            "final_z": puck[:, -1, 2], "speed": speed}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--speeds", type=float, nargs="+", default=[0.5, 1.0, 1.5])
    p.add_argument("--headings", type=float, nargs="+", default=[0.0, 15.0, 30.0, 45.0, -20.0])
    p.add_argument("--start", type=float, nargs=2, default=[1.15, 0.75])
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    env = envs.make("FetchSlide")
    grid = list(itertools.product(args.speeds, args.headings))
    starts = np.array([args.start] * len(grid))
    v0 = np.array([[v * np.cos(np.radians(h)), v * np.sin(np.radians(h))] for v, h in grid])
    s0, qpos, qvel, _ = initial_states(env, starts, v0)
    runs = {"mjx": mjx_glides(env, s0, qvel), "orig": c_glides(qpos, qvel),
            "c_edited_100": c_glides(qpos, qvel, fm.mjx_model("Slide", 100, 50))}
    res = {"grid": [{"speed": v, "heading_deg": h} for v, h in grid], "start": args.start, "runs": {}}
    st = {k: stats(o, starts, v0) for k, o in runs.items()}
    print(f"{'v0':>4} {'psi':>5} | " + " | ".join(f"{k:^33}" for k in runs))
    print(f"{'':>10} | " + " | ".join(f"{'travel':>8} {'decel':>7} {'head':>6} {'z_end':>6}" for _ in runs))
    for i, (v, h) in enumerate(grid):
        print(f"{v:>4.1f} {h:>5.0f} | " + " | ".join(
            f"{st[k]['travel'][i]:>8.4f} {st[k]['decel'][i]:>7.4f} {st[k]['heading_deg'][i]:>6.2f} {st[k]['final_z'][i]:>6.3f}"
            for k in runs))
    for k in runs:
        res["runs"][k] = {n: a.tolist() for n, a in st[k].items()}
        on = (st["orig"]["final_z"] > 0.39) & (st[k]["final_z"] > 0.39)
        rel = st[k]["travel"][on] / st["orig"]["travel"][on] - 1
        res["runs"][k]["travel_rel_diff_on_table"] = {"mean": float(rel.mean()), "max_abs": float(np.abs(rel).max())}
        print(f"{k}: travel vs original on the table, relative: mean {rel.mean():+.4f}, max |.| {np.abs(rel).max():.4f}; "
              f"off the table: {int((st[k]['final_z'] < 0.39).sum())} (original {int((st['orig']['final_z'] < 0.39).sum())})")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    main()
