"""A trained FetchSlide policy in our MJX env and in the original ``FetchSlide-v4``, from the same start states.

For each of ``--episodes`` reset states (puck xy and goal drawn by our env's `sample_reset`, the same state
loaded into the original, as the fidelity tests do) it runs

* ``mjx``: the policy closed-loop in our MJX env (batched, jitted);
* ``orig``: the policy closed-loop in the original env (C MuJoCo, float64, the policy in NumPy);
* ``orig_replay``: the MJX episode's actions replayed open-loop in the original (same start state);

records the puck's position and velocity at every env step and reports success per env, where and when the
puck trajectories part, whether the puck left the table, and the glide statistics (speed decay per step while
the hand is away from the puck). ``--variant`` builds our env with other physics options (`envs.make` overrides).

    python benchmarks/fetch_slide_transfer.py --policy policies/FetchSlide --episodes 1000 \
        --out docs/results/fetch/slide_transfer_cpu.json
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402
from envs.fetch.original import load_state, original_env  # noqa: E402
from tqc_jax.run.policy import jax_policy  # noqa: E402
from tqc_jax.run.policy import load_policy  # noqa: E402

T = 50
TABLE_TOP_Z = 0.4  # the table box's top face (pos z 0.2 + half-height 0.2)
OFF_TABLE_Z = TABLE_TOP_Z - 0.01  # the puck's centre sits 0.02 above the top while it rests on it
# obs layout (generate_mujoco_observations): object velp (relative to the gripper) 14:17, grip velp 20:23
OBJ, OBJ_VEL, GRIP, GRIP_VEL = slice(3, 6), slice(14, 17), slice(0, 3), slice(20, 23)


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def mjx_rollout_fn(env, act):
    """jit(vmap) of one closed-loop episode (`act` given) or an open-loop one (`actions` given, `act` None)."""

    def one(state, actions):
        def body(s, a_given):
            a = act(jnp.concatenate([s.obs["observation"], s.obs["desired_goal"]])) if act is not None else a_given
            s = env.step(s, a)
            return s, (s.obs["observation"], a, s.info["is_success"])

        return jax.lax.scan(body, state, actions)

    return jax.jit(jax.vmap(one))


def mjx_episodes(env, act, key, n, batch, actions=None):
    """Observations (n, T+1, 25), goals (n, 3), actions (n, T, 4), success (n, T), start qpos/qvel."""
    sample = jax.jit(jax.vmap(env.sample_reset))
    reset_to = jax.jit(jax.vmap(env.reset_to))
    roll = mjx_rollout_fn(env, act)
    parts = []
    for i in range(math.ceil(n / batch)):
        keys = jax.random.split(jax.random.fold_in(key, i), batch)
        xy, goal = sample(keys)
        s0 = reset_to(xy, goal)
        acts = jnp.zeros((batch, T, 4)) if actions is None else jnp.asarray(actions[i * batch:(i + 1) * batch])
        if acts.shape[0] < batch:
            acts = jnp.concatenate([acts, jnp.zeros((batch - acts.shape[0], T, 4))])
        _, (obs, a, suc) = roll(s0, acts)
        parts.append(dict(
            obs=np.concatenate([np.asarray(s0.obs["observation"])[:, None], np.asarray(obs)], 1),
            goal=np.asarray(goal), actions=np.asarray(a), success=np.asarray(suc),
            qpos=np.asarray(s0.data.qpos, np.float64), qvel=np.asarray(s0.data.qvel, np.float64)))
    return {k: np.concatenate([p[k] for p in parts])[:n] for k in parts[0]}


def orig_episode(orig, qpos, qvel, goal, policy=None, actions=None):
    """One original episode from a given state: closed-loop `policy` or open-loop `actions`."""
    o = load_state(orig, qpos, qvel, goal)
    obs, acts, suc = [o["observation"]], [], []
    for t in range(T):
        a = policy(o) if policy is not None else np.asarray(actions[t], np.float32)
        o, _, _, _, info = orig.step(np.asarray(a, np.float32))
        obs.append(o["observation"])
        acts.append(a)
        suc.append(float(info["is_success"]))
    return np.array(obs), np.array(acts), np.array(suc)


def orig_episodes(qpos, qvel, goal, policy=None, actions=None):
    orig = original_env("Slide")
    out = [orig_episode(orig, qpos[i], qvel[i], goal[i], policy, None if actions is None else actions[i])
           for i in range(len(qpos))]
    return {"obs": np.stack([o[0] for o in out]), "actions": np.stack([o[1] for o in out]),
            "success": np.stack([o[2] for o in out])}


def touched(obs, tol=1e-3):
    """First step at which the puck has moved more than `tol` from its start (T+1 if never)."""
    moved = np.linalg.norm(obs[:, :, OBJ] - obs[:, :1, OBJ], axis=-1) > tol
    return np.where(moved.any(1), moved.argmax(1), T + 1)


def glide_stats(obs):
    """Speed per step along glides: steps where the puck moves > 0.05 m/s and is > 6 cm from the grip
    (the hand sphere's radius 2.5 cm + finger/palm half-widths), on the table; returns the per-step
    speed decrements (m/s per env step) and the speeds they occurred at."""
    vel = (obs[:, :, OBJ_VEL] + obs[:, :, GRIP_VEL]) / 0.04  # world velocity of the puck, m/s
    speed = np.linalg.norm(vel[..., :2], axis=-1)
    sep = np.linalg.norm(obs[:, :, OBJ] - obs[:, :, GRIP], axis=-1)
    on = obs[:, :, OBJ][..., 2] > OFF_TABLE_Z
    ok = (speed[:, :-1] > 0.05) & (sep[:, :-1] > 0.06) & (sep[:, 1:] > 0.06) & on[:, 1:]
    dec = (speed[:, :-1] - speed[:, 1:])[ok]
    return dec, speed[:, :-1][ok]


def summarize(name, run, ref=None):
    obs, suc = run["obs"], run["success"]
    final = suc[:, -1]
    puck = obs[:, :, OBJ]
    out = {
        "success": float(final.mean()),
        "success_stderr": float(math.sqrt(final.mean() * (1 - final.mean()) / len(final))),
        "off_table": float((puck[:, -1, 2] < OFF_TABLE_Z).mean()),
        "travel_mean": float(np.linalg.norm(puck[:, -1, :2] - puck[:, 0, :2], axis=-1).mean()),
        "first_touch_median": float(np.median(touched(obs))),
        "final_speed_mean": float(np.linalg.norm((obs[:, -1, OBJ_VEL] + obs[:, -1, GRIP_VEL])[:, :2], axis=-1).mean() / 0.04),
    }
    dec, sp = glide_stats(obs)
    if len(dec):
        out["glide_steps"] = int(len(dec))
        out["glide_decel_median"] = float(np.median(dec) / 0.04)  # m/s^2
        out["glide_decel_mean"] = float(np.mean(dec) / 0.04)
    if ref is not None:
        err = np.linalg.norm(puck - ref["obs"][:, :, OBJ], axis=-1)
        out["final_puck_err_median"] = float(np.median(err[:, -1]))
        part = err > 0.01
        out["parts_1cm_median_step"] = float(np.median(np.where(part.any(1), part.argmax(1), T + 1)))
        both = (final > 0.5) & (ref["success"][:, -1] > 0.5)
        out["both_succeed"] = float(both.mean())
        out["only_this"] = float(((final > 0.5) & ~(ref["success"][:, -1] > 0.5)).mean())
        out["only_ref"] = float((~(final > 0.5) & (ref["success"][:, -1] > 0.5)).mean())
    print(f"{name:<12} " + " ".join(f"{k}={v:.4g}" for k, v in out.items()), flush=True)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", type=Path, required=True)
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--batch", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--variant", default="{}", help="JSON dict of envs.make overrides for our env")
    p.add_argument("--no-replay", action="store_true", help="skip the open-loop replay in the original")
    p.add_argument("--save-trajectories", type=Path, default=None, help="write every run's arrays here (.npz)")
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args(argv)
    variant = json.loads(args.variant)
    policy = load_policy(args.policy)
    env = envs.make("FetchSlide", **variant)
    act = jax_policy(policy)
    key = jax.random.PRNGKey(args.seed)

    times = {}
    t0 = time.time()
    mjx = mjx_episodes(env, act, key, args.episodes, min(args.batch, args.episodes))
    times["mjx"] = time.time() - t0
    t0 = time.time()
    orig = orig_episodes(mjx["qpos"], mjx["qvel"], mjx["goal"], policy=policy)
    times["orig"] = time.time() - t0
    runs = {"mjx": mjx, "orig": orig}
    if not args.no_replay:
        t0 = time.time()
        runs["orig_replay"] = orig_episodes(mjx["qpos"], mjx["qvel"], mjx["goal"], actions=mjx["actions"])
        times["orig_replay"] = time.time() - t0

    res = {
        "policy": str(args.policy), "episodes": args.episodes, "seed": args.seed, "variant": variant,
        "cpu": cpu_name(), "jax": jax.__version__, "mujoco": mujoco.__version__, "times_s": times,
        "runs": {},
    }
    res["runs"]["mjx"] = summarize("mjx", mjx, orig)
    res["runs"]["orig"] = summarize("orig", orig)
    if "orig_replay" in runs:
        res["runs"]["orig_replay"] = summarize("orig_replay", runs["orig_replay"], mjx)
    res["ratio_orig_over_mjx"] = res["runs"]["orig"]["success"] / max(res["runs"]["mjx"]["success"], 1e-9)
    print(f"ratio orig/mjx = {res['ratio_orig_over_mjx']:.3f}  times {times}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=2))
    if args.save_trajectories:
        args.save_trajectories.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(args.save_trajectories, **{f"{r}_{k}": v for r, d in runs.items() for k, v in d.items()})
    return res


if __name__ == "__main__":
    main()
