"""Fetch fidelity against the original Gymnasium-Robotics ``Fetch*-v4`` envs (C MuJoCo 3.11, float64).

What is compared, and why each bound is what it is (the measured values, on two instruction sets, are in
docs/ENV_FETCH.md "Measured effects"; ``pytest -s`` prints every one as a ``fidelity ...`` line):

* Reset: our random reset states, loaded into the original env (qpos, qvel, goal, ``mj_forward``), give the
  original's observation to float32 rounding (<= 1e-5).
* Random actions, 50 steps from those states, B = 32 episodes per task. One to one while neither side's
  object has been moved by the hand and before C reports a contact our model does not have (the arm
  hitting the head: robot meshes are visual only in ours): per observation block and episode the max
  error; the median over episodes within a quarter of the block's tolerance and the 90th percentile within
  it (positions 2 mm, finger positions 4 mm, velocities x dt 1e-2, Euler angles 0.05 rad; printed next to
  what C MuJoCo alone does on our model, the yardstick). The fingers' contacts with the table
  (where the window does not end: in Push and Slide the fingers start on it) make single steps jump, so no
  single episode decides. Over whole episodes, contact included, the gripper's per-episode error: median
  over episodes <= 2 mm, and median over the episodes in which the hand moved the object <= 1 cm.
* Scripted closed-loop episodes (reach, push, strike, grasp-and-carry): Reach and PickAndPlace per episode
  (gripper <= 2 mm, object <= 5 mm, identical success); Push and Slide, chaotic in C MuJoCo itself (a
  1 mm shift of the object moves a pushed block's end point by centimetres), in distribution: median end
  point error <= 3 x C's own spread under that shift + what our model edits alone do in C, mean object
  travel within 15 %, success rates |z| < 4.
* Rewards and success: identical at every one-to-one step whose goal distance is further than 4 mm from the
  5 cm threshold; ``compute_reward``/success equal the original's on random goal pairs (sparse and dense,
  broadcasting).
* Statistics: reset distributions (n = 2048 each side) and random-policy success (per-episode fraction of
  successful steps, n = 32 each side: a sanity check, |z| < 4) agree within sampling noise.
* Robustness: every env (sparse and dense) jit-resets; 100 random steps without NaN/Inf; info keys and
  shapes identical after reset and step (the scan carry).

MJX compiles take 30-60 s per function on this CPU, so each task compiles two functions (batched reset,
batched 50-step rollout with random or scripted actions) in one module-scoped fixture; a persistent
compilation cache lets the Dense variants reuse the reset compile. Those tests are ``slow``; the smoke tier
keeps the ones without an MJX step (model, reset sampling, rewards, registry).
"""

from __future__ import annotations

import time
import warnings

import envs  # noqa: F401  (sets the CPU XLA flag before any JAX computation)
import envs.gymrobotics_compat as compat  # noqa: F401  (before gym.make; a no-op on mujoco 3.11)
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from envs.fetch import TASKS, make_fetch
from envs.fetch import model as fm
from envs.fetch.original import load_state, original_env, run_episode
from envs.fetch.scripted import scripted_policy

B = 32  # episodes per batched rollout (all fidelity pairs): enough for medians and 90th percentiles
T = 50  # steps per compiled rollout call (one episode)
N_EXTRA_CALLS = 0  # further rollout calls from fresh resets, for the random-policy statistics
N_ORIG_EPISODES = 32  # random-policy episodes of the original env
N_RESETS = 2048  # reset-distribution sample size, each side

# Tolerances. Measured values are the worst task, native (Xeon, AVX-512) / --xla_cpu_max_isa=AVX2 / SSE4_2;
# docs/ENV_FETCH.md "Measured effects" has every value and its cause.
# One to one (`comparison_steps`), per block the max error of each episode: the median over episodes must be
# within a quarter of the block's tolerance (the typical episode: float32 and solver differences), the 90th
# percentile within it (fingers hitting the table make single steps jump: no one episode decides).
POS_TOL = 2e-3  # hand and object (m): 90th pct 6.0e-4 / 5.9e-4 / 5.1e-4, median <= 2.1e-4: margin >= 2.3x
# Finger positions (m), at table impacts: 90th pct 3.1e-4 / 7.5e-4 / 1.0e-3 (PickAndPlace). C MuJoCo alone on
# our model at the env's 4/8 iterations is off by 9.8e-4 (90th pct) and 2.1e-3 (worst) there: twice the worst.
FINGER_TOL = 4e-3
VEL_TOL = 1e-2  # velocities x dt (dt = 0.04 s): 90th pct <= 2.6e-3, median <= 4.4e-4: margin >= 3.9x
ROT_TOL = 0.05  # object Euler angles (rad): <= 2.6e-5 (Slide's puck)
# The gripper over whole episodes, contact included (the hand's geometry differs: palm box, E3), median over
# episodes: <= 3.2e-4 (6.3x); median over the episodes in which the hand moved the object: <= 1.3e-3 (7.5x).
GRIP_TOL_EPISODE = POS_TOL
GRIP_TOL_TOUCHED = 1e-2
OBS_TOL_RESET = 1e-5  # a float32 state loaded into C: <= 1.8e-7
PICK_TOL = 5e-3  # scripted grasp and carry, final object position, every episode: <= 1.8e-3 (2.8x)
# Scripted push / strike: the median end-point error may exceed 3 x C's own spread by what our model edits
# alone move the end point in C MuJoCo (benchmarks/fetch_fidelity.py, 64 episodes, docs/ENV_FETCH.md
# section 3): Push 3.35 cm (edited model at the env's 4/8 iterations), Slide 6.2 cm (the puck's geometry,
# E4, at 100/50 iterations: at 4/8 C itself leaves the puck unconverged). Measured 4.1 cm vs 9.1 cm (Push,
# SSE4_2) and 4.0 cm vs 9.7 cm (Slide): margin >= 2.2x.
SCRIPTED_EXTRA = {"Push": 0.035, "Slide": 0.06}
TRAVEL_RTOL = 0.15  # scripted push / strike, mean object travel, relative (+ 5 mm): Push 8.8 mm of 4.3 cm (4.8x)
MOVED = 1e-3  # the object counts as disturbed once it is this far from where it started

