"""The position stage computed with C MuJoCo on the host (`envs.fetch.positions`), which gives the Fetch envs'
setup state without compiling anything, against hand-worked values and against MJX's own computation
(``mjx.kinematics`` + ``mjx.com_pos`` compiled: what the env computed before, `FetchEnv._refresh_positions`);
and the env's outputs with either constant (docs/ENV_FETCH.md, "Reset"). Also the rest of the env build that no
longer runs eager JAX ops (the template data, the grown collision geoms): the eager construction's bits.

Tolerance: C computes in float64 from the float64 model and rounds each output once to float32; MJX computes in
float32 from the float32 model, rounding at every operation down a kinematic chain of up to 12 bodies. So the
two agree to float32 rounding of each entity's own scale, not bit for bit: per row (one body, joint, geom, site
or dof) |host - mjx| <= `ROW_ULPS` x eps32 x max|mjx row| (a body's inertia row is O(its mass x size^2): the
table's is 2e3, where one float32 step is 1.2e-4). Measured on this CPU (2026-12-25, ``pytest -s`` prints it per
task): at most 3.3 eps32 (Slide; Reach 2.0, Push 2.2, PickAndPlace 1.9; positions <= 2.4e-7 m, 2 steps of O(1 m)),
so `ROW_ULPS` = 8 leaves a 2.4x margin. Every field outside the position stage must be identical (copied).
The reset observations are compared at the `ROUNDING` of tests/test_fetch_physics_options.py (a few float32
steps of O(1 m)), with the success flags identical; the env steps after them against the same steps after MJX's
constant moved by one float32 step (`test_env_outputs_match_the_mjx_constant` says why).
"""

from __future__ import annotations

import math

import envs  # noqa: F401  (sets the CPU XLA flag before any JAX computation)
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs.fetch import TASKS, make_fetch
from envs.fetch import model as fm
from envs.fetch.physics import BoxBoxContacts
from envs.fetch.positions import FIELDS, position_stage
from compiles import count_compiles

ROW_ULPS = 8
ROUNDING = 1e-6  # float32 rounding of O(1) positions, a few operations' worth (as test_fetch_physics_options)
NUDGE_RATIO = 4.0  # the env's steps after the host constant, against those after MJX's moved one float32 step
B_EPISODES, K_STEPS = 16, 5
EPS32 = float(np.finfo(np.float32).eps)
POSITION_STAGE = {".qpos"} | {"." + path for path in FIELDS}

TOY = """
<mujoco>
  <worldbody>
    <body name="arm" pos="1 0 0">
      <joint name="hinge" type="hinge" axis="0 0 1"/>
      <geom type="sphere" size="0.1" pos="1 0 0" mass="2"/>
      <site name="tip" pos="1 0 0"/>
    </body>
    <body name="ball">
      <freejoint/>
      <geom type="box" size="0.1 0.1 0.1" mass="1"/>
    </body>
    <body name="target" mocap="true"/>
  </worldbody>
</mujoco>
"""


def _leaves(tree) -> dict:
    return {jax.tree_util.keystr(p): np.asarray(v) for p, v in jax.tree_util.tree_flatten_with_path(tree)[0]}


def _toy():
    model = mujoco.MjModel.from_xml_string(TOY)
    data = mjx.make_data(mjx.put_model(model))
    data = data.replace(
        qpos=jnp.asarray([math.pi / 2, 0.0, 2.0, 3.0, 2.0, 0.0, 0.0, 0.0], jnp.float32),  # hinge, free (xyz, quat)
        mocap_pos=jnp.asarray([[0.0, 0.0, 5.0]], jnp.float32),
        mocap_quat=jnp.asarray([[0.0, 0.0, 0.0, 2.0]], jnp.float32),  # 180 degrees about z, unnormalised
        qvel=jnp.arange(7, dtype=jnp.float32),
    )
    return model, data


