"""PointMaze fidelity against the original Gymnasium-Robotics `PointMaze_*-v3` (C MuJoCo 3.11).

Tolerances (the constants below; the measured values, native and under ``--xla_cpu_max_isa=SSE4_2``, and
their derivation are in docs/ENV_POINTMAZE.md section 7; ``pytest -s`` prints each as a ``fidelity ...`` line):

* The analytic model in float64 reproduces C MuJoCo to <= 1e-5 m over 300-step trajectories full of
  wall contacts (the rest is MuJoCo's Newton tolerance). This is the test that the physics is *the same*:
  run in a subprocess with JAX_ENABLE_X64=1.
* In float32 (what the env runs), free motion stays within 1e-5 m of C over 300 steps. At contacts the
  soft wall amplifies float32 rounding (a ~25x velocity gain per impact, and a contact that starts one
  step earlier or later), so errors grow with the number of impacts: we check the median and the
  upper quartile of the per-trajectory maximum (tighter for a single push held into a wall or
  corner), and the share of trajectories that went another way (> 1 cm off, rare grazing corner hits).
  The worst trajectory is printed, not bounded: where it ends after a divergence says nothing about the
  physics (the float64 test does), and the never-inside-a-wall test bounds what a divergence may do.
* Statistics (reset distribution, random-policy success) agree within sampling noise (|z| < 4).

UMaze's trajectory and reset checks run in the smoke tier; the other maps, the random-policy sweeps, the
float64 subprocess, the 8-env jit sweep, the long wall rollouts and the MJX back end are ``slow``.
"""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
import warnings

import envs  # noqa: F401  (sets the CPU XLA flag before any JAX computation)
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.gymrobotics_compat import robotics_gym
from envs.point_maze import MAZES, make_point_maze, physics
from envs.point_maze.maps import layout

T = 300  # steps per compared trajectory
B = 32  # trajectories per (map, regime)
REGIMES = ("random", "drive", "hold")

# Tolerances. Measured values (the worst map and regime, native Xeon AVX-512 / --xla_cpu_max_isa=SSE4_2) and
# the reasons: docs/ENV_POINTMAZE.md section 7.
FREE_TOL = 1e-5  # float32 vs C before the first wall contact, max over trajectories: 2.7e-6 / 2.4e-6 (3.7x)
HOLD_TOL = (1e-5, 1e-4)  # one push held into a wall, per-trajectory max: median 2.4e-6 (4.2x), p75 3.5e-6
IMPACT_TOL = (5e-4, 2e-3)  # random and drive (many impacts): median 6.2e-5 (8.1x), upper quartile 2.4e-4 (8.5x)
# At most 4 of 32 trajectories on another path (> 1 cm off): measured 1 of 32 (Large, drive), 0 elsewhere.
DIVERGED, DIVERGED_SHARE = 1e-2, 0.125
F64_TOL = 1e-5  # float64 vs C, max over every trajectory: 5.1e-8 (MuJoCo's Newton tolerance; 197x)
STEP_TOL = 1e-6  # one step from identical states: 5.6e-8 (17.7x)
REWARD_ULPS = 4.0  # dense reward exp(-d), float32 vs float64: relative error <= 4 eps32 (1 + d); 0.90 (4.4x)
MJX_FREE_TOL = 1e-5  # physics="mjx" in free motion, 40 steps: 9.1e-7 / 6.7e-7 (11x)
# Deepest ball-wall penetration: a physics bound (about one step's travel, 0.074; see
# test_never_inside_walls_and_broad_phase_is_complete), not a comparison: 0.056 (Large) on both.
PENETRATION_BOUND = 0.08

warnings.filterwarnings("ignore", module="gymnasium")


# ----------------------------------------------------------------------------------------------------
# The original env (C MuJoCo)
# ----------------------------------------------------------------------------------------------------
def original_env(maze: str, dense: bool = False, **kwargs):
    gym = robotics_gym()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gym.make(f"PointMaze_{maze}{'Dense' if dense else ''}-v3", **kwargs).unwrapped