warnings.filterwarnings("ignore", module="gymnasium")


# ----------------------------------------------------------------------------------------------------
# The original env (C MuJoCo)
# ----------------------------------------------------------------------------------------------------
def unmodelled_geoms(model) -> np.ndarray:
    """Per geom of the original model, whether our model lacks its contacts: the robot meshes (visual only
    in ours, edit E1 of docs/ENV_FETCH.md; the palm mesh is a box in ours, E3)."""
    return np.array([
        model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and model.body(model.geom_bodyid[g]).name.startswith("robot0:")
        for g in range(model.ngeom)
    ])


def unmodelled_contact(model, data, unmodelled) -> bool:
    """Whether C MuJoCo reports a contact of an `unmodelled_geoms` geom with anything but the floor (the
    base's floor contact is a box in ours, E2). In random episodes: the upper arm hitting the head."""
    floor = model.geom("floor0").id
    for c in data.contact[: data.ncon]:
        if floor not in (c.geom1, c.geom2) and (unmodelled[c.geom1] or unmodelled[c.geom2]):
            return True
    return False


def original_rollout(orig, task, qpos, qvel, goal, actions):
    """Observations (T+1, D), rewards, successes, goal distances and `unmodelled_contact` (T,) of the
    original env, from a given state with given actions."""
    o = load_state(orig, qpos, qvel, goal)
    geoms = unmodelled_geoms(orig.model)
    obs, rewards, successes, unmodelled = [o], [], [], []
    for a in actions:
        o, r, _, _, info = orig.step(np.asarray(a, np.float32))
        obs.append(o)
        rewards.append(r)
        successes.append(float(info["is_success"]))
        unmodelled.append(unmodelled_contact(orig.model, orig.data, geoms))
    stack = lambda k: np.stack([o[k] for o in obs])  # noqa: E731
    return {
        "observation": stack("observation"),
        "achieved_goal": stack("achieved_goal"),
        "reward": np.array(rewards),
        "is_success": np.array(successes),
        "dist": np.array([np.linalg.norm(o["achieved_goal"] - o["desired_goal"]) for o in obs[1:]]),
        "unmodelled_contact": np.array(unmodelled),
    }


def original_scripted(orig, task, qpos, qvel, goal):
    """Observations (T+1, D) and final success of the original under `scripted_policy`."""
    obs, _, successes = run_episode(orig, task, qpos, qvel, goal, None, steps=T)
    return np.stack([o["observation"] for o in obs]), float(successes[-1])


def original_random_policy(orig, n: int, seed: int):
    """Per-episode fraction of successful steps, and success at reset, of the original under random actions."""
    rng = np.random.default_rng(seed)
    frac, at_reset = [], []
    for i in range(n):
        o, _ = orig.reset(seed=seed + i)
        at_reset.append(float(orig._is_success(o["achieved_goal"], orig.goal)))
        s = [orig.step(rng.uniform(-1, 1, 4).astype(np.float32))[4]["is_success"] for _ in range(T)]
        frac.append(np.mean(s))
    return np.array(frac), np.array(at_reset)


# ----------------------------------------------------------------------------------------------------
# Ours: one compile per function per task
# ----------------------------------------------------------------------------------------------------
def _rollout_fn(env):
    """jit(vmap(scan(step))): actions from `actions`, or from `scripted_policy` where `scripted`."""

    def one(state, actions, scripted):
        def body(s, xs):
            t, a = xs
            a = jnp.where(scripted, scripted_policy(jnp, s.obs["observation"], s.obs["desired_goal"], t, env.task), a)
            s = env.step(s, a)
            return s, (s.obs, s.reward, s.info["is_success"])

        return jax.lax.scan(body, state, (jnp.arange(actions.shape[0]), actions))

    return jax.jit(jax.vmap(one, in_axes=(0, 1, 0), out_axes=(0, 1)))


def report(label: str, value: float, bound: float) -> bool:
    """Prints a measured value next to its bound (``pytest -s`` shows the lines that docs/ENV_FETCH.md
    quotes) and returns whether it holds."""
    margin = bound / value if value > 0 else float("inf")
    print(f"\nfidelity {label}: {value:.3g} (bound {bound:.3g}, margin {margin:.1f}x)", end="")
    return value <= bound


