"""MuJoCo Playground's DM Control Suite through `envs.make("playground:<Task>")` (envs/playground.py).

The tests that need Playground skip when it is not installed (`pip install -e ".[playground]"`); the
missing-package error is tested everywhere by hiding the package.
"""

import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
import tiny
from envs import playground
from tqc_jax.cli.main import EXIT_BAD_INPUT, train_main

SKIP_REASON = 'MuJoCo Playground is not installed (pip install -e ".[playground]")'


@pytest.fixture
def hide_playground(monkeypatch):
    """Makes `mujoco_playground` unimportable, as if it were not installed."""
    for name in [m for m in sys.modules if m == "mujoco_playground" or m.startswith("mujoco_playground.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "mujoco_playground", None)


def test_missing_package_is_one_line_saying_how_to_install(hide_playground):
    assert not playground.is_installed()
    assert not [n for n in envs.list_envs() if n.startswith("playground:")]
    with pytest.raises(ValueError, match=r'pip install -e "\.\[playground\]"') as info:
        envs.make("playground:CartpoleBalance")
    assert isinstance(info.value, ImportError) and "\n" not in str(info.value)
    # A DM Control name without the prefix points at the prefixed one and the install.
    with pytest.raises(ValueError, match=r"Did you mean playground:CheetahRun \(needs pip install"):
        envs.make("CheetahRun")


def test_missing_package_on_the_cli(hide_playground, capsys):
    assert train_main(["--env", "playground:CartpoleBalance", "--log.no-progress-bar"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: MuJoCo Playground") and 'pip install -e ".[playground]"' in err
    assert len(err.splitlines()) == 1


def test_import_envs_and_list_envs_do_not_import_playground():
    script = Path(__file__).parent / "scripts" / "list_envs.py"
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "False"


# ---------------------------------------------------------------------------------------------------------
# With Playground installed.


@pytest.fixture(scope="module")
def suite():
    pytest.importorskip("mujoco_playground", reason=SKIP_REASON)
    return playground.dm_control_suite()


def test_names_match_the_installed_package(suite):
    assert set(playground.DM_CONTROL_ENVS) | set(playground.NOT_LOADING) == set(suite.ALL_ENVS)
    assert {"playground:" + n for n in playground.DM_CONTROL_ENVS} <= set(envs.list_envs())
    assert not {"playground:" + n for n in playground.NOT_LOADING} & set(envs.list_envs())
    for task in playground.NOT_LOADING:  # if this fails, the task loads now: list it in DM_CONTROL_ENVS
        with pytest.raises(ValueError, match=rf"'playground:{task}' does not load with mujoco 3\.11"):
            envs.make("playground:" + task)


def test_bad_names_and_overrides(suite):
    with pytest.raises(ValueError, match=r"unknown Playground env 'playground:CheetaRun'.*Did you mean playground:CheetahRun\?"):
        envs.make("playground:CheetaRun")
    with pytest.raises(ValueError, match=r"has no override 'vision'; valid overrides: action_repeat, ctrl_dt, episode_length, impl"):
        envs.make("playground:CartpoleBalance", vision=True)
    with pytest.raises(ValueError, match=r"action_repeat must be a positive int, got 0"):
        envs.make("playground:CartpoleBalance", action_repeat=0)


def test_defaults_episode_length_and_action_repeat(suite):
    env = envs.make("playground:CartpoleBalance")
    cfg = suite.get_default_config("CartpoleBalance")
    assert env.playground_env.mjx_model.impl.value == "jax"  # no warp needed
    assert (env.episode_length, env.action_repeat) == (cfg.episode_length // cfg.action_repeat, cfg.action_repeat) == (1000, 1)
    assert (env.action_size, env.observation_size) == (1, 5)
    env = envs.make("playground:CartpoleBalance", episode_length=1000, action_repeat=3)
    assert (env.episode_length, env.playground_episode_length) == (334, 1000)  # ceil, as Brax's EpisodeWrapper
    assert env.dt == pytest.approx(3 * cfg.ctrl_dt)


class TerminatesWhenTipped:
    """Playground's CartpoleBalance with a termination (the pole past 0.08 rad): DM Control tasks only
    terminate on NaN, so this is how the comparison crosses terminations."""

    def __init__(self, env):
        self.env = env
        self.action_size = env.action_size
        self.observation_size = env.observation_size
        self.dt = env.dt

    def reset(self, key):
        return self.env.reset(key)

    def step(self, state, action):
        s = self.env.step(state, action)
        return s.replace(done=jnp.maximum(s.done, (jnp.abs(s.data.qpos[1]) > 0.08).astype(s.done.dtype)))


def compare_with_playground(ours, reference, episode_length, num_envs=2, num_steps=60, seed=0):
    """Steps `envs.VectorEnv(ours)` and, env by env, the Playground env `reference` itself with the same
    actions and reset keys; returns how many terminations and truncations were crossed."""
    vec = envs.VectorEnv(ours, num_envs)
    assert vec.episode_length == episode_length
    vec_step = jax.jit(vec.step)
    ref_reset, ref_step = jax.jit(reference.reset), jax.jit(reference.step)
    actions = jax.random.uniform(jax.random.PRNGKey(seed + 1), (num_steps, num_envs, ours.action_size), minval=-1, maxval=1)

    key = jax.random.PRNGKey(seed)
    vstate = jax.jit(vec.reset)(key)
    key, k = jax.random.split(key)  # VectorEnv's key schedule: one split per reset and per step
    ref = [ref_reset(k_i) for k_i in jax.random.split(k, num_envs)]
    steps, returns, crossed = [0] * num_envs, [0.0] * num_envs, {"terminated": 0, "truncated": 0}
    # Ours and Playground run the same MJX code in one process; only the batching (VectorEnv's vmap vs one
    # env) changes XLA's fused code, hence the last float32 bits. Worst |ours - ref| / (atol + rtol |ref|)
    # over these 60 steps: 6.5e-3 native (Xeon, AVX-512), 6.1e-3 with --xla_cpu_max_isa=SSE4_2 (margin > 150x);
    # returns (rtol 1e-4): 1.5e-3 of the bound on both.
    close = dict(rtol=1e-5, atol=1e-5)
    for t in range(num_steps):
        vstate, tr = vec_step(vstate, actions[t])
        tr, obs_after = jax.device_get((tr, vstate.env.obs))
        key, k = jax.random.split(key)
        fresh = jax.random.split(k, num_envs)
        for i in range(num_envs):
            np.testing.assert_allclose(tr.obs[i], ref[i].obs, **close, err_msg=f"obs, step {t}, env {i}")
            nxt = ref_step(ref[i], actions[t, i])
            steps[i] += 1
            returns[i] += float(nxt.reward)
            terminated, truncated = float(nxt.done), float(steps[i] >= episode_length)
            np.testing.assert_allclose(tr.next_obs[i], nxt.obs, **close, err_msg=f"next_obs, step {t}, env {i}")
            np.testing.assert_allclose(tr.reward[i], nxt.reward, **close, err_msg=f"reward, step {t}, env {i}")
            assert (float(tr.terminated[i]), float(tr.truncated[i])) == (terminated, truncated), (t, i)
            assert float(tr.done[i]) == max(terminated, truncated)
            if terminated or truncated:
                assert int(tr.episode_length[i]) == steps[i]
                np.testing.assert_allclose(tr.episode_return[i], returns[i], rtol=1e-4)
                crossed["terminated"] += terminated > 0
                crossed["truncated"] += truncated > 0 and not terminated
                ref[i], steps[i], returns[i] = ref_reset(fresh[i]), 0, 0.0
            else:
                ref[i] = nxt
            np.testing.assert_allclose(obs_after[i], ref[i].obs, **close, err_msg=f"obs after step {t}, env {i}")
    return crossed


def test_matches_playground_step_for_step_across_time_limits(suite):
    ours = envs.make("playground:CartpoleBalance", episode_length=25)
    reference = suite.load("CartpoleBalance", config_overrides={"impl": "jax"})
    crossed = compare_with_playground(ours, reference, episode_length=25)
    assert crossed == {"terminated": 0, "truncated": 2 * 2}  # 60 steps: each env truncated at 25 and 50


@pytest.mark.slow  # compiles Playground's CartpoleBalance again (the time-limit comparison is the smoke test)
def test_matches_playground_step_for_step_across_terminations(suite):
    reference = TerminatesWhenTipped(suite.load("CartpoleBalance", config_overrides={"impl": "jax"}))
    ours = playground.PlaygroundTask(reference, "tipping_cartpole", episode_length=30)
    crossed = compare_with_playground(ours, reference, episode_length=30)
    assert crossed["terminated"] >= 2 and crossed["truncated"] >= 1, crossed


@pytest.mark.slow  # compiles CartpoleBalance with action repeats (4 MJX programs)
def test_action_repeat_sums_rewards_and_stops_at_termination(suite):
    raw = suite.load("CartpoleBalance", config_overrides={"impl": "jax"})
    ours = envs.make("playground:CartpoleBalance", action_repeat=3)
    ref_reset, ref_step = jax.jit(raw.reset), jax.jit(raw.step)
    step = jax.jit(ours.step)
    key = jax.random.PRNGKey(3)
    state, ref = jax.jit(ours.reset)(key), ref_reset(key)
    for t in range(4):
        a = jnp.full((1,), 0.5 - 0.3 * t)
        state = step(state, a)
        total = 0.0
        for _ in range(3):
            ref = ref_step(ref, a)
            total += float(ref.reward)
        # As in compare_with_playground: summed rewards use 4e-3 of rtol 1e-5, native and SSE4_2 alike.
        np.testing.assert_allclose(state.obs, ref.obs, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(state.reward, total, rtol=1e-5)
        assert float(state.terminated) == 0.0
    # A termination inside the repeat ends it: the state and reward stop at the terminating step.
    tipping = TerminatesWhenTipped(raw)
    ours = playground.PlaygroundTask(tipping, "tipping_cartpole", episode_length=1000, action_repeat=50)
    state = jax.jit(ours.step)(jax.jit(ours.reset)(key), jnp.ones((1,)))
    ref, total = ref_reset(key), 0.0
    tip_step = jax.jit(tipping.step)
    for n in range(1, 51):
        ref = tip_step(ref, jnp.ones((1,)))
        total += float(ref.reward)
        if float(ref.done):
            break
    assert float(ref.done) == 1.0 and n < 50, n
    assert float(state.terminated) == 1.0
    np.testing.assert_allclose(state.obs, ref.obs, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(state.reward, total, rtol=1e-4)


def test_presets_resolve_on_the_cli(suite):
    from tqc_jax.cli.main import parse_train_args
    from tqc_jax.config.presets import PRESETS

    names = [n for n in PRESETS if n.startswith("playground:")]
    assert {"playground:CheetahRun", "playground:WalkerWalk", "playground:HopperHop", "playground:HumanoidRun"} <= set(names)
    assert set(names) <= set(envs.list_envs())
    cfg = parse_train_args(["--env", "playground:CheetahRun", "--algo", "sac"]).config
    # Playground's Brax SAC setting for CheetahRun (tqc_jax/config/presets.py), carried over to the SAC baseline.
    assert (cfg.algo, cfg.loop.num_envs, cfg.loop.batch_size, cfg.loop.grad_updates_per_step) == ("sac", 128, 512, 8)
    assert (cfg.loop.total_steps, cfg.agent.critic_lr, cfg.agent.critic_layer_norm) == (10_000_000, 1e-3, True)


@pytest.mark.slow  # compiles the training chunk and evaluation over MJX CartpoleBalance
def test_tiny_training_run_on_the_cli(suite, tmp_path):
    d = tmp_path / "run"
    argv = tiny.args("playground:CartpoleBalance", "--algo", "tqc", "--episode-length", "50",
                     "--loop.grad-updates-per-step", "1", "--loop.eval-every", "200", "--loop.num-eval-envs", "2",
                     "--total-steps", "200", "--log.no-tensorboard", "--run-dir", str(d))
    assert train_main(argv) == 0
    summary = json.loads((d / "summary.json").read_text())["summary"]
    assert summary["env"] == "playground:CartpoleBalance" and summary["env_steps"] == 200
    # Every step of CartpoleBalance is rewarded in (0, 1]: a 50-step episode returns between 0 and 50.
    assert 0.0 < summary["final"]["eval_return"] <= 50.0
    assert (d / "policy" / "actor.npz").is_file()