def original_trajectory(env, qpos0, goal, actions):
    """Observations [qpos, qvel] after each step of the original env, from ball at qpos0 at rest."""
    env.reset(seed=0)
    env.goal = np.asarray(goal, np.float64).copy()
    env.point_env.set_state(np.asarray(qpos0, np.float64), np.zeros(2))
    out, ncon = [], []
    for a in actions:
        obs, *_ = env.step(np.asarray(a, np.float64))
        out.append(obs["observation"].copy())
        ncon.append(env.data.ncon - 1)  # minus the (inert) ball-ground contact
    return np.array(out), np.array(ncon)


def trajectory_cases(maze: str, seed: int = 0):
    """Start positions and actions for each regime: random policy, held-then-switched saturating
    pushes (many impacts and slides), and one push held for the whole run (into a wall or corner)."""
    rng = np.random.default_rng(seed)
    lay = layout(maze)
    cases = {}
    for regime in REGIMES:
        q0 = lay.free_xy[rng.integers(len(lay.free_xy), size=B)] + rng.uniform(-0.25, 0.25, (B, 2))
        if regime == "random":
            acts = rng.uniform(-1, 1, (B, T, 2))
        elif regime == "drive":
            acts = np.repeat(rng.uniform(-1.5, 1.5, (B, T // 30, 2)), 30, axis=1)
        else:
            acts = np.repeat(rng.choice([-1.0, 1.0], (B, 1, 2)) * rng.uniform(0.3, 1.0, (B, 1, 2)), T, axis=1)
        cases[regime] = (q0, acts)
    return cases


@functools.lru_cache(maxsize=None)
def reference(maze: str) -> dict:
    """C trajectories for one map, computed once per process: {regime: (q0, acts, obs, ncon)}."""
    env = original_env(maze)
    out = {}
    for regime, (q0, acts) in trajectory_cases(maze).items():
        runs = [original_trajectory(env, q, [0.0, 0.0], a) for q, a in zip(q0, acts)]
        out[regime] = (q0, acts, np.array([r[0] for r in runs]), np.array([r[1] for r in runs]))
    return out


def report(label: str, value: float, bound: float) -> bool:
    """Prints a measured value next to its bound (``pytest -s`` shows the lines that docs/ENV_POINTMAZE.md
    quotes) and returns whether it holds."""
    margin = bound / value if value > 0 else float("inf")
    print(f"\nfidelity {label}: {value:.3g} (bound {bound:.3g}, margin {margin:.1f}x)", end="")
    return value <= bound


def analytic_rollout(maze: str):
    grid = physics.WallGrid(layout(maze))

    def roll(q0, acts):
        def f(c, a):
            q, v = physics.step(grid, c[0], c[1], a)
            return (q, v), jnp.concatenate([q, v])

        return jax.lax.scan(f, (q0, jnp.zeros_like(q0)), acts)[1]

    return jax.jit(jax.vmap(roll))


def _errors(ours, obs, ncon):
    """Per-trajectory max position error, and the max error before the first wall contact."""
    perr = np.abs(ours[..., :2] - obs[..., :2]).max(-1)
    first = np.where(ncon.max(1) > 0, np.argmax(ncon > 0, axis=1), T)
    free = max(float(perr[k, : first[k]].max()) if first[k] else 0.0 for k in range(len(perr)))
    return perr.max(1), free


# ----------------------------------------------------------------------------------------------------
# Model constants and trajectories
# ----------------------------------------------------------------------------------------------------
def test_constants_match_c_mujoco():
    """Every constant of the analytic model, read back from the original's compiled model and from a
    C constraint row after a wall impact (impedance, aref, R)."""
    import mujoco

    env = original_env("UMaze")
    m, d = env.model, env.data
    ball = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "particle_geom")
    assert m.opt.timestep == physics.TIMESTEP and m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    np.testing.assert_allclose(m.body_mass[1], physics.MASS, rtol=1e-12)
    np.testing.assert_allclose(m.geom_size[ball, 0], physics.RADIUS)
    np.testing.assert_allclose(m.dof_damping, physics.DAMPING)
    np.testing.assert_allclose(m.actuator_gear[:, 0], physics.GEAR)
    np.testing.assert_allclose(m.body_invweight0[1, 0], 1.0 / physics.MASS, rtol=1e-9)
    walls = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX]
    assert len(walls) == layout("UMaze").walls.sum()
    for g in walls:
        assert m.geom_condim[g] == 1
        np.testing.assert_allclose(m.geom_solref[g], physics.SOLREF)
        np.testing.assert_allclose(m.geom_solimp[g], physics.SOLIMP)
        assert m.geom_gap[g] == 0
    # Push the ball into the wall above it and look at the constraint rows.
    env.reset(seed=0)
    env.point_env.set_state(np.array([-1.0, -0.8]), np.zeros(2))
    rows = []
    for _ in range(40):
        env.step(np.array([0.0, 1.0]))
        for i in range(d.ncon):
            c = d.contact[i]
            if m.geom_type[c.geom].tolist().count(mujoco.mjtGeom.mjGEOM_BOX):
                a = c.efc_address
                rows.append((c.dist, c.includemargin, d.efc_KBIP[a, 2], d.efc_aref[a], d.efc_vel[a], d.efc_R[a]))
    assert len(rows) > 10
    dist, margin, imp, aref, vel, r_ = map(np.array, zip(*rows))
    np.testing.assert_allclose(margin, physics.MARGIN)
    np.testing.assert_allclose(imp, np.asarray(physics.impedance(jnp.asarray(dist - physics.MARGIN))), atol=1e-6)
    k = 1 / (physics.SOLIMP[1] ** 2 * physics.SOLREF[0] ** 2 * physics.SOLREF[1] ** 2)
    b = 2 / (physics.SOLIMP[1] * physics.SOLREF[0])
    np.testing.assert_allclose(aref, -b * vel - k * imp * (dist - physics.MARGIN), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(r_, (1 - imp) / imp / physics.MASS, rtol=1e-9)


# UMaze in the smoke tier; every map in the slow tier.
MAZE_PARAMS = [pytest.param(m, marks=() if m == "UMaze" else pytest.mark.slow) for m in MAZES]


@pytest.mark.parametrize("maze", MAZE_PARAMS)
def test_trajectories_float32(maze):
    """The env's own float32 physics vs C: free motion, steady pushes, and contact-rich runs."""
    roll = analytic_rollout(maze)
    ok = True
    for regime in REGIMES:
        q0, acts, obs, ncon = reference(maze)[regime]
        ours = np.asarray(roll(jnp.asarray(q0, jnp.float32), jnp.asarray(acts, jnp.float32)))
        per_traj, free = _errors(ours, obs, ncon)
        assert ncon.max() >= 1  # every regime does hit walls
        ok &= report(f"{maze}/{regime} free motion, max", free, FREE_TOL)
        med, q75 = HOLD_TOL if regime == "hold" else IMPACT_TOL
        ok &= report(f"{maze}/{regime} per-trajectory max, median", float(np.median(per_traj)), med)
        ok &= report(f"{maze}/{regime} per-trajectory max, upper quartile", float(np.quantile(per_traj, 0.75)), q75)
        ok &= report(f"{maze}/{regime} share diverged > {DIVERGED:g} m", float((per_traj > DIVERGED).mean()), DIVERGED_SHARE)
        print(f"\n  {maze}/{regime} worst trajectory {per_traj.max():.3g} m (not bounded: see the module docstring)", end="")
    assert ok, f"{maze}: a float32 trajectory statistic is above its bound (the lines above)"


@pytest.mark.slow
def test_trajectories_float64_match_exactly(tmp_path):
    """Same model in float64 (subprocess with JAX_ENABLE_X64=1): the algorithm is MuJoCo's step."""
    path = tmp_path / "cases.npz"
    arrays = {f"{m}|{r}|{i}": v for m in MAZES for r in REGIMES for i, v in enumerate(reference(m)[r][:3])}
    np.savez(path, **arrays)
    env = dict(os.environ, JAX_ENABLE_X64="1")
    out = subprocess.run(
        [sys.executable, __file__, "--x64-worker", str(path)], env=env, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-3000:]
    errors = json.loads(out.stdout.strip().splitlines()[-1])
    ok = True
    for key, err in errors.items():
        ok &= report(f"{key} float64, max", err, F64_TOL)
    assert ok, errors


def _x64_worker(path: str) -> None:
    assert jax.config.jax_enable_x64
    cases = np.load(path)
    errors = {}
    for maze in MAZES:
        roll = analytic_rollout(maze)
        for regime in REGIMES:
            q0, acts, obs = (cases[f"{maze}|{regime}|{i}"] for i in range(3))
            ours = np.asarray(roll(jnp.asarray(q0, jnp.float64), jnp.asarray(acts, jnp.float64)))
            errors[f"{maze}/{regime}"] = float(np.abs(ours[..., :2] - obs[..., :2]).max())
    print(json.dumps(errors))


# ----------------------------------------------------------------------------------------------------
# Env semantics vs the original
# ----------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def umaze():
    env = make_point_maze("UMaze", "sparse")
    return env, jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


def test_identical_states_give_identical_observations(umaze):
    """Our reset states, loaded into the original: the same observations, then the same step."""
    env, reset, step = umaze
    states = reset(jax.random.split(jax.random.PRNGKey(3), 32))
    acts = np.random.default_rng(0).uniform(-1, 1, (32, 2)).astype(np.float32)
    nxt = step(states, jnp.asarray(acts))
    orig = original_env("UMaze")
    err = 0.0
    for k in range(32):
        qpos = np.asarray(states.data.qpos[k], np.float64)
        goal = np.asarray(states.data.goal[k], np.float64)
        orig.reset(seed=k)
        orig.goal = goal.copy()
        orig.point_env.set_state(qpos, np.zeros(2))
        obs0 = orig._get_obs(orig.point_env._get_obs()[0])
        for name in obs0:  # positions copied from our state, zero velocity: exact
            np.testing.assert_array_equal(np.asarray(states.obs[name][k]), obs0[name].astype(np.float32))
        obs1, rew, term, trunc, info = orig.step(acts[k].astype(np.float64))
        err = max(err, max(float(np.abs(np.asarray(nxt.obs[name][k]) - obs1[name]).max()) for name in obs1))
        # 0/1 by the distance against 0.45, ours in float32 and the original's in float64: equal unless the
        # distance lies within rounding (and the one step's error, STEP_TOL) of the threshold
        if abs(float(np.linalg.norm(obs1["achieved_goal"] - obs1["desired_goal"])) - 0.45) > 10 * STEP_TOL:
            assert float(nxt.reward[k]) == rew and float(nxt.info["is_success"][k]) == float(info["success"])
        assert float(nxt.terminated[k]) == float(term) == 0.0
    assert report("UMaze one step from identical states, max obs error", err, STEP_TOL)


@pytest.mark.parametrize("reward_type", ["sparse", "dense"])
def test_compute_reward_and_success_match_original(reward_type):
    rng = np.random.default_rng(1)
    ach = rng.uniform(-3, 3, (4000, 2)).astype(np.float32)
    # Half of the pairs near the 0.45 threshold, the rest anywhere.
    ang = rng.uniform(0, 2 * np.pi, 2000)
    rad = rng.uniform(0.40, 0.50, 2000)
    des = ach.copy()
    des[:2000] += np.stack([np.cos(ang), np.sin(ang)], -1) * rad[:, None]
    des[2000:] = rng.uniform(-3, 3, (2000, 2))
    des = des.astype(np.float32)
    orig = original_env("UMaze", dense=reward_type == "dense")
    ours = make_point_maze("UMaze", reward_type)
    d64 = np.linalg.norm(ach.astype(np.float64) - des, axis=-1)
    clear = np.abs(d64 - 0.45) > 1e-6  # float32 vs float64 rounding can flip exact ties
    assert clear.mean() > 0.99
    r_ours = np.asarray(jax.jit(ours.compute_reward)(ach, des))
    r_orig = orig.compute_reward(ach.astype(np.float64), des.astype(np.float64), {})
    if reward_type == "sparse":
        np.testing.assert_array_equal(r_ours[clear], r_orig[clear])
        assert set(np.unique(r_ours)) == {0.0, 1.0}
    else:
        # exp(-d): its relative error is d's absolute error, a few float32 ulps of d (up to 8.5 here)
        ulps = np.abs(r_ours / r_orig - 1) / (np.finfo(np.float32).eps * (1 + d64))
        assert report("dense reward, relative error in float32 ulps of (1 + d)", float(ulps.max()), REWARD_ULPS)
    s_ours = np.asarray(ours.compute_success(ach, des))
    np.testing.assert_array_equal(s_ours[clear], (d64 <= 0.45)[clear].astype(np.float32))
    # Termination: zero in the (default) continuing task; success in the episodic one.
    np.testing.assert_array_equal(np.asarray(ours.compute_terminated(ach, des)), 0.0)
    episodic = make_point_maze("UMaze", reward_type, continuing_task=False)
    orig_ep = original_env("UMaze", dense=reward_type == "dense", continuing_task=False)
    term_orig = np.array([orig_ep.compute_terminated(a, g, {}) for a, g in zip(ach[:500], des[:500])], np.float32)
    np.testing.assert_array_equal(np.asarray(episodic.compute_terminated(ach[:500], des[:500]))[clear[:500]], term_orig[clear[:500]])
    # Pure and broadcasting over leading axes.
    assert ours.compute_reward(ach.reshape(40, 100, 2), des[:100]).shape == (40, 100)
    assert ours.compute_success(ach[:1], des.reshape(4, 1000, 2)).shape == (4, 1000)
    assert ours.compute_terminated(ach[:7, None], des[None, :5]).shape == (7, 5)
    assert ours.compute_reward(ach[0], des[0]).dtype == jnp.float32


@pytest.mark.parametrize("maze", MAZE_PARAMS)
def test_reset_distribution(maze):
    """Goal cell uniform over free cells, noise U(+-0.25), reset cell uniform over the cells whose centre
    is > 0.5 from the goal; the same in the original (checked on fewer samples)."""
    lay = layout(maze)
    env = make_point_maze(maze, "sparse")
    n = 20000
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(5), n))
    goal, qpos = np.asarray(states.data.goal), np.asarray(states.data.qpos)
    cells = lay.free_xy.astype(np.float64)

    def cell_of(p):
        idx = np.argmin(np.abs(p[:, None, :] - cells[None]).max(-1), axis=1)
        off = p - cells[idx]
        return idx, off

    g_idx, g_off = cell_of(goal)
    r_idx, r_off = cell_of(qpos)
    assert np.abs(g_off).max() <= 0.25 + 1e-6 and np.abs(r_off).max() <= 0.25 + 1e-6
    # Noise is uniform: mean ~0, variance 0.25^2/3.
    for off in (g_off, r_off):
        np.testing.assert_allclose(off.mean(0), 0.0, atol=4 * 0.144 / np.sqrt(n))
        np.testing.assert_allclose(off.var(0), 0.25**2 / 3, rtol=0.05)
    assert not lay.walls[tuple(lay.free_cells[g_idx].T)].any() and not lay.walls[tuple(lay.free_cells[r_idx].T)].any()
    far = np.linalg.norm(cells[r_idx] - goal, axis=-1) > 0.5
    assert far.all()
    # With +-0.25 noise only the goal's own cell centre is within 0.5, so resets are uniform over the rest.
    assert (r_idx != g_idx).all()
    k = len(cells)
    for idx, expect in ((g_idx, np.full(k, n / k)), (r_idx, np.full(k, n / k))):
        counts = np.bincount(idx, minlength=k)
        chi2 = ((counts - expect) ** 2 / expect).sum()
        assert chi2 < k - 1 + 6 * np.sqrt(2 * (k - 1)), chi2  # ~6 sigma
    # The original samples the same way.
    orig = original_env(maze)
    og, oq = [], []
    for s in range(600):
        obs, _ = orig.reset(seed=1000 + s)
        og.append(obs["desired_goal"])
        oq.append(obs["achieved_goal"])
    og_idx, og_off = cell_of(np.array(og))
    oq_idx, oq_off = cell_of(np.array(oq))
    assert np.abs(og_off).max() <= 0.25 and np.abs(oq_off).max() <= 0.25 and (og_idx != oq_idx).all()
    for ours_idx, orig_idx in ((g_idx, og_idx), (r_idx, oq_idx)):
        p_orig = np.bincount(orig_idx, minlength=k) / len(orig_idx)
        z = (p_orig - 1 / k) / np.sqrt((1 / k) * (1 - 1 / k) / len(orig_idx))
        assert np.abs(z).max() < 4.5, z