def test_position_stage_by_hand():
    """The arm: a hinge at (1, 0, 0) turned 90 degrees about z, its 2 kg sphere and its site 1 m out along the
    body's x, i.e. at (1, 1, 0); the ball: a free 1 kg box at (0, 2, 3) with the quaternion (2, 0, 0, 0), which
    qpos gets back normalised; the mocap body at (0, 0, 5), turned 180 degrees about z."""
    model, data = _toy()
    out = position_stage(model, data)
    arm, ball, target = 1, 2, 3
    rot90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    close = dict(rtol=0, atol=1e-6)  # float32 rounding of O(1) values
    np.testing.assert_allclose(out.xpos[arm], [1.0, 0.0, 0.0], **close)
    np.testing.assert_allclose(out.xmat[arm], rot90, **close)
    np.testing.assert_allclose(out.site_xpos[0], [1.0, 1.0, 0.0], **close)
    np.testing.assert_allclose(out.xipos[arm], [1.0, 1.0, 0.0], **close)
    np.testing.assert_allclose(out.geom_xpos[0], [1.0, 1.0, 0.0], **close)
    np.testing.assert_allclose(out.geom_xmat[0], rot90, **close)
    np.testing.assert_allclose(out.xanchor[0], [1.0, 0.0, 0.0], **close)
    np.testing.assert_allclose(out.xaxis[0], [0.0, 0.0, 1.0], **close)
    np.testing.assert_allclose(out.xpos[ball], [0.0, 2.0, 3.0], **close)
    np.testing.assert_allclose(out.qpos[1:], [0.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0], **close)
    np.testing.assert_allclose(out.xpos[target], [0.0, 0.0, 5.0], **close)
    np.testing.assert_allclose(out.xquat[target], [0.0, 0.0, 0.0, 1.0], **close)
    np.testing.assert_allclose(out.xmat[target], np.diag([-1.0, -1.0, 1.0]), **close)
    # subtree centres of mass: each moving body its own; the world's (2 (1, 1, 0) + 1 (0, 2, 3)) / 3
    np.testing.assert_allclose(out.subtree_com[arm], [1.0, 1.0, 0.0], **close)
    np.testing.assert_allclose(out.subtree_com[0], [2 / 3, 4 / 3, 1.0], **close)
    # cdof: the hinge is (axis, axis x (com - anchor)) = ((0, 0, 1), (0, 0, 1) x (0, 1, 0)); the free joint's
    # three translations, then its rotations about the world axes (its anchor is its com: no moment arm)
    np.testing.assert_allclose(out.cdof[0], [0, 0, 1, -1, 0, 0], **close)
    np.testing.assert_allclose(out.cdof[1:4], np.eye(3, 6, 3), **close)
    np.testing.assert_allclose(out.cdof[4:7], np.eye(3, 6), **close)
    # cinert of the arm about its own com: the sphere's 2/5 m r^2 = 0.008 on the diagonal, no offset, mass 2
    np.testing.assert_allclose(out._impl.cinert[arm], [0.008, 0.008, 0.008, 0, 0, 0, 0, 0, 0, 2], **close)
    # MJX's dtypes and shapes, and everything outside the position stage copied
    a, b = _leaves(out), _leaves(data)
    assert a.keys() == b.keys()
    for name in a:
        assert a[name].shape == b[name].shape and a[name].dtype == b[name].dtype, name
        if name not in POSITION_STAGE:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_position_stage_refuses_a_batch_in_one_line():
    model, data = _toy()
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), data)
    with pytest.raises(ValueError, match=r"^data.qpos has shape \(2, 8\), the model needs \(8,\): one state, unbatched$"):
        position_stage(model, batch)


def test_fetch_setup_state_compiles_nothing():
    """The setup state, and the reset's trace that bakes it in, run no XLA compile (before: one MJX program,
    26 s of a cold start on an H200)."""
    env = make_fetch("Push")
    key = jax.random.PRNGKey(0)
    (setup, state), compiles = count_compiles(lambda: (env._setup_data(), jax.eval_shape(env.reset, key)))
    assert compiles == 0
    assert not isinstance(setup.xpos, jax.core.Tracer) and setup.xpos.dtype == jnp.float32
    assert state.obs["observation"].shape == (25,)