def _obs_np(obs):
    return {k: np.asarray(v) for k, v in obs.items()}


@pytest.fixture(scope="module", params=list(TASKS))
def run(request):
    """Everything the per-task tests look at, computed once per task (`compute_run`)."""
    return compute_run(request.param)


def compute_run(task: str) -> dict:
    """Our rollouts and the original's: random actions from our reset states, and scripted episodes from
    fresh ones (the original also with the object moved 1 mm: C MuJoCo's own sensitivity)."""
    times = {}
    t0 = time.time()
    env = make_fetch(task)
    times["build"] = time.time() - t0

    reset = jax.jit(jax.vmap(env.reset))
    roll = _rollout_fn(env)
    key = jax.random.PRNGKey(1234)
    k_reset, k_act, k_more = jax.random.split(key, 3)

    reset_keys = jax.random.split(k_reset, B)
    t0 = time.time()
    s0 = reset(reset_keys)
    jax.block_until_ready(s0)
    times["reset_compile"] = time.time() - t0

    acts = np.asarray(jax.random.uniform(k_act, (2 * T, B, 4), minval=-1.0, maxval=1.0))
    random, scripted = jnp.zeros(B, bool), jnp.ones(B, bool)
    t0 = time.time()
    s1, (obs1, rew1, suc1) = roll(s0, acts[:T], random)
    jax.block_until_ready(s1)
    times["rollout_compile_and_first_call"] = time.time() - t0
    t0 = time.time()
    s2, (obs2, rew2, suc2) = roll(s1, acts[T:], random)
    jax.block_until_ready(s2)
    times["rollout_call"] = time.time() - t0

    # Random-policy statistics: more episodes from fresh resets (no recompile).
    fracs = [np.asarray(suc1).mean(axis=0)]
    k_more, k_script = jax.random.split(k_more)
    for k in jax.random.split(k_more, N_EXTRA_CALLS):
        k_r, k_a = jax.random.split(k)
        sx = reset(jax.random.split(k_r, B))
        ax = jax.random.uniform(k_a, (T, B, 4), minval=-1.0, maxval=1.0)
        _, (_, _, sucx) = roll(sx, ax, random)
        fracs.append(np.asarray(sucx).mean(axis=0))

    # Scripted (contact-rich) episodes from fresh resets.
    s_sc = reset(jax.random.split(k_script, B))
    _, (obs_sc, _, suc_sc) = roll(s_sc, jnp.zeros((T, B, 4)), scripted)

    # The original from our reset states, with the same actions.
    orig = original_env(task)
    t0 = time.time()
    q0, v0 = np.asarray(s0.data.qpos), np.asarray(s0.data.qvel)
    goals = np.asarray(s0.obs["desired_goal"])
    orig_runs = [original_rollout(orig, task, q0[b], v0[b], goals[b], acts[:T, b]) for b in range(B)]
    # The yardstick for those: C MuJoCo itself on our edited model at the env's iterations (printed only).
    edited = original_env(task)
    edited.model = fm.mjx_model(task, env.solver_iterations, env.ls_iterations)
    fm.reset_mocap_welds(edited.model)
    edited.data = mujoco.MjData(edited.model)
    edited_runs = [original_rollout(edited, task, q0[b], v0[b], goals[b], acts[:T, b]) for b in range(B)]
    orig_frac, orig_at_reset = original_random_policy(orig, N_ORIG_EPISODES, seed=50_000)
    q_sc, v_sc = np.asarray(s_sc.data.qpos), np.asarray(s_sc.data.qvel)
    g_sc = np.asarray(s_sc.obs["desired_goal"])
    orig_sc = [original_scripted(orig, task, q_sc[b], v_sc[b], g_sc[b]) for b in range(B)]
    # C MuJoCo's own sensitivity: the same scripted episodes with the object moved by 1 mm.
    orig_sc_shift = []
    if fm.task_spec(task).has_object:
        for b in range(B):
            q = q_sc[b].astype(np.float64).copy()
            q[env._obj_qpos] += 1e-3
            orig_sc_shift.append(original_scripted(orig, task, q, v_sc[b], g_sc[b]))
    times["original"] = time.time() - t0

    obs1, obs2 = _obs_np(obs1), _obs_np(obs2)
    ours = {
        k: np.concatenate([np.asarray(s0.obs[k])[None], obs1[k]], axis=0)  # (T+1, B, D)
        for k in obs1
    }
    return {
        "task": task,
        "env": env,
        "orig": orig,
        "s0": s0,
        "s1": s1,
        "s2": s2,
        "ours": ours,
        "ours_more": obs2,
        "reward": np.asarray(rew1),
        "is_success": np.asarray(suc1),
        "orig_runs": orig_runs,
        "edited_runs": edited_runs,
        "frac_ours": np.concatenate(fracs),
        "frac_orig": orig_frac,
        "orig_at_reset": orig_at_reset,
        "reset_keys": reset_keys,
        "scripted_ours": np.concatenate([np.asarray(s_sc.obs["observation"])[None], np.asarray(obs_sc["observation"])]),
        "scripted_success_ours": np.asarray(suc_sc)[-1],
        "scripted_orig": orig_sc,
        "scripted_orig_shift": orig_sc_shift,
        "times": times,
    }