@pytest.fixture(scope="module")
def random_policy_ours():
    """Random-policy episodes of our env: {maze: (final success, ever success)} over 1000 episodes."""
    out = {}
    for maze in MAZES:
        env = make_point_maze(maze, "sparse")
        length = env.episode_length

        @jax.jit
        def run(key):
            k_reset, k_act = jax.random.split(key)
            s0 = jax.vmap(env.reset)(jax.random.split(k_reset, 1000))
            acts = jax.random.uniform(k_act, (length, 1000, 2), minval=-1.0, maxval=1.0)

            def f(s, a):
                s = jax.vmap(env.step)(s, a)
                return s, s.info["is_success"]

            _, succ = jax.lax.scan(f, s0, acts)
            return succ[-1], succ.max(0)

        out[maze] = tuple(np.asarray(x) for x in run(jax.random.PRNGKey(11)))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("maze,n_orig", [("UMaze", 400), ("Open", 400), ("Medium", 200), ("Large", 150)])
def test_random_policy_success_rate(random_policy_ours, maze, n_orig):
    """Uniform random actions for one full episode: final and ever success rates, ours vs the original."""
    orig = original_env(maze)
    length = {"UMaze": 300, "Open": 300, "Medium": 600, "Large": 800}[maze]
    rng = np.random.default_rng(7)
    final, ever = [], []
    for e in range(n_orig):
        orig.reset(seed=int(rng.integers(1 << 31)))
        hit = False
        for a in rng.uniform(-1, 1, (length, 2)):
            _, _, _, _, info = orig.step(a)
            hit |= info["success"]
        final.append(info["success"])
        ever.append(hit)
    ours_final, ours_ever = random_policy_ours[maze]
    for ours, theirs in ((ours_final, np.array(final)), (ours_ever, np.array(ever))):
        p1, p2 = ours.mean(), theirs.mean()
        p = (p1 * len(ours) + p2 * len(theirs)) / (len(ours) + len(theirs))
        se = np.sqrt(max(p * (1 - p), 1e-3) * (1 / len(ours) + 1 / len(theirs)))
        assert report(f"{maze} random-policy success rate, |z| ({p1:.3f} vs {p2:.3f})", abs(p1 - p2) / se, 4.0)