@pytest.mark.parametrize("task,puck_hand", [("Push", "sphere"), ("Slide", "cylinder")])
def test_env_build_gives_the_eager_jax_values_with_few_compiles(task, puck_hand):
    """The template data and the collision models are built with NumPy and transferred, not by eager JAX ops
    (each an XLA compile: 25 in a FetchPush build before, 6 now, all inside MJX's own put_model and
    make_data, which run on the host's CPU device: the next test). The values are those of the eager JAX construction bit for bit: each entry is one correctly
    rounded IEEE operation on the same inputs (a float64 -> float32 cast; a multiply by 0 or 1 and one add)."""
    env, compiles = count_compiles(lambda: make_fetch(task, puck_hand=puck_hand))
    assert compiles <= 6
    setup = fm.env_setup(fm.original_model(task), task)
    eager = mjx.make_data(env.mjx_model)
    eager = eager.replace(qpos=jnp.asarray(setup.qpos, eager.qpos.dtype), qvel=jnp.asarray(setup.qvel, eager.qvel.dtype),
                          time=jnp.asarray(setup.time, eager.time.dtype))
    a, b = _leaves(env._data0), _leaves(eager)
    assert a.keys() == b.keys()
    for name in a:
        assert a[name].dtype == b[name].dtype, name
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    m, mx = env.mj_model, env.mjx_model
    boxes = BoxBoxContacts(m)
    grown = mx.geom_size + jnp.asarray(boxes.inflate, mx.geom_size.dtype)[:, None] * jnp.asarray(boxes.is_box)[:, None]
    np.testing.assert_array_equal(np.asarray(boxes.collision_model(mx).geom_size), np.asarray(grown))
    assert np.any(np.asarray(grown) != np.asarray(mx.geom_size))  # the fingers and the palm did grow
    if puck_hand == "cylinder":
        cyl = fm.puck_hand_cylinder(m)
        want = mx.geom_size.at[cyl.geom, 0].add(cyl.margin)
        np.testing.assert_array_equal(np.asarray(cyl.collision_model(mx).geom_size), np.asarray(want))


def test_mjx_model_built_on_the_host_device_is_mjx_own():
    """MJX's `put_model` / `make_data` run on the host's CPU device and the results go to MJX's default device
    in one transfer (`envs.fetch.env.device_model_and_data`): their 6 eager ops then compile for XLA:CPU, not
    the accelerator, before the start lines. On two CPU devices (the host taken to be device 1): the same
    leaves as MJX's plain build on device 0 (bits, dtypes, weak types, device, committed), and the eager ops ran
    on device 1 (tests/scripts/two_devices_host_build.py)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from tqc_platform import configure_cpu_xla_flags

    env = dict(os.environ)
    if "XLA_FLAGS" not in env:
        configure_cpu_xla_flags(env)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    script = Path(__file__).resolve().parent / "scripts" / "two_devices_host_build.py"
    out = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and out.stdout.strip().endswith("OK"), out.stdout[-3000:] + out.stderr[-3000:]


def test_host_device_is_the_default_on_a_cpu_machine():
    from tqc_platform import host_device

    if jax.default_backend() == "cpu":
        assert host_device() == jax.devices()[0]  # so the env build places everything as before


# ------------------------------------------------------------------------------- against MJX (compiles)
def _mjx_setup(env):
    """What the env computed before: its own MJX position stage, compiled, on the setup state."""
    return jax.jit(env._refresh_positions)(env._data0)


def _assert_close_rows(host: np.ndarray, ref: np.ndarray, name: str) -> float:
    """Per row, |host - ref| <= ROW_ULPS eps32 max|ref row|; returns the worst ratio to eps32 x the row's scale."""
    diff = np.abs(host.astype(np.float64) - ref.astype(np.float64)).reshape(ref.shape[0], -1)
    scale = np.abs(ref.astype(np.float64)).reshape(ref.shape[0], -1).max(axis=1, keepdims=True)
    bound = ROW_ULPS * EPS32 * scale
    assert np.all(diff <= bound), f"{name}: row {int(np.argmax((diff - bound).max(axis=1)))} differs by {diff.max():.3g}"
    return float(np.max(diff / np.maximum(EPS32 * scale, np.finfo(np.float64).tiny)))


