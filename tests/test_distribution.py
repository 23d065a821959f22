"""`scripts/evaluate.py --run RUN_DIR --plot-distribution OUT.png` (tqc_jax/analysis/return_distribution.py) on tiny runs."""

import json
import shutil

import numpy as np
import pytest

import tiny
from tqc_jax.cli.main import EXIT_BAD_INPUT, evaluate_main, train_main

# toy_counting: reward 1 every step, never terminates, a 5-step time limit. So every Monte-Carlo return from
# the start state is exactly 1 + g + g^2 + g^3 + g^4 whatever the policy does (g = gamma = 0.99: 4.9010).
AGENT = tiny.flags(*tiny.TQC_FLAGS)
TINY = tiny.args("toy_counting", "--buffer.capacity", "2000", "--loop.eval-every", "0", "--loop.num-eval-envs", "2",
                 "--log.no-tensorboard", "--total-steps", "200", drop=tiny.TQC_FLAGS)


@pytest.fixture(scope="module")
def tqc_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("dist") / "tqc"
    assert train_main(TINY + AGENT + ["--run-dir", str(d)]) == 0
    return d


def test_plot_distribution_writes_the_figure_and_sane_numbers(tqc_run, tmp_path, capsys):
    out = tmp_path / "dist.png"
    assert evaluate_main(["--run", str(tqc_run), "--plot-distribution", str(out), "--episodes", "64"]) == 0
    assert "start-state atoms mean" in capsys.readouterr().out
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 10_000
    data = json.loads(out.with_suffix(".json").read_text())
    c, n = 2, 5
    assert data["n_truncated"] == 2 and len(data["levels"]) == c * n
    np.testing.assert_allclose(data["levels"], (np.arange(10) + 0.5) / 10)
    atoms = np.asarray(data["atoms"])
    assert atoms.shape == (len(data["steps"]), c * n) and np.isfinite(atoms).all()
    assert np.all(np.diff(atoms, axis=1) >= 0), "pooled atoms are sorted"
    assert data["steps"][0] == 0 and data["steps"][-1] == data["episode_length"] - 1 == 4
    np.testing.assert_array_equal(atoms[0], data["start_atoms"])
    mc = np.asarray(data["mc_returns"])
    assert mc.shape == (64,) and np.isfinite(mc).all() and np.isfinite(data["mc_soft_returns"]).all()
    np.testing.assert_allclose(mc, sum(0.99**t for t in range(5)), rtol=1e-5)  # exact, see TINY
    assert data["mc_truncated_fraction"] == 1.0  # the time limit ends every toy_counting episode
    assert data["episode_return"] == 5.0
    # The soft return adds the entropy bonus -alpha log pi of steps 1..4 only (the first action is fixed).
    assert data["alpha"] > 0 and not np.allclose(data["mc_soft_returns"], mc)
    assert data["summary"]["mc_mean"] == pytest.approx(float(mc.mean()))


def test_bad_runs_are_one_line_errors(tqc_run, tmp_path, capsys):
    out = str(tmp_path / "x.png")
    no_ckpt = tmp_path / "no_ckpt"
    no_ckpt.mkdir()
    shutil.copy(tqc_run / "config.json", no_ckpt / "config.json")
    sac = tmp_path / "sac"
    assert train_main(TINY + ["--algo", "sac", "--run-dir", str(sac)]) == 0
    capsys.readouterr()
    cases = [
        (["--run", str(no_ckpt)], f"--run {no_ckpt}: no checkpoint under {no_ckpt / 'checkpoints'}"),
        (["--run", str(sac)], f"--run {sac}: a sac run has no quantile critics; --plot-distribution needs a TQC run"),
        (["--run", str(tmp_path / "nothing")], "no config.json there"),
        (["--policy", str(tqc_run / "policy")], "--plot-distribution needs --run RUN_DIR"),
    ]
    for args, message in cases:
        assert evaluate_main(args + ["--plot-distribution", out]) == EXIT_BAD_INPUT
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and message in err and "\n" not in err, err
    assert evaluate_main(["--run", str(tqc_run), "--plot-distribution", str(tmp_path / "x.pdf")]) == EXIT_BAD_INPUT
    assert "give a .png path" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


class NoisyRewardEnv:
    """Reward = N(0, 1) from a typed key in data["sampler"]["rng"] + N(0, 1) from raw key data in
    info["noise_key"]; actions do nothing. So Monte-Carlo returns from one state differ between episodes
    only if both keys are redrawn per episode (none is `data.key`)."""

    def __new__(cls):
        import jax
        import jax.numpy as jnp

        from envs.core import Env, make_state

        class _Env(Env):
            name = "noisy_reward"
            episode_length = 4

            @property
            def action_size(self):
                return 1

            def reset(self, key):
                k_typed, k_raw = jax.random.split(key)
                data = {"t": jnp.zeros((), jnp.float32), "sampler": {"rng": jax.random.wrap_key_data(k_typed)}}
                return make_state(data, jnp.zeros((2,), jnp.float32), info={"noise_key": k_raw})

            def step(self, state, action):
                rng, r1 = jax.random.split(state.data["sampler"]["rng"])
                raw, r2 = jax.random.split(state.info["noise_key"])
                reward = jax.random.normal(r1) + jax.random.normal(r2)
                data = {"t": state.data["t"] + 1.0, "sampler": {"rng": rng}}
                return make_state(data, jnp.stack([data["t"], 0.0]), reward=reward,
                                  info=dict(state.info, noise_key=raw))

        return _Env()


def test_mc_returns_redraw_every_env_key_wherever_it_lives():
    import jax
    import jax.numpy as jnp

    import toy_envs
    from tqc_jax.config import LoopConfig, TQCConfig, TrainConfig
    from tqc_jax.analysis.return_distribution import env_key_paths, mc_returns, redraw_env_keys
    from tqc_jax.training.programs import Trainer

    cfg = TrainConfig(env="noisy_reward", agent=TQCConfig(n_quantiles=3, n_critics=2, drop_per_critic=1,
                                                          actor_hidden=(8,), critic_hidden=(8,)),
                      loop=LoopConfig(num_envs=2, total_steps=10, learning_starts=0, batch_size=4))
    loop = Trainer(cfg, env=NoisyRewardEnv()).loop
    agent_state = loop.agent.init(jax.random.PRNGKey(0))
    s0 = loop.eval_env.reset(jax.random.PRNGKey(1))
    assert env_key_paths(s0) == ["data/sampler/rng", "info/noise_key"]
    g, g_soft, truncated = jax.jit(lambda k: mc_returns(loop, agent_state, s0, jnp.zeros(1), k, 16))(
        jax.random.PRNGKey(2))
    g = np.asarray(g)
    assert len(np.unique(g)) == 16 and g.std() > 0.5  # sum of 4 steps of N(0, 2): std 2.8 expected
    assert np.all(np.asarray(truncated) == 1.0)
    # A state without keys is left as it is (its steps are deterministic given the state).
    counting = toy_envs.CountingEnv().reset(jax.random.PRNGKey(0))
    assert env_key_paths(counting) == []
    batch = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), counting)
    jax.tree_util.tree_map(np.testing.assert_array_equal, redraw_env_keys(batch, jax.random.PRNGKey(3)), batch)