def test_reset_target_redraws_goal_like_the_original():
    env = make_point_maze("Medium", "sparse", reset_target=True)
    n = 256
    keys = jax.random.split(jax.random.PRNGKey(2), n)
    # Put the ball on its goal, at rest: the next (zero-action) step reaches it.
    on_goal = lambda k: env.init_state(env.reset(k).data.goal, env.reset(k).data.goal, key=k)  # noqa: E731
    s = jax.jit(jax.vmap(on_goal))(keys)
    step = jax.jit(jax.vmap(env.step))
    nxt = step(s, jnp.zeros((n, 2)))
    np.testing.assert_array_equal(nxt.reward, 1.0)
    np.testing.assert_array_equal(nxt.info["is_success"], 1.0)
    np.testing.assert_array_equal(nxt.obs["desired_goal"], s.data.goal)  # old goal still shown this step
    new_goal = np.asarray(nxt.data.goal)
    assert (np.linalg.norm(new_goal - np.asarray(nxt.data.qpos), axis=-1) > 0.45).all()
    lay = layout("Medium")
    off = np.abs(new_goal[:, None] - lay.free_xy[None]).max(-1).min(1)
    assert (off <= 0.25 + 1e-6).all()
    # The next step shows the new goal and is scored against it.
    nxt2 = step(nxt, jnp.zeros((n, 2)))
    np.testing.assert_array_equal(nxt2.obs["desired_goal"], new_goal)
    np.testing.assert_array_equal(nxt2.info["is_success"], 0.0)
    # The original does the same: old goal in the step's obs, new goal (> 0.45 away) afterwards.
    orig = original_env("Medium", reset_target=True)
    orig.reset(seed=0)
    orig.point_env.set_state(orig.goal.copy(), np.zeros(2))
    goal_before = orig.goal.copy()
    obs, rew, *_ = orig.step(np.zeros(2))
    assert rew == 1.0 and np.array_equal(obs["desired_goal"], goal_before)
    assert np.linalg.norm(orig.goal - obs["achieved_goal"]) > 0.45
    # Without reset_target the goal stays; with continuing_task=False success terminates.
    for kw, moved, term in (({}, False, 0.0), ({"continuing_task": False}, False, 1.0)):
        e = make_point_maze("Medium", "sparse", **kw)
        st = e.init_state(s.data.goal[0], s.data.goal[0])
        st1 = jax.jit(e.step)(st, jnp.zeros(2))
        assert bool(jnp.any(st1.data.goal != st.data.goal)) == moved and float(st1.terminated) == term


