"""The Fetch envs' cheaper reset and their ``substeps`` option (docs/ENV_FETCH.md, "Reset" and "Substeps").

* Reset: `FetchEnv.reset_to` rewrites only the object's entries of a cached position stage; the reference
  `FetchEnv.reset_to_full` runs ``mjx.kinematics`` + ``mjx.com_pos`` on the whole tree (what the env did
  before, and what the original's ``mj_forward`` does). From the same keys both give the same observation
  and the same next env steps; every field of the MJX data outside the position stage is identical, and
  every position-stage field agrees to float32 rounding. The cached stage is MJX's own here
  (`mjx_constant_env`); the env's, from C MuJoCo, is checked against it in tests/test_fetch_positions.py.
* ``substeps``: the control period stays 0.04 s (timestep x substeps), bad values are refused with a one-line
  error naming the value, and the default is the original's 20 x 0.002 s, the model untouched.

Tolerances: positions are O(1 m), so float32 rounding is ~1.2e-7 per operation; `ROUNDING` allows a few
operations' worth. Where the two resets read the same inputs through the same compiled step, the next
steps agree to that same rounding: without contact, a difference of 1e-7 in a reset position is not
amplified over a few steps (measured: the trajectories are bit-identical on this machine, docs/ENV_FETCH.md).
"""

from __future__ import annotations

import envs  # noqa: F401  (sets the CPU XLA flag before any JAX computation)
import jax
import numpy as np
import pytest

from envs.fetch import TASKS, make_fetch
from envs.fetch import model as fm

B = 16  # resets compared per task
K = 5  # env steps compared after the reset
ROUNDING = 1e-6  # float32 rounding of O(1) positions, a few operations' worth
# Fields of mjx.Data written by mjx.kinematics and mjx.com_pos (the position stage); all others must be equal.
POSITION_STAGE = {
    ".qpos", ".xpos", ".xquat", ".xmat", ".xipos", ".ximat", ".xanchor", ".xaxis", ".geom_xpos", ".geom_xmat",
    ".site_xpos", ".site_xmat", ".subtree_com", ".cdof", "._impl.cinert",
}


def _leaves(tree) -> dict:
    return {jax.tree_util.keystr(p): np.asarray(v) for p, v in jax.tree_util.tree_flatten_with_path(tree)[0]}


def mjx_constant_env(task: str):
    """The env with its setup state from MJX's own position stage (compiled), so that `reset_to`'s rewrite of
    the object's entries is all that differs from `reset_to_full` (the env's setup state from C MuJoCo against
    MJX's: tests/test_fetch_positions.py)."""
    env = make_fetch(task)
    env._setup_positions = jax.jit(env._refresh_positions)(env._data0)
    return env


@pytest.fixture(scope="module", params=list(TASKS))
def resets(request):
    task = request.param
    env = mjx_constant_env(task)
    keys = jax.random.split(jax.random.PRNGKey(42), B)
    new = jax.jit(jax.vmap(env.reset))(keys)
    full = jax.jit(jax.vmap(lambda k: env.reset_to_full(*env.sample_reset(k))))(keys)
    return env, keys, new, full


@pytest.mark.slow
def test_cheap_reset_gives_the_full_reset_state(resets):
    env, _, new, full = resets
    for k in new.obs:
        np.testing.assert_allclose(np.asarray(new.obs[k]), np.asarray(full.obs[k]), rtol=0, atol=ROUNDING, err_msg=k)
    # 0/1 by a goal distance that the two resets give to ROUNDING: equal away from the threshold
    d = np.linalg.norm(np.asarray(full.obs["achieved_goal"]) - np.asarray(full.obs["desired_goal"]), axis=-1)
    clear = np.abs(d - env.distance_threshold) > 10 * ROUNDING
    np.testing.assert_array_equal(np.asarray(new.info["is_success"])[clear], np.asarray(full.info["is_success"])[clear])
    a, b = _leaves(new.data), _leaves(full.data)
    assert a.keys() == b.keys()
    for name in a:
        assert a[name].shape == b[name].shape and a[name].dtype == b[name].dtype, name
        if name in POSITION_STAGE:
            np.testing.assert_allclose(a[name], b[name], rtol=0, atol=ROUNDING, err_msg=name)
        else:  # copied from the same setup state by both resets (no arithmetic): exact
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    # the qpos layout and values are written exactly (copies; the object's xy is the sampled one)
    np.testing.assert_array_equal(a[".qpos"], b[".qpos"])
    if env.spec.has_object:
        xy = np.asarray(new.data.qpos)[:, env._obj_qpos : env._obj_qpos + 2]
        assert np.all(np.linalg.norm(xy - env.initial_gripper_xpos[:2], axis=1) >= fm.OBJECT_MIN_DIST - 1e-6)
        # the object did move between resets, so its entries were rewritten, not left at the setup state
        assert np.ptp(np.asarray(new.obs["achieved_goal"])[:, 0]) > 0.01