def _blocks(task):
    """Observation slices by meaning (see generate_mujoco_observations)."""
    if not fm.task_spec(task).has_object:
        return {"grip_pos": slice(0, 3), "gripper_state": slice(3, 5), "grip_velp": slice(5, 8), "gripper_vel": slice(8, 10)}
    return {
        "grip_pos": slice(0, 3),
        "object_pos": slice(3, 6),
        "object_rel_pos": slice(6, 9),
        "gripper_state": slice(9, 11),
        "object_rot": slice(11, 14),
        "object_velp": slice(14, 17),
        "object_velr": slice(17, 20),
        "grip_velp": slice(20, 23),
        "gripper_vel": slice(23, 25),
    }


def _errors(task, ours, theirs):
    """Per observation block, the max abs error of each episode (over steps and components) of (T+1, B, D)
    observations; Euler angles compared modulo 2 pi."""
    out = {}
    for name, sl in _blocks(task).items():
        diff = ours[..., sl] - theirs[..., sl]
        if name == "object_rot":
            diff = (diff + np.pi) % (2 * np.pi) - np.pi
        out[name] = np.abs(diff).max(axis=(0, 2))
    return out


_TOL_BY_BLOCK = {
    "grip_pos": "pos",
    "object_pos": "pos",
    "object_rel_pos": "pos",
    "gripper_state": "finger",
    "object_rot": "rot",
    "object_velp": "vel",
    "object_velr": "vel",
    "grip_velp": "vel",
    "gripper_vel": "vel",
}


# ----------------------------------------------------------------------------------------------------
# Per-task fidelity
# ----------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_reset_observation_matches_original(run):
    """Our reset state loaded into the original gives our observation (and the goal/achieved goal)."""
    ours, orig_runs = run["ours"], run["orig_runs"]
    theirs = np.stack([r["observation"][0] for r in orig_runs])
    err = float(np.abs(ours["observation"][0] - theirs).max())
    assert report(f"{run['task']} reset observation, max", err, OBS_TOL_RESET)
    ag = np.stack([r["achieved_goal"][0] for r in orig_runs])
    assert np.abs(ours["achieved_goal"][0] - ag).max() <= OBS_TOL_RESET


def _first_move(obj):
    """Per episode, the index of the first observation whose object (T+1, B, 3) is > `MOVED` from its start
    (T+1 where it never is)."""
    moved = np.linalg.norm(obj - obj[:1], axis=-1) > MOVED
    return np.where(moved.any(0), moved.argmax(0), obj.shape[0])


def comparison_steps(task, ours, orig_runs):
    """Per episode, the number of leading observations compared one to one: while neither simulation's
    object has been moved by the hand (less two steps: the first touch precedes the first millimetre of
    motion by up to two), and before C MuJoCo reports a contact our model does not have
    (`unmodelled_contact`; less one step, since contacts within a step's substeps are not seen)."""
    theirs = np.stack([r["observation"] for r in orig_runs], axis=1)
    n = np.full(theirs.shape[1], theirs.shape[0])
    if fm.task_spec(task).has_object:
        first = np.minimum(_first_move(theirs[..., 3:6]), _first_move(ours[..., 3:6]))
        n = np.where(first < theirs.shape[0], np.maximum(first - 2, 0), n)
    hit = np.stack([r["unmodelled_contact"] for r in orig_runs], axis=1)  # (T, B): after step t + 1
    return np.where(hit.any(0), np.minimum(n, hit.argmax(0)), n)


@pytest.mark.slow
def test_trajectories_track_original(run):
    """Same reset state, same 50 random actions. One to one over `comparison_steps` (before the hand moves
    the object and before an unmodelled contact): every observation block within its tolerance. Over whole
    episodes, contact included: the gripper's error per episode, median over all episodes and median over
    the episodes in which the hand moved the object (the contact part is chaotic, so no single episode
    decides; the worst is printed)."""
    task = run["task"]
    ours = run["ours"]["observation"]
    theirs = np.stack([r["observation"] for r in run["orig_runs"]], axis=1)  # (T+1, B, D)
    n = comparison_steps(task, ours, run["orig_runs"])
    window = np.arange(T + 1)[:, None] < n[None, :]
    assert window.mean() > 0.5, f"{task}: the random actions disturbed the object too early to compare"
    per_episode = _errors(task, np.where(window[..., None], ours, 0.0), np.where(window[..., None], theirs, 0.0))
    tol = {"pos": POS_TOL, "finger": FINGER_TOL, "vel": VEL_TOL, "rot": ROT_TOL}
    # C MuJoCo on our edited model vs the original, over its own one-to-one window: what the model edits and
    # the env's solver iterations alone do (the yardstick docs/ENV_FETCH.md quotes; not asserted).
    edited = np.stack([r["observation"] for r in run["edited_runs"]], axis=1)
    w_ed = np.arange(T + 1)[:, None] < comparison_steps(task, edited, run["orig_runs"])[None, :]
    yardstick = _errors(task, np.where(w_ed[..., None], edited, 0.0), np.where(w_ed[..., None], theirs, 0.0))
    print(f"\n{task}: {int(window.sum())} of {window.size} observations compared one to one", end="")
    ok = []
    for k, err in per_episode.items():
        bound = tol[_TOL_BY_BLOCK[k]]
        ok.append(report(f"{task} {k}, per-episode max, median over episodes", float(np.median(err)), bound / 4))
        ok.append(report(f"{task} {k}, per-episode max, 90th percentile", float(np.quantile(err, 0.9)), bound))
        y = yardstick[k]
        print(f"\n  {task} {k}: worst episode {err.max():.2e} (not bounded); C on our model: median "
              f"{np.median(y):.2e}, 90th percentile {np.quantile(y, 0.9):.2e}, worst {y.max():.2e}", end="")
    grip = np.linalg.norm(ours[..., :3] - theirs[..., :3], axis=-1).max(0)  # per episode, whole episode
    ok.append(report(f"{task} gripper over whole episodes, median over {B} episodes", float(np.median(grip)), GRIP_TOL_EPISODE))
    if fm.task_spec(task).has_object:
        touched = np.minimum(_first_move(theirs[..., 3:6]), _first_move(ours[..., 3:6])) <= T
        if touched.sum() >= 3:
            ok.append(report(f"{task} gripper over whole episodes, median over the {touched.sum()} where the hand moved the object",
                             float(np.median(grip[touched])), GRIP_TOL_TOUCHED))
    print(f"\n  {task} gripper over whole episodes, worst episode {grip.max():.2e} m (not bounded)", end="")
    assert all(ok), f"{task}: a trajectory statistic is above its bound (the lines above)"