# ----------------------------------------------------------------------------------------------------
# Every env: jit, NaN-free, stable info, invariants
# ----------------------------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name", [f"PointMaze_{m}{d}" for m in MAZES for d in ("", "Dense")])
def test_every_env_jits_and_runs_100_random_steps(name):
    env = envs.make(name)
    assert env.action_size == 2 and env.is_goal_env
    assert env.observation_size == {"observation": 4, "achieved_goal": 2, "desired_goal": 2}
    venv = envs.VectorEnv(env, 8)

    @jax.jit
    def run(key):
        k0, k1 = jax.random.split(key)
        vs = venv.reset(k0)

        def f(vs, a):
            vs, tr = venv.step(vs, a)
            return vs, (tr.obs, tr.reward, tr.is_success)

        return vs, jax.lax.scan(f, vs, jax.random.uniform(k1, (100, 8, 2), minval=-1.5, maxval=1.5))

    vs0, (vs, (obs, rew, succ)) = run(jax.random.PRNGKey(0))
    for leaf in jax.tree_util.tree_leaves((obs, rew, succ, vs.env.obs, vs.env.reward)):
        assert np.isfinite(np.asarray(leaf)).all()
    for leaf in jax.tree_util.tree_leaves(vs.env.obs):
        assert leaf.dtype == jnp.float32
    # Info is a scan carry: same keys, shapes and dtypes after reset and after step (raw and wrapped).
    shapes = lambda info: {k: (v.shape, v.dtype) for k, v in info.items()}  # noqa: E731
    assert shapes(vs0.env.info) == shapes(vs.env.info)
    raw0 = env.reset(jax.random.PRNGKey(1))
    raw1 = env.step(raw0, jnp.ones(2))
    assert shapes(raw0.info) == shapes(raw1.info) and set(raw0.info) == {"is_success"}
    assert raw1.info["is_success"].shape == () and raw1.info["is_success"].dtype == jnp.float32
    assert raw1.reward.dtype == jnp.float32 and raw1.terminated.dtype == jnp.float32
    r = np.asarray(rew)
    assert (set(np.unique(r)) <= {0.0, 1.0}) if "Dense" not in name else ((r > 0) & (r <= 1)).all()
    assert env.episode_length == {"UMaze": 300, "Open": 300, "Medium": 600, "Large": 800}[name[10:].replace("Dense", "")]


