"""Experiments: Monte-Carlo returns and the truncation rule (by hand), AUC and tables, q_estimates, a grid smoke run."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tiny
from tqc_jax.config import ConfigError, LoopConfig, TQCConfig, TrainConfig
from tqc_jax.analysis import overestimation as oe
from tqc_jax.run import stats
from tqc_jax.experiments import table
from tqc_jax.experiments.grid import GridConfig, cells, run_grid


def test_mc_returns_by_hand():
    # gamma = 0.5. Column 0 ends after step 2 (alive 0 at step 3): G2 = 3, G1 = 2 + .5 * 3 = 3.5,
    # G0 = 1 + .5 * 3.5 = 2.75, G3 = 0 (after the end; its reward 4 is ignored).
    # Column 1 runs all 4 steps: G3 = 1, G2 = 1 + .5 = 1.5, G1 = 1 + .75 = 1.75, G0 = 1 + .875 = 1.875.
    rewards = np.array([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0], [4.0, 1.0]])
    alive = np.array([[1, 1], [1, 1], [1, 1], [0, 1]], np.float32)
    np.testing.assert_allclose(oe.mc_returns(rewards, alive, 0.5), [[2.75, 1.875], [3.5, 1.75], [3.0, 1.5], [0.0, 1.0]])


def test_valid_steps_and_tail_horizon():
    # Column 0 terminated at step 2: every step of it counts (G exact). Column 1 was truncated after 4 steps:
    # with horizon 3 only steps with >= 3 steps left (t = 0, 1) count.
    alive = np.array([[1, 1], [1, 1], [1, 1], [0, 1]], np.float32)
    terminated = np.array([[0, 0], [0, 0], [1, 0], [0, 0]], np.float32)
    np.testing.assert_array_equal(oe.valid_steps(alive, terminated, 3), [[1, 1], [1, 1], [1, 0], [0, 0]])
    assert oe.tail_horizon(0.5, 0.1) == 4  # 0.5^3 = 0.125 > 0.1 >= 0.5^4 = 0.0625
    assert oe.tail_horizon(0.99, 0.01) == 459  # log(0.01) / log(0.99) = 458.2
    with pytest.raises(ValueError, match="tail_tol must be in"):
        oe.tail_horizon(0.99, 0.0)


def test_bias_stats_by_hand():
    alive = np.array([[1, 1], [1, 1], [1, 1], [0, 1]], np.float32)
    rollout = {"reward": np.array([[1.0, 1.0], [2.0, 1.0], [3.0, 1.0], [4.0, 1.0]]), "alive": alive,
               "terminated": np.array([[0, 0], [0, 0], [1, 0], [0, 0]], np.float32)}
    g = oe.mc_returns(rollout["reward"], alive, 0.5)
    rollout["q_mean"] = g + 1.0
    rollout["q_min"] = g - 2.0
    s = oe.bias_stats(rollout, 0.5, 3)
    # valid G: 2.75, 3.5, 3.0 (column 0) and 1.875, 1.75 (column 1): mean 12.875 / 5 = 2.575
    assert s["n_valid"] == 5 and s["mc_return"] == pytest.approx(2.575)
    assert s["bias_mean"] == pytest.approx(1.0) and s["bias_min"] == pytest.approx(-2.0)
    assert s["rel_bias_mean"] == pytest.approx(1.0 / 2.575)


def test_auc_and_table():
    # Trapezoids: (0 + 10) / 2 * 10 + (10 + 10) / 2 * 20 = 250 over a span of 30.
    assert stats.auc([0, 10, 30], [0, 10, 10]) == pytest.approx(250 / 30)
    assert stats.auc([5], [3.0]) == 3.0 and np.isnan(stats.auc([], []))
    hist = [[{"env_steps": 10, "eval_return": 0.0}, {"env_steps": 20}, {"env_steps": 30, "eval_return": 4.0}],
            [{"env_steps": 10, "eval_return": 2.0}, {"env_steps": 20}, {"env_steps": 30, "eval_return": 8.0}]]
    curve = stats.seed_curves(hist, "eval_return")
    assert curve == {"steps": [10, 30], "values": [[0.0, 4.0], [2.0, 8.0]]}
    fin = stats.final_summary(curve)
    assert fin["mean"] == 6.0 and fin["std"] == 2.0  # population std of (4, 8)
    a = stats.auc_summary(curve)
    assert a["per_seed"] == [2.0, 5.0] and a["mean"] == 3.5
    cell = {"label": "tqc d=2", "seeds": [0, 1], "final": fin, "auc": a, "wall_time_s": 12.3,
            "final_bias": {"mean": {"mean": 1.25, "std": 0.5}}}
    md = table.markdown_table([cell], "eval_return")
    assert "| tqc d=2 | 2 | 6.0 ± 2.0 | 3.5 ± 1.5 | 1.2 ± 0.5 | 12 |" in md


def test_q_estimates():
    from tqc_jax.agents.sac import SAC
    from tqc_jax.config import SACConfig
    from tqc_jax.agents.tqc import TQC

    obs, act = jnp.ones((3, 4)), jnp.zeros((3, 2))
    tqc = TQC(TQCConfig(n_quantiles=5, n_critics=3, actor_hidden=(8,), critic_hidden=(8,)), 4, 2)
    st = tqc.init(jax.random.PRNGKey(0))
    q = tqc.q_estimates(st, obs, act)["mean"]
    assert q.shape == (3,)
    np.testing.assert_allclose(q, np.asarray(tqc.critic_atoms(st, obs, act)).mean(axis=(0, 2)), rtol=1e-6)
    sac = SAC(SACConfig(actor_hidden=(8,), critic_hidden=(8,)), 4, 2)
    ss = sac.init(jax.random.PRNGKey(0))
    qs = sac.q_estimates(ss, obs, act)
    both = np.asarray(sac.q_values(ss.critic_params, obs, act))
    np.testing.assert_allclose(qs["mean"], both.mean(-1), rtol=1e-6)
    np.testing.assert_allclose(qs["min"], both.min(-1), rtol=1e-6)


BASE = tiny.GRID_BASE


def test_grid_cells_and_bad_input():
    g = GridConfig(env="toy_counting", algos=("tqc", "sac"), n_quantiles=(3, 5), drop_per_critic=(0, 2))
    labels = [c.label for c in cells(g, BASE)]
    # axes: vary one factor around the base (N=5, d=1, Nc=2); (5, 1, 2) is not repeated. main-first: the base
    # TQC cell and the baseline answer the main question, so they come first.
    assert labels == ["tqc N=5 d=1 Nc=2", "sac", "tqc N=3 d=1 Nc=2", "tqc N=5 d=0 Nc=2", "tqc N=5 d=2 Nc=2"]
    given = [c.label for c in cells(dataclasses.replace(g, order="given"), BASE)]
    assert given == ["tqc N=3 d=1 Nc=2", "tqc N=5 d=1 Nc=2", "tqc N=5 d=0 Nc=2", "tqc N=5 d=2 Nc=2", "sac"]
    prod = cells(GridConfig(algos=("tqc",), n_quantiles=(5, 10), drop_per_critic=(0, 2), tqc_grid="product"), BASE)
    assert len(prod) == 4
    with pytest.raises(ConfigError, match="grid cell N=3 d=3 Nc=2"):
        cells(GridConfig(algos=("tqc",), n_quantiles=(3,), drop_per_critic=(3,), tqc_grid="product"), BASE)
    with pytest.raises(ConfigError, match="'ppo' is not one of"):
        GridConfig(algos=("ppo",))
    with pytest.raises(ConfigError, match="num_seeds must be a positive integer, got 0"):
        GridConfig(num_seeds=0)


@pytest.mark.slow
def test_grid_smoke(tmp_path):
    # Counting env: reward 1 per step, truncated after 5 steps; gamma 0.5 and tail_tol 0.2 give a tail horizon
    # of 3, so steps 0-2 of each episode count.
    g = GridConfig(env="toy_counting", algos=("tqc", "sac"), num_seeds=2, bias_episodes=2, tail_tol=0.2,
                   out_dir=tmp_path / "grid")
    res = run_grid(g, BASE, log=lambda s: None)
    assert [c["label"] for c in res["cells"]] == ["tqc N=5 d=1 Nc=2", "sac"]
    for c in res["cells"]:
        assert c["seeds"] == [0, 1] and c["curve"]["steps"] == [100, 200]
        assert c["final"]["n"] == 2 and c["bias"]["steps"] == [100, 200]
        assert all(n == 2 * 3 for n in c["bias"]["n_valid"][0])
        assert np.isfinite(c["final_bias"]["mean"]["mean"])
    assert "min" in res["cells"][1]["final_bias"] and "soft_mean" in res["cells"][0]["final_bias"]
    stored = json.loads((tmp_path / "grid" / "results.json").read_text())
    assert stored["cells"][0]["label"] == "tqc N=5 d=1 Nc=2"
    for f in ("results.md", "curves.png", "bias.png"):
        assert (tmp_path / "grid" / f).is_file()
    # Every cell is an ordinary run directory; a second call keeps the finished cells instead of re-running them.
    assert (tmp_path / "grid" / "cells" / "tqc_N=5_d=1_Nc=2" / "seed_1" / "policy" / "actor.npz").is_file()
    lines = []
    again = run_grid(g, BASE, log=lines.append)
    assert [c["final"] for c in again["cells"]] == [c["final"] for c in res["cells"]]
    assert sum("already finished" in line for line in lines) == 2 and not again["remaining"]


class TestClock:
    """The grid's budget clock in a test: it stands still, and moves only when the test moves it."""

    __test__ = False  # not a test class

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_grid_stops_on_its_budget_and_resumes(tmp_path):
    # The budget (--max-minutes 1) is measured with a clock that moves only when a log line says so: two
    # minutes pass at the first cell's first evaluation (its first chunk of 2), so the budget is spent exactly
    # there, whatever the speed of the machine.
    g = GridConfig(env="toy_counting", algos=("tqc", "sac"), num_seeds=2, bias_episodes=2, tail_tol=0.2,
                   out_dir=tmp_path / "grid", max_minutes=1.0)
    clock = TestClock()

    def log_and_tick(when):
        def log(line):
            lines.append(line)
            if line.startswith(when):
                clock.now += 120.0
        return log

    lines = []
    first = run_grid(g, BASE, log=log_and_tick("[tqc N=5 d=1 Nc=2] step 100 "), clock=clock)
    assert first["cells"] == [] and first["remaining"] == ["tqc N=5 d=1 Nc=2", "sac"]
    assert any("stopped by the grid's time budget at env step 100" in line for line in lines)
    cell = tmp_path / "grid" / "cells" / "tqc_N=5_d=1_Nc=2"
    assert (cell / "checkpoints" / "100").is_dir()  # stopped after its first chunk (of 2), checkpointed
    assert json.loads((cell / "summary.json").read_text())["env_steps"] == 100
    # Resumed with a new budget that is spent when the first cell finishes: the next cell is not started.
    lines = []
    second = run_grid(g, BASE, log=log_and_tick("[tqc N=5 d=1 Nc=2] done in"), clock=clock)
    assert any("resuming from its checkpoint" in line for line in lines)
    assert any("[sac] not started: the grid's time budget is spent" in line for line in lines)
    assert [c["label"] for c in second["cells"]] == ["tqc N=5 d=1 Nc=2"] and second["remaining"] == ["sac"]
    assert not (tmp_path / "grid" / "cells" / "sac").exists()
    lines = []
    res = run_grid(dataclasses.replace(g, max_minutes=None), BASE, log=lines.append)
    assert any("[tqc N=5 d=1 Nc=2] already finished" in line for line in lines)
    assert [c["label"] for c in res["cells"]] == ["tqc N=5 d=1 Nc=2", "sac"] and not res["remaining"]
    for c in res["cells"]:  # the resumed cell's curves and bias curves cover the whole run
        assert c["curve"]["steps"] == [100, 200] and c["bias"]["steps"] == [100, 200]
    # A cell directory with neither checkpoint nor summary is refused, not overwritten.
    other = dataclasses.replace(g, out_dir=tmp_path / "g2", max_minutes=None)
    stray = tmp_path / "g2" / "cells" / "tqc_N=5_d=1_Nc=2"
    stray.mkdir(parents=True)
    (stray / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="holds a run without a checkpoint or summary"):
        run_grid(other, BASE, log=lambda s: None)
    assert (stray / "notes.txt").read_text() == "mine"