@pytest.mark.slow
@pytest.mark.parametrize("task", ["Push", "Slide"])
def test_cheap_reset_gives_the_same_next_steps(task):
    """K random env steps from both resets (one compiled rollout, called on each): the same observations."""
    env = mjx_constant_env(task)
    keys = jax.random.split(jax.random.PRNGKey(7), B)
    actions = jax.random.uniform(jax.random.PRNGKey(8), (B, K, 4), minval=-1.0, maxval=1.0)
    new = jax.jit(jax.vmap(env.reset))(keys)
    full = jax.jit(jax.vmap(lambda k: env.reset_to_full(*env.sample_reset(k))))(keys)

    def one(state, acts):
        def body(s, a):
            s = env.step(s, a)
            return s, s.obs

        return jax.lax.scan(body, state, acts)[1]

    roll = jax.jit(jax.vmap(one))
    ours, ref = roll(new, actions), roll(full, actions)
    for k in ours:
        a, b = np.asarray(ours[k]), np.asarray(ref[k])
        exact = bool((a == b).all())
        print(f"\n{task} {k}: max difference over {K} steps {np.abs(a - b).max():.1e} (bit-identical: {exact})")
        np.testing.assert_allclose(a, b, rtol=0, atol=ROUNDING, err_msg=k)


# ----------------------------------------------------------------------------------------------------
# substeps (cheap: no MJX stepping)
# ----------------------------------------------------------------------------------------------------
def test_substeps_keep_the_control_period():
    original = fm.original_model("Reach")
    for n in (20, 10, 5):
        env = envs.make("FetchReach", substeps=n)
        assert env.n_substeps == n
        assert env.dt == original.opt.timestep * fm.N_SUBSTEPS == pytest.approx(0.04, abs=1e-15)
        assert env.mj_model.opt.timestep * n == pytest.approx(0.04, rel=1e-12)
        assert env.mj_model.opt.timestep == original.opt.timestep * (fm.N_SUBSTEPS // n)
        assert float(env.mjx_model.opt.timestep) == pytest.approx(0.04 / n, rel=1e-7)


def test_default_substeps_leave_the_model_untouched():
    env = make_fetch("Push")
    assert env.n_substeps == fm.N_SUBSTEPS == 20
    assert env.mj_model.opt.timestep == fm.original_model("Push").opt.timestep == 0.002
    assert env.dt == 0.002 * 20
    assert "substeps" in envs.override_names("FetchPush")
    assert make_fetch("Push", substeps=20).mj_model.opt.timestep == env.mj_model.opt.timestep


@pytest.mark.parametrize("bad", [0, 3, 40, -5, 2.5, "10", True, None])
def test_bad_substeps_are_refused_in_one_line(bad):
    with pytest.raises(ValueError, match="substeps") as err:
        envs.make("FetchPush", substeps=bad)
    msg = str(err.value)
    assert "\n" not in msg and repr(bad) in msg and "1, 2, 4, 5, 10, 20" in msg
    with pytest.raises(ValueError, match="substeps"):
        fm.mjx_model("Push", 4, 8, substeps=bad)


def test_substeps_train_script_refuses_bad_input_in_one_line():
    """benchmarks/fetch_substeps_train.py: a bad --substeps or a non-Fetch env ends with exit 2, one line, no run."""
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    script = root / "benchmarks" / "fetch_substeps_train.py"
    for args, word in ([["--substeps", "3", "--", "--env", "FetchReach"], "substeps"],
                       [["--substeps", "10", "--", "--env", "inverted_pendulum"], "Fetch"]):
        proc = subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, cwd=root,
                              timeout=300)
        assert proc.returncode == 2, proc.stderr
        lines = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
        assert len(lines) == 1 and word in lines[0], proc.stderr