@pytest.mark.slow
def test_scripted_contact_rich_episodes(run):
    """Closed-loop scripted episodes (reach, push, strike, pick and place) from B fresh reset states.

    Reach (no contact) and PickAndPlace (a firm grasp: C's own end point does not move when the object
    starts 1 mm elsewhere) are compared per episode. Pushing and striking are chaotic: in C MuJoCo a 1 mm
    shift of the object's start changes the final object position by centimetres, so ours is compared in
    distribution: the median end-point error against that spread plus what our model edits alone do in C
    (`SCRIPTED_EXTRA`), the mean object travel, and the success rate.
    """
    task = run["task"]
    ours = run["scripted_ours"]
    theirs = np.stack([o for o, _ in run["scripted_orig"]], axis=1)
    succ_theirs = np.array([s for _, s in run["scripted_orig"]])
    succ_ours = run["scripted_success_ours"]
    grip = np.linalg.norm(ours[..., :3] - theirs[..., :3], axis=-1).max(0)
    if task == "Reach":
        assert succ_theirs.all() and succ_ours.all()
        assert report("Reach scripted gripper, max over episodes", float(grip.max()), POS_TOL)
        return
    final = np.linalg.norm(ours[-1, :, 3:6] - theirs[-1, :, 3:6], axis=-1)
    travel_ours = np.linalg.norm(ours[-1, :, 3:6] - ours[0, :, 3:6], axis=-1)
    travel_theirs = np.linalg.norm(theirs[-1, :, 3:6] - theirs[0, :, 3:6], axis=-1)
    shifted = np.stack([o[-1, 3:6] for o, _ in run["scripted_orig_shift"]])
    spread = np.linalg.norm(shifted - theirs[-1, :, 3:6], axis=-1)
    print(f"\n{task} scripted: final object error median {np.median(final):.4f} max {final.max():.4f}; "
          f"C vs C(+1 mm) median {np.median(spread):.4f} max {spread.max():.4f}; travel ours "
          f"{travel_ours.mean():.3f} original {travel_theirs.mean():.3f}; success ours {succ_ours.mean():.2f} "
          f"original {succ_theirs.mean():.2f}", end="")
    if task == "PickAndPlace":
        assert report("PickAndPlace scripted final object error, max over episodes", float(final.max()), PICK_TOL)
        np.testing.assert_array_equal(succ_ours, succ_theirs)
        assert succ_theirs.mean() > 0.5  # the script does grasp and carry
        return
    ok = [
        report(f"{task} scripted final object error, median", float(np.median(final)),
               3 * float(np.median(spread)) + SCRIPTED_EXTRA[task]),
        report(f"{task} scripted mean object travel, |ours - original|", abs(travel_ours.mean() - travel_theirs.mean()),
               TRAVEL_RTOL * travel_theirs.mean() + 5e-3),
    ]
    p1, p2 = succ_ours.mean(), succ_theirs.mean()
    pool = (p1 + p2) / 2
    z = abs(p1 - p2) / np.sqrt(max(pool * (1 - pool), 1.0 / B) * 2 / B)
    ok.append(report(f"{task} scripted success rate, |z| ({p1:.2f} vs {p2:.2f})", float(z), 4.0))
    assert travel_theirs.mean() > 0.05  # the script does move the object
    assert all(ok), f"{task}: a scripted-episode statistic is above its bound (the lines above)"