def test_soft_returns_by_hand():
    # gamma = 0.5, one episode of 3 steps, rewards 1, bonus b = (10, 20, 40) = alpha (-log pi) at each state.
    # Soft target of step t adds the bonus of the later steps only:
    # G2 = 1; G1 = 1 + .5 (40 + 1) = 21.5; G0 = 1 + .5 (20 + 21.5) = 21.75.
    r = np.ones((3, 1))
    bonus = np.array([[10.0], [20.0], [40.0]])
    alive = np.ones((3, 1))
    np.testing.assert_allclose(oe.soft_returns(r, bonus, alive, 0.5), [[21.75], [21.5], [1.0]])


def test_bias_table():
    cell = {"label": "tqc", "bias": {"steps": [100, 200], "bias_mean": [[1.0, 2.0], [3.0, 4.0]]}}
    t = table.bias_table([cell, {"label": "no probe"}], "bias_mean")
    assert t.splitlines()[0] == "| env steps | tqc |"
    assert t.splitlines()[2:] == ["| 100 | 2.0 ± 1.0 |", "| 200 | 3.0 ± 1.0 |"]


def test_grid_cli_dry_run_and_bad_env(capsys):
    from tqc_jax.experiments.grid import main

    assert main(["--env", "inverted_pendulum", "--algos", "tqc", "sac", "--drop-per-critic", "0", "2", "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "3 cells x 3 seeds" in out and "tqc N=25 d=0 Nc=3" in out and "  sac" in out
    assert main(["--env", "hopr", "--dry-run"]) == 2
    assert "unknown env 'hopr'" in capsys.readouterr().err


def test_grid_prints_its_gpu_time_estimate(capsys):
    """The estimate from measured env steps/s at the cells' sizes (tqc_jax/experiments/rates.py): ant's 5M env steps
    per run round up to 5,017,600 (whole chunks of 100 vector steps x 1024 envs), 5 seeds at the preset's sizes.
    TQC on the H200: the 2026-12-22 grid's 5-seed cell, measured at 5,017,600 / (197.1 - 33.8) env steps/s per
    run, so 163.3 s + its 33.8 s compile = 197.1 s = 3.3 min (compile 0.6 min). TQC on the H100: only one run's
    111,394 env steps/s, so 5 x 5,017,600 / (1.40 x 111,394) = 160.9 s = 2.7 min, no compile measured. SAC on the
    H200: 102.8 + 27.0 = 129.8 s = 2.2 min; on the H100 none. Totals: H100 2.7 min + 1 unmeasured, H200
    197.1 + 129.8 = 326.9 s = 5.4 min."""
    from tqc_jax.experiments.grid import main

    assert main(["--env", "ant", "--algos", "tqc", "sac", "--num-seeds", "5", "--total-steps", "5000000",
                 "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert ("  tqc N=25 d=2 Nc=3: 5 runs x 5,017,600 env steps at 1024 envs, batch 4096, G 8: H100 2.7 min (one run's "
            "rate x 1.40 for vmapped runs, compile not measured); H200 3.3 min (rate of 5 vmapped runs, compile 0.6 "
            "min of it)") in out
    assert ("  sac: 5 runs x 5,017,600 env steps at 1024 envs, batch 4096, G 8: H200 2.2 min (rate of 5 vmapped runs, "
            "compile 0.5 min of it)") in out
    assert "  total on H100: 2.7 min + 1 unmeasured program(s)" in out and "  total on H200: 5.4 min" in out
    assert main(["--env", "walker2d", "--algos", "tqc", "--drop-per-critic", "0", "1", "2", "3", "5", "--num-seeds",
                 "5", "--vmap-values", "--total-steps", "1000000", "--dry-run"]) == 0
    out = capsys.readouterr().out
    # main-first: the preset's d = 2 leads the group.
    assert ("  tqc N=25 d=2 Nc=3 | tqc N=25 d=0 Nc=3 | tqc N=25 d=1 Nc=3 | tqc N=25 d=3 Nc=3 | tqc N=25 d=5 Nc=3  "
            "(one vmapped program)") in out
    assert ("25 runs x 1,024,000 env steps at 1024 envs, batch 4096, G 8: unmeasured (no rate for this task and "
            "algorithm at these sizes)") in out
    assert "  total on H200: unmeasured (1 program(s) without a rate)" in out
