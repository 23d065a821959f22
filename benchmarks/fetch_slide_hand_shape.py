"""Which shape the hand must meet: FetchSlide policy actions replayed in C MuJoCo with the hand-puck pairs'
puck geom made a sphere, a capsule or the cylinder itself, against the original ``FetchSlide-v4``.

C MuJoCo has box-cylinder collision, MJX does not; here, with C alone (float64, the original's 100 / 50
iterations), the hand-puck geom of our edited model (E4) is swapped and everything else kept (foot, table-top
plane, prism). The actions are those of a recorded episode set (`fetch_slide_transfer.py
--save-trajectories`: the MJX run's actions and start states), replayed open-loop from the same start
states. Reported per shape, against the original with the same actions: the struck puck's direction and
displacement over the 10 steps after the first touch, and the final puck position error; and the same for
the original with the puck moved 1 mm (C MuJoCo's own sensitivity, the floor of any comparison).

    python benchmarks/fetch_slide_hand_shape.py --trajectories RUN.npz --episodes 150 --out docs/results/fetch/slide_transfer/hand_shape_c.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from envs.fetch import model as fm  # noqa: E402
from envs.fetch.original import load_state, original_env  # noqa: E402

T = 50
SHAPES = {
    "sphere": (mujoco.mjtGeom.mjGEOM_SPHERE, lambda r, h: [r, 0.0, 0.0]),
    "capsule": (mujoco.mjtGeom.mjGEOM_CAPSULE, lambda r, h: [r, h, 0.0]),
    "cylinder": (mujoco.mjtGeom.mjGEOM_CYLINDER, lambda r, h: [r, h, 0.0]),
}


def edited_model(shape: str) -> mujoco.MjModel:
    spec = fm.mjx_spec("Slide")
    geom = spec.geom(fm.PUCK_HAND_GEOM)
    cyl = fm.original_model("Slide").geom(fm.OBJECT_GEOM)
    kind, size = SHAPES[shape]
    geom.type = kind
    geom.size = size(float(cyl.size[0]), float(cyl.size[1]))
    model = spec.compile()
    model.opt.iterations, model.opt.ls_iterations = fm.ORIGINAL_SOLVER_ITERATIONS, fm.ORIGINAL_LS_ITERATIONS
    return model


def replay(qpos, qvel, goal, actions, model=None, shift=0.0):
    env = original_env("Slide")
    if model is not None:
        fm.reset_mocap_welds(model)
        env.model, env.data = model, mujoco.MjData(model)
    adr = env.model.joint(fm.OBJECT_JOINT).qposadr[0]
    out = []
    for q, v, g, acts in zip(qpos, qvel, goal, actions):
        q = q.copy()
        q[adr] += shift
        o = load_state(env, q, v, g)
        obs = [o["observation"]]
        for a in acts:
            o, *_ = env.step(np.asarray(a, np.float32))
            obs.append(o["observation"])
        out.append(obs)
    return np.array(out)


def compare(obs, ref, goal):
    puck = ref[:, :, 3:6]
    t0 = (np.linalg.norm(puck - puck[:, :1], axis=-1) > 1e-3).argmax(1)
    turn, ratio = [], []
    for i in range(len(obs)):
        s, e = t0[i], min(t0[i] + 10, T)
        da, dr = obs[i, e, 3:5] - obs[i, s - 1, 3:5], ref[i, e, 3:5] - ref[i, s - 1, 3:5]
        if min(np.linalg.norm(da), np.linalg.norm(dr)) < 0.05:
            continue
        ang = np.degrees(np.arctan2(da[1], da[0]) - np.arctan2(dr[1], dr[0]))
        turn.append((ang + 180) % 360 - 180)
        ratio.append(np.linalg.norm(da) / np.linalg.norm(dr))
    turn, ratio = np.abs(np.array(turn)), np.array(ratio)
    final = np.linalg.norm(obs[:, -1, 3:5] - ref[:, -1, 3:5], axis=-1)
    return {
        "strikes": int(len(turn)),
        "direction_diff_deg_median": float(np.median(turn)), "direction_diff_deg_p90": float(np.percentile(turn, 90)),
        "displacement_ratio_median": float(np.median(ratio)), "displacement_ratio_p10": float(np.percentile(ratio, 10)),
        "displacement_ratio_p90": float(np.percentile(ratio, 90)),
        "final_puck_err_median_m": float(np.median(final)),
        "success_with_these_actions": float(np.mean(np.linalg.norm(obs[:, -1, 3:6] - goal, axis=-1) < 0.05)),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trajectories", type=Path, required=True, help="a fetch_slide_transfer.py --save-trajectories file")
    p.add_argument("--episodes", type=int, default=150)
    p.add_argument("--shapes", nargs="+", default=list(SHAPES), choices=list(SHAPES))
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    z = np.load(args.trajectories)
    n = args.episodes
    qpos, qvel, goal, actions = (z[f"mjx_{k}"][:n] for k in ("qpos", "qvel", "goal", "actions"))
    ref = replay(qpos, qvel, goal, actions)
    res = {"trajectories": str(args.trajectories), "episodes": int(len(qpos)), "mujoco": mujoco.__version__,
           "rows": {"original": compare(ref, ref, goal), "original+1mm": compare(replay(qpos, qvel, goal, actions, shift=1e-3), ref, goal)}}
    for shape in args.shapes:
        res["rows"][f"edited, hand meets a {shape}"] = compare(replay(qpos, qvel, goal, actions, edited_model(shape)), ref, goal)
    for name, row in res["rows"].items():
        print(f"{name:<32} " + " ".join(f"{k}={v:.3g}" for k, v in row.items()), flush=True)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    main()