@pytest.mark.slow
def test_rewards_and_success_match_original_away_from_threshold(run):
    """Identical rewards and successes at every step compared one to one (`comparison_steps`) whose goal
    distance is further than 2 x POS_TOL from the threshold: there the achieved goals agree within POS_TOL
    per axis, so the distances within sqrt(3) x POS_TOL, and both sides of the threshold are the same."""
    task, env = run["task"], run["env"]
    thr, tol = env.distance_threshold, 2 * POS_TOL
    r_orig = np.stack([r["reward"] for r in run["orig_runs"]], axis=1)
    s_orig = np.stack([r["is_success"] for r in run["orig_runs"]], axis=1)
    d_orig = np.stack([r["dist"] for r in run["orig_runs"]], axis=1)
    compared = np.arange(1, T + 1)[:, None] < comparison_steps(task, run["ours"]["observation"], run["orig_runs"])[None, :]
    clear = (np.abs(d_orig - thr) > tol) & compared
    assert clear.mean() > 0.5
    np.testing.assert_array_equal(run["reward"][clear], r_orig[clear])
    np.testing.assert_array_equal(run["is_success"][clear], s_orig[clear])
    assert run["reward"].dtype == np.float32 and run["is_success"].dtype == np.float32


@pytest.mark.slow
def test_100_random_steps_finite_and_info_stable(run):
    s0, s1, s2 = run["s0"], run["s1"], run["s2"]
    for name, arr in run["ours_more"].items():
        assert np.isfinite(arr).all(), f"{run['task']}: non-finite {name} in steps 51-100"
    for name, arr in run["ours"].items():
        assert np.isfinite(arr).all(), f"{run['task']}: non-finite {name} in steps 1-50"
    assert np.isfinite(np.asarray(s2.data.qpos)).all() and np.isfinite(np.asarray(s2.data.qvel)).all()
    spec = lambda s: jax.tree_util.tree_map(lambda x: (x.shape, x.dtype), s.info)  # noqa: E731
    assert spec(s0) == spec(s1) == spec(s2)
    assert set(s0.info) == {"is_success"}
    n_obs = 25 if fm.task_spec(run["task"]).has_object else 10
    assert s2.obs["observation"].shape == (B, n_obs) and s2.obs["observation"].dtype == jnp.float32
    assert s2.obs["achieved_goal"].shape == (B, 3) and s2.obs["desired_goal"].shape == (B, 3)
    assert float(jnp.abs(s2.terminated).max()) == 0.0 and float(jnp.abs(s2.truncated).max()) == 0.0
    # the goal never changes within an episode
    np.testing.assert_array_equal(np.asarray(s2.obs["desired_goal"]), np.asarray(s0.obs["desired_goal"]))


@pytest.mark.slow
def test_random_policy_success_rate_matches_original(run):
    """Per-episode fraction of successful steps under uniform random actions: a two-sample z test."""
    a, b = run["frac_ours"], run["frac_orig"]
    se = np.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size + 1e-12)
    z = (a.mean() - b.mean()) / se
    assert report(f"{run['task']} random-policy success fraction, |z| (ours {a.mean():.3f}, n={a.size}; original "
                  f"{b.mean():.3f}, n={b.size})", float(abs(z)), 4.0)


@pytest.mark.slow
def test_dense_variant_jit_resets(run):
    """FetchXDense: same physics code; its batched reset reuses the compile (persistent cache) and agrees."""
    task = run["task"]
    dense = envs.make(f"Fetch{task}Dense")
    assert dense.reward_type == "dense"
    sd = jax.jit(jax.vmap(dense.reset))(run["reset_keys"])
    ss = run["s0"]
    for k in sd.obs:
        np.testing.assert_array_equal(np.asarray(sd.obs[k]), np.asarray(ss.obs[k]))
    # Dense rewards of our sparse trajectories = the original dense rule on the same goals.
    orig_dense = original_env(task, dense=True)
    ag, dg = run["ours"]["achieved_goal"], run["ours"]["desired_goal"]
    np.testing.assert_allclose(
        np.asarray(dense.compute_reward(ag, dg)), orig_dense.compute_reward(ag, dg, None), rtol=1e-6, atol=1e-6
    )