def _box_distances(p, lay):
    """Signed distance from ball centres p (N, 2) to every wall box (N, n_walls), brute force."""
    boxes = lay.wall_boxes
    d = np.abs(p[:, None, :] - boxes[None]) - 0.5
    outside = np.linalg.norm(np.maximum(d, 0.0), axis=-1)
    inside = np.minimum(d.max(-1), 0.0)
    return outside + inside


@pytest.mark.slow
@pytest.mark.parametrize("maze", MAZES)
def test_never_inside_walls_and_broad_phase_is_complete(maze):
    """Long rollouts with sticky random pushes: the ball never enters a wall (penetration stays under
    one step of travel, ~7 cm), never leaves the maze, and the 3-box broad phase finds exactly the contacts a
    brute-force test against every wall box finds."""
    lay = layout(maze)
    env = make_point_maze(maze, "sparse")
    n_env, n_steps = 32, 2000

    @jax.jit
    def run(key):
        k0, k1 = jax.random.split(key)
        s0 = jax.vmap(env.reset)(jax.random.split(k0, n_env))
        acts = jnp.repeat(jax.random.uniform(k1, (n_steps // 20, n_env, 2), minval=-1.2, maxval=1.2), 20, axis=0)

        def f(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, s.data.qpos

        return jax.lax.scan(f, s0, acts)[1]

    pos = np.asarray(run(jax.random.PRNGKey(MAZES.index(maze)))).reshape(-1, 2).astype(np.float64)
    assert np.isfinite(pos).all()
    dist = _box_distances(pos, lay) - physics.RADIUS  # sphere-box distance, < 0 = penetration
    # One step moves the ball at most h * sqrt(2) * (5 + h * 100 / m) = 0.074 (qvel is clipped per axis),
    # and the contact starts within 0.004 of the wall and stops the ball within about a step: the deepest
    # penetration is about 0.07 (0.063 measured over 512k steps of Large), well short of the 0.1 that
    # would put the centre inside a wall cell (which the 3-box broad phase relies on).
    assert report(f"{maze} deepest penetration", float(-dist.min()), PENETRATION_BOUND)
    i, j = lay.xy_cell(pos[:, 0], pos[:, 1])
    assert (i >= 0).all() and (j >= 0).all() and (i < lay.shape[0]).all() and (j < lay.shape[1]).all()
    assert not lay.walls[i.astype(int), j.astype(int)].any()
    brute = (dist < physics.MARGIN).sum(1)
    cand = np.asarray(jax.jit(physics.WallGrid(lay).candidates)(jnp.asarray(pos, jnp.float32)).active).sum(1)
    near_threshold = (np.abs(dist - physics.MARGIN) < 1e-5).any(1)  # float32 vs float64 distance
    assert (brute > 0).mean() > 0.05  # the rollouts do spend time on walls
    np.testing.assert_array_equal(brute[~near_threshold], cand[~near_threshold])


# ----------------------------------------------------------------------------------------------------
# Options and the MJX back end
# ----------------------------------------------------------------------------------------------------
def test_override_validation():
    with pytest.raises(ValueError, match=r"'Hard'.*'UMaze', 'Open', 'Medium', 'Large'"):
        make_point_maze("Hard", "sparse")
    with pytest.raises(ValueError, match=r"'shaped'.*'sparse', 'dense'"):
        make_point_maze("UMaze", "shaped")
    with pytest.raises(ValueError, match=r"'bullet'.*'analytic', 'mjx'"):
        make_point_maze("UMaze", "sparse", physics="bullet")
    with pytest.raises(ValueError, match=r"continuing_task 'yes'.*True, False"):
        make_point_maze("UMaze", "sparse", continuing_task="yes")
    with pytest.raises(ValueError, match=r"episode_length 0"):
        make_point_maze("UMaze", "sparse", episode_length=0)
    with pytest.raises(ValueError, match=r"reset_target True with continuing_task False"):
        make_point_maze("UMaze", "sparse", continuing_task=False, reset_target=True)
    with pytest.raises(ValueError, match=r"'maze_map'.*valid overrides: continuing_task, episode_length, physics, reset_target"):
        envs.make("PointMaze_UMaze", maze_map=[[1]])
    assert envs.override_names("PointMaze_LargeDense") == ["continuing_task", "episode_length", "physics", "reset_target"]
    env = envs.make("PointMaze_OpenDense", episode_length=50)
    assert env.episode_length == 50 and env.reward_type == "dense" and env.name == "PointMaze_OpenDense"
    assert envs.VectorEnv(env, 2).episode_length == 50


@pytest.mark.slow
def test_mjx_backend_model_and_free_motion():
    """physics="mjx": the MjSpec-built model equals the original's, and free motion matches C. (At wall
    contacts MJX does not match C; docs/ENV_POINTMAZE.md has the numbers and the cause.)"""
    from envs.point_maze.mjx_physics import build_mj_model

    orig = original_env("Medium")
    ours = build_mj_model(layout("Medium"))
    for field in ("geom_type", "geom_pos", "geom_size", "geom_margin", "geom_gap", "geom_condim", "geom_contype",
                  "geom_conaffinity", "geom_solref", "geom_solimp", "body_mass", "dof_damping", "actuator_gear"):
        np.testing.assert_array_equal(getattr(ours, field), getattr(orig.model, field), err_msg=field)
    env = make_point_maze("Medium", "sparse", physics="mjx")
    st = env.init_state(jnp.array([-1.7, 0.4]), jnp.array([1.0, 1.0]))
    acts = np.tile(np.array([[0.3, -0.2]], np.float32), (40, 1))  # stays in the open cell region

    @jax.jit
    def roll(st):
        return jax.lax.scan(lambda s, a: (env.step(s, a),) * 2, st, jnp.asarray(acts))[1]

    traj = roll(st)
    ref, ncon = original_trajectory(orig, [-1.7, 0.4], [1.0, 1.0], acts)
    assert ncon.max() == 0
    assert report("MJX backend free motion, max obs error", float(np.abs(np.asarray(traj.obs["observation"]) - ref).max()), MJX_FREE_TOL)
    assert set(traj.info) == {"is_success"}


if __name__ == "__main__" and len(sys.argv) == 3 and sys.argv[1] == "--x64-worker":
    _x64_worker(sys.argv[2])