@pytest.mark.slow
@pytest.mark.parametrize("task,puck_hand", [(t, "sphere") for t in TASKS] + [("Slide", "cylinder")])
def test_setup_state_matches_mjx(task, puck_hand):
    env = make_fetch(task, puck_hand=puck_hand)
    host, ref = _leaves(env._setup_data()), _leaves(_mjx_setup(env))
    assert host.keys() == ref.keys()
    worst = 0.0
    for name in ref:
        assert host[name].shape == ref[name].shape and host[name].dtype == ref[name].dtype, name
        if name in POSITION_STAGE and ref[name].size:
            worst = max(worst, _assert_close_rows(host[name], ref[name], name))
        else:
            np.testing.assert_array_equal(host[name], ref[name], err_msg=name)
    print(f"\n{task} ({puck_hand}) setup state, host vs MJX: at most {worst:.2f} eps32 of a row's scale")


def _nudged(data: mjx.Data) -> mjx.Data:
    """`data` with every float of its position stage moved one float32 step up: the yardstick of rounding."""
    up = {path: jnp.asarray(np.nextafter(np.asarray(_at(data, path)), np.float32(np.inf))) for path in FIELDS}
    return data.tree_replace(up)


def _at(tree, path: str):
    for part in path.split("."):
        tree = getattr(tree, part)
    return tree


@pytest.mark.slow
@pytest.mark.parametrize("task", ["Reach", "Push"])
def test_env_outputs_match_the_mjx_constant(task):
    """The env before (its setup state from MJX) and now (from C MuJoCo), from the same keys: the reset
    observations to float32 rounding and the same success flags; then K random env steps (one compiled
    rollout, called on each). The step reads the gripper's pose from the cached state (the mocap target), and
    its first step turns a float32 step of that pose (~1e-7 m) into up to 4e-5 (Reach) or 7e-4 (Push) in the
    observation (the weld and a 4-iteration solver; the fingers on the table in Push): so the steps are judged
    against MJX's own constant moved by one float32 step (`_nudged`), per episode the largest observation
    difference over the K steps, its median and its maximum over the episodes within `NUDGE_RATIO` x the
    nudged constant's (measured: Reach 1.5 / 0.8, Push 1.1 / 1.2), and the success flags equal wherever the
    goal distance is further from the threshold than that difference."""
    keys = jax.random.split(jax.random.PRNGKey(11), B_EPISODES)
    actions = jax.random.uniform(jax.random.PRNGKey(12), (B_EPISODES, K_STEPS, 4), minval=-1.0, maxval=1.0)
    now, before, nudged = make_fetch(task), make_fetch(task), make_fetch(task)
    before._setup_positions = _mjx_setup(before)
    nudged._setup_positions = _nudged(before._setup_positions)
    resets = [jax.jit(jax.vmap(env.reset))(keys) for env in (now, before, nudged)]
    for k in resets[0].obs:
        np.testing.assert_allclose(np.asarray(resets[0].obs[k]), np.asarray(resets[1].obs[k]), rtol=0, atol=ROUNDING)
    np.testing.assert_array_equal(np.asarray(resets[0].info["is_success"]), np.asarray(resets[1].info["is_success"]))

    def one(state, acts):
        def body(s, a):
            s = now.step(s, a)
            return s, (s.obs["observation"], s.obs["achieved_goal"], s.info["is_success"])

        return jax.lax.scan(body, state, acts)[1]

    roll = jax.jit(jax.vmap(one))
    (obs_now, ag_now, suc_now), (obs_before, ag_before, suc_before), (obs_nudged, _, _) = (
        [np.asarray(x) for x in roll(s, actions)] for s in resets)
    err_now = np.abs(obs_now - obs_before).max(axis=(1, 2))  # per episode
    err_nudged = np.abs(obs_nudged - obs_before).max(axis=(1, 2))
    print(f"\n{task}: largest observation difference per episode over {K_STEPS} steps, median / max: "
          f"C MuJoCo constant {np.median(err_now):.1e} / {err_now.max():.1e}, "
          f"MJX's nudged by one float32 step {np.median(err_nudged):.1e} / {err_nudged.max():.1e}")
    assert np.median(err_now) <= NUDGE_RATIO * np.median(err_nudged)
    assert err_now.max() <= NUDGE_RATIO * err_nudged.max()
    goal = np.asarray(resets[0].obs["desired_goal"])[:, None, :]
    margin = np.abs(np.linalg.norm(ag_before - goal, axis=-1) - now.distance_threshold)
    clear = margin > err_now.max()
    np.testing.assert_array_equal(suc_now[clear], suc_before[clear])