# ----------------------------------------------------------------------------------------------------
# Cheap checks (no MJX stepping)
# ----------------------------------------------------------------------------------------------------
# Push (an object, the table-top goal) in the smoke tier; every task in the slow tier.
@pytest.mark.parametrize("task", [pytest.param(t, marks=() if t == "Push" else pytest.mark.slow) for t in TASKS])
def test_reset_distribution_matches_original(task):
    """Object xy and goal, as sampled by ours and by the original (n = 2048 each): ranges, moments, success."""
    env = make_fetch(task)
    xy, goal = jax.jit(jax.vmap(env.sample_reset))(jax.random.split(jax.random.PRNGKey(7), N_RESETS))
    xy, goal = np.asarray(xy, np.float64), np.asarray(goal, np.float64)
    orig = original_env(task)
    oxy, ogoal = [], []
    for i in range(N_RESETS):
        orig.reset(seed=i)
        ogoal.append(orig.goal.copy())
        if env.spec.has_object:
            oxy.append(orig.data.qpos[env._obj_qpos : env._obj_qpos + 2].copy())
    ogoal = np.array(ogoal)
    spec, grip0 = env.spec, env.initial_gripper_xpos
    np.testing.assert_allclose(grip0, orig.initial_gripper_xpos, atol=1e-12)

    def z_mean(a, b):
        return (a.mean(0) - b.mean(0)) / np.sqrt(a.var(0) / len(a) + b.var(0) / len(b) + 1e-18)

    off = goal - grip0 - np.array(spec.target_offset)
    assert np.all(np.abs(off[:, :2]) <= spec.target_range + 1e-6)
    varying = ogoal.std(0) > 1e-9  # the goal height is constant for Push and Slide
    assert np.all(np.abs(z_mean(goal, ogoal))[varying] < 4), (goal.mean(0), ogoal.mean(0))
    assert np.all(np.abs(goal.std(0) - ogoal.std(0)) < 0.1 * ogoal.std(0) + 1e-6)
    if spec.has_object:
        oxy = np.array(oxy)
        rel = xy - grip0[:2]
        assert np.all(np.linalg.norm(rel, axis=1) >= fm.OBJECT_MIN_DIST - 1e-6)
        assert np.all(np.abs(rel) <= spec.obj_range + 1e-6)
        assert np.all(np.abs(z_mean(xy, oxy)) < 4)
        assert np.all(np.abs(xy.std(0) - oxy.std(0)) < 0.1 * oxy.std(0))
        height = np.full(N_RESETS, env.height_offset)
        if spec.target_in_the_air:
            lifted = goal[:, 2] > env.height_offset + 1e-6
            assert abs(lifted.mean() - 0.5) < 4 * 0.5 / np.sqrt(N_RESETS)
            assert np.all(goal[:, 2] <= env.height_offset + fm.AIR_HEIGHT + 1e-5)
        else:
            np.testing.assert_allclose(goal[:, 2], height, atol=1e-6)
        # success at reset (object already at the goal): a two-proportion test
        p = (np.linalg.norm(np.c_[xy, np.full(N_RESETS, env.height_offset)] - goal, axis=1) < 0.05).mean()
        po = (np.linalg.norm(np.c_[oxy, np.full(N_RESETS, env.height_offset)] - ogoal, axis=1) < 0.05).mean()
        pool = (p + po) / 2
        assert abs(p - po) < 4 * np.sqrt(2 * pool * (1 - pool) / N_RESETS) + 1e-9, (p, po)
    else:
        assert np.all(np.abs(off[:, 2]) <= spec.target_range + 1e-6)


@pytest.mark.parametrize("task", list(TASKS))
@pytest.mark.parametrize("reward_type", ["sparse", "dense"])
def test_compute_reward_and_success_match_original(task, reward_type):
    env = envs.make(f"Fetch{task}{'Dense' if reward_type == 'dense' else ''}")
    orig = original_env(task, dense=reward_type == "dense")
    rng = np.random.default_rng(0)
    # distances spread around the 5 cm threshold, with leading axes (broadcast: one goal per row)
    ag = rng.uniform(-0.1, 0.1, (64, 32, 3)) + 1.3
    dg = ag + rng.normal(0, 0.04, (64, 32, 3))
    dg_row = dg[:, :1, :]
    ours = np.asarray(env.compute_reward(jnp.asarray(ag, jnp.float32), jnp.asarray(dg, jnp.float32)))
    theirs = orig.compute_reward(ag.astype(np.float32), dg.astype(np.float32), None)
    assert ours.shape == (64, 32) and ours.dtype == np.float32
    np.testing.assert_allclose(ours, theirs, rtol=1e-6, atol=1e-6)
    succ = np.asarray(env.compute_success(jnp.asarray(ag, jnp.float32), jnp.asarray(dg, jnp.float32)))
    # 0/1 by a distance against the threshold, computed by XLA and by NumPy: equal wherever the distance is
    # further from the threshold than float32 rounding can move it (1e-6 of a 5 cm distance is ~100 ulps)
    d64 = np.linalg.norm(ag.astype(np.float32).astype(np.float64) - dg.astype(np.float32), axis=-1)
    clear = np.abs(d64 - env.distance_threshold) > 1e-6
    assert clear.mean() > 0.99
    np.testing.assert_array_equal(succ[clear], orig._is_success(ag.astype(np.float32), dg.astype(np.float32))[clear])
    bcast = env.compute_reward(jnp.asarray(ag, jnp.float32), jnp.asarray(dg_row, jnp.float32))
    assert bcast.shape == (64, 32)
    term = env.compute_terminated(jnp.asarray(ag), jnp.asarray(dg_row))
    assert term.shape == (64, 32) and float(jnp.abs(term).max()) == 0.0


def test_registry_overrides_and_validation():
    assert envs.override_names("FetchPush") == ["distance_threshold", "episode_length", "ls_iterations", "puck_hand",
                                                "solver_iterations", "substeps"]
    with pytest.raises(ValueError, match="puck_hand"):  # FetchSlide's option only
        envs.make("FetchPush", puck_hand="cylinder")
    env = envs.make("FetchReach", solver_iterations=6, ls_iterations=10, distance_threshold=0.02, episode_length=80)
    assert env.mj_model.opt.iterations == 6 and env.mj_model.opt.ls_iterations == 10
    assert env.distance_threshold == 0.02 and env.episode_length == 80
    assert env.action_size == 4 and env.observation_size == {"observation": 10, "achieved_goal": 3, "desired_goal": 3}
    with pytest.raises(ValueError, match="n_substeps"):
        envs.make("FetchReach", n_substeps=10)
    for kwargs, word in [
        ({"solver_iterations": 0}, "solver_iterations"),
        ({"ls_iterations": 2.5}, "ls_iterations"),
        ({"distance_threshold": -0.1}, "distance_threshold"),
        ({"distance_threshold": float("nan")}, "distance_threshold"),
        ({"episode_length": True}, "episode_length"),
    ]:
        with pytest.raises(ValueError, match=word):
            envs.make("FetchReach", **kwargs)
    with pytest.raises(ValueError, match="reward_type"):
        make_fetch("Reach", "shaped")
    with pytest.raises(ValueError, match="Pull"):
        make_fetch("Pull")


def test_model_edits_keep_the_state_layout():
    """Edited and original models share nq/nv/nu, joint order and bodies, so states copy across."""
    for task in TASKS:
        a, b = fm.original_model(task), fm.mjx_model(task, 4, 8)
        assert (a.nq, a.nv, a.nu, a.nbody, a.njnt) == (b.nq, b.nv, b.nu, b.nbody, b.njnt)
        assert [a.joint(i).name for i in range(a.njnt)] == [b.joint(i).name for i in range(b.njnt)]
        np.testing.assert_array_equal(a.body_mass, b.body_mass)
        np.testing.assert_allclose(a.body_inertia, b.body_inertia, rtol=1e-12)
        np.testing.assert_array_equal(b.eq_data[0, :7], [0, 0, 0, 0, 0, 0, 1])
        # no robot mesh collides
        for g in range(b.ngeom):
            if b.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and b.geom(g).name.startswith("robot0:"):
                assert b.geom_contype[g] == 0 and b.geom_conaffinity[g] == 0


def test_setup_state_matches_original_env_setup():
    for task in TASKS:
        orig = original_env(task)
        s = fm.env_setup(fm.original_model(task), task)
        np.testing.assert_array_equal(s.qpos, orig.initial_qpos)
        np.testing.assert_array_equal(s.qvel, orig.initial_qvel)
        np.testing.assert_array_equal(s.initial_gripper_xpos, orig.initial_gripper_xpos)
        if fm.task_spec(task).has_object:
            assert s.height_offset == orig.height_offset


def test_mat2euler_matches_original():
    from gymnasium_robotics.utils import rotations

    from envs.fetch import mat2euler

    rng = np.random.default_rng(0)
    quats = rng.normal(size=(256, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    mats = np.stack([rotations.quat2mat(q) for q in quats])
    mats[:8] = np.eye(3)
    np.testing.assert_allclose(np.asarray(mat2euler(jnp.asarray(mats, jnp.float32))), rotations.mat2euler(mats), atol=2e-3)


def test_gymrobotics_compat_shim():
    from gymnasium_robotics.utils import mujoco_utils

    assert compat.needs_patch() is False  # mujoco 3.11: the original comparison works unpatched
    assert compat.PATCHED is False
    try:
        assert compat.apply(force=True)
        assert isinstance(mujoco_utils.mujoco.mjtJoint.mjJNT_HINGE, int)
        env = original_env("PickAndPlace")
        o, _ = env.reset(seed=3)
        o2 = env.step(np.full(4, 0.5, np.float32))[0]
    finally:
        compat.undo()
    assert mujoco_utils.mujoco is mujoco
    ref = original_env("PickAndPlace")
    r, _ = ref.reset(seed=3)
    r2 = ref.step(np.full(4, 0.5, np.float32))[0]
    np.testing.assert_array_equal(o["observation"], r["observation"])
    np.testing.assert_array_equal(o2["observation"], r2["observation"])


@pytest.mark.slow
def test_weld_jdotv_term_matches_c_mujoco():
    """Our efc_aref for the mocap weld equals C MuJoCo's (which has the J̇v term MJX 3.11 lacks)."""
    from mujoco import mjx

    from envs.fetch import physics

    m = fm.mjx_model("Reach", 100, 50)
    s = fm.env_setup(fm.original_model("Reach"), "Reach")
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = s.qpos, s.qvel
    mujoco.mj_forward(m, d)
    gb = m.body(fm.GRIPPER_BODY).id
    d.mocap_pos[0] = d.xpos[gb] + np.array([0.05, 0.02, -0.03])
    d.mocap_quat[0] = d.xquat[gb] + np.array(fm.ROT_CTRL)
    for _ in range(3):
        mujoco.mj_step(m, d)  # get the arm moving
    mx = mjx.put_model(m)
    dx = mjx.put_data(m, d)
    mujoco.mj_forward(m, d)
    ours = jax.jit(physics.make_step(m, mx).forward)(dx)
    plain = jax.jit(mjx.forward)(mx, dx)
    c_aref = d.efc_aref[:6]
    scale = np.abs(c_aref).max()
    err_ours = np.abs(np.asarray(ours._impl.efc_aref[:6]) - c_aref).max()
    err_plain = np.abs(np.asarray(plain._impl.efc_aref[:6]) - c_aref).max()
    assert err_ours < 1e-5 * scale, err_ours
    assert err_plain > 1e-3 * scale, "plain mjx.forward now matches C: MJX may have gained the J̇v term"
