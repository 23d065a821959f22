"""The `physics` option of hopper, walker2d and halfcheetah (issue 34 item 2; envs/locomotion.py,
docs/ENV_LOCOMOTION.md): each value changes exactly the model fields it says, to the values it says, and nothing
else; it reaches the env from the config, the training CLI, the grid and the evaluation; bad values are one line.

Brax's own models (MuJoCo 3.11, brax 0.14.2), by hand from its XML files and env classes: hopper and walker2d
`<option timestep="0.002" iterations="4"/>` with 4 frames per env step, halfcheetah timestep 0.01 with 5 frames; the
line search is MuJoCo's default 50 iterations, the solver its default Newton (2), no flag disabled (0). The
Euler-damping bit of opt.disableflags is mjDSBL_EULERDAMP = 1 << 15 = 32768."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import get_args

import numpy as np
import pytest

import envs
from envs.locomotion import PHYSICS, PHYSICS_TASKS, check_physics, with_physics
from tqc_jax.config import ConfigError, Physics, TrainConfig
from tqc_platform.errors import InputValueError

EULERDAMP = 32768
DEFAULT = {"hopper": (4, 50, 0), "walker2d": (4, 50, 0), "halfcheetah": (4, 50, 0)}
"""(opt.iterations, opt.ls_iterations, opt.disableflags) of Brax's models."""
EXPECTED = {
    ("hopper", "playground"): (4, 10, EULERDAMP), ("walker2d", "playground"): (2, 5, EULERDAMP),
    ("halfcheetah", "playground"): (4, 8, EULERDAMP),
    ("hopper", "cheap"): (1, 4, EULERDAMP), ("walker2d", "cheap"): (1, 4, EULERDAMP),
    ("halfcheetah", "cheap"): (1, 4, EULERDAMP),
}
"""The same after each option (the table of envs/locomotion.py's docstring)."""
FIELDS = (".opt.iterations", ".opt.ls_iterations", ".opt.disableflags")


def model_fields(obj, prefix: str = "") -> dict:
    """{".opt.iterations": 4, ...}: every field of a (nested) dataclass such as Brax's System / mjx.Model."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {}
        for f in dataclasses.fields(obj):
            out.update(model_fields(getattr(obj, f.name), f"{prefix}.{f.name}"))
        return out
    return {prefix: obj}


def same(a, b) -> bool:
    if a is b:
        return True
    try:
        return bool(np.array_equal(np.asarray(a), np.asarray(b)))
    except Exception:  # noqa: BLE001 - objects without an array form (the C MjModel): the same object or equal
        return a == b


@pytest.fixture(scope="module")
def models():
    return {task: envs.make(task).brax_env.sys for task in PHYSICS_TASKS}


def test_the_physics_values_are_the_envs_own():
    assert get_args(Physics) == PHYSICS == ("default", "playground", "cheap")
    assert PHYSICS_TASKS == ("halfcheetah", "hopper", "walker2d")


def test_the_default_is_brax_model_untouched(models):
    for task, sys_ in models.items():
        o = sys_.opt
        assert (int(o.iterations), int(o.ls_iterations), int(o.disableflags)) == DEFAULT[task]
        assert int(o.solver) == 2  # mjSOL_NEWTON
        assert with_physics(sys_, task, "default") is sys_


@pytest.mark.parametrize("task,physics", sorted(EXPECTED))
def test_each_option_changes_exactly_its_fields(models, task, physics):
    before = model_fields(models[task])
    after_sys = with_physics(models[task], task, physics)
    after = model_fields(after_sys)
    assert before.keys() == after.keys() and len(before) > 300  # every field of the model, nested ones included
    changed = {k for k in before if not same(before[k], after[k])}
    # only the fields whose value the option changes: hopper and halfcheetah keep 4 iterations under "playground"
    assert changed == {f for f, old, new in zip(FIELDS, DEFAULT[task], EXPECTED[(task, physics)]) if old != new}
    o = after_sys.opt
    assert (int(o.iterations), int(o.ls_iterations), int(o.disableflags)) == EXPECTED[(task, physics)]
    assert int(o.solver) == 2 and float(o.timestep) == float(models[task].opt.timestep)


def test_the_env_option_builds_that_model_and_keeps_the_env_step():
    default, cheap = envs.make("hopper"), envs.make("hopper", physics="cheap")
    o = cheap.brax_env.sys.opt
    assert (int(o.iterations), int(o.ls_iterations), int(o.disableflags)) == (1, 4, EULERDAMP)
    assert cheap.physics == "cheap" and default.physics == "default"
    assert cheap.dt == default.dt == pytest.approx(0.008)  # 4 frames x 0.002 s, unchanged
    assert "physics" in envs.override_names("hopper")


def test_bad_physics_is_one_line():
    with pytest.raises(InputValueError, match=r"^physics='cheap' is offered for halfcheetah, hopper, walker2d only, "
                                              r"not 'ant' \(envs/locomotion.py\)$"):
        envs.make("ant", physics="cheap")
    with pytest.raises(InputValueError, match=r"^physics='fast' is not one of default, playground, cheap$"):
        envs.make("hopper", physics="fast")
    with pytest.raises(InputValueError, match="only with backend='mjx', not 'generalized'"):
        envs.make("hopper", physics="cheap", backend="generalized")
    with pytest.raises(InputValueError, match="env 'FetchReach' has no override 'physics'"):
        envs.make("FetchReach", physics="cheap")
    # PointMaze has a `physics` override of its own (analytic | mjx, docs/ENV_POINTMAZE.md): --physics (this option's
    # values) is refused there before its env is built
    with pytest.raises(InputValueError, match="physics='cheap' is offered for halfcheetah, hopper, walker2d only, not "
                                              "'PointMaze_UMaze'"):
        check_physics("PointMaze_UMaze", "cheap")
    check_physics("PointMaze_UMaze", "default")  # the default passes nothing to any env
    with pytest.raises(ConfigError, match="TrainConfig.physics must be one of default, playground, cheap, got 'fast'"):
        TrainConfig(physics="fast")


def test_the_option_reaches_the_env_from_the_config_the_cli_and_the_grid(capsys):
    from tqc_jax.cli.main import parse_train_args
    from tqc_jax.experiments.grid import GridConfig, cells, main
    from tqc_jax.training.loop import env_options

    assert parse_train_args(["--env", "walker2d", "--physics", "playground"]).config.physics == "playground"
    assert parse_train_args(["--env", "walker2d"]).config.physics == "default"
    with pytest.raises(InputValueError, match="physics='cheap' is offered for halfcheetah, hopper, walker2d only"):
        parse_train_args(["--env", "ant", "--physics", "cheap"])
    assert env_options(TrainConfig(env="hopper", physics="cheap")) == {"physics": "cheap"}
    assert env_options(TrainConfig(env="hopper")) == {}  # the default passes no override: every env has it
    assert {c.cfg.physics for c in cells(GridConfig(env="hopper", physics="cheap"))} == {"cheap"}
    assert main(["--env", "ant", "--physics", "cheap", "--dry-run"]) == 2
    assert capsys.readouterr().err.strip() == ("error: physics='cheap' is offered for halfcheetah, hopper, walker2d "
                                               "only, not 'ant' (envs/locomotion.py)")


def test_train_and_evaluate_refuse_physics_where_it_means_nothing():
    from tqc_jax.cli.evaluate import EvalArgs, EvalError, check_args
    from tqc_jax.cli.main import CLIError, parse_train_args

    with pytest.raises(CLIError, match="--physics cheap sets MJX solver options; not with --host-env"):
        parse_train_args(["--host-env", "Hopper-v5", "--physics", "cheap"])
    with pytest.raises(EvalError, match="--physics cheap sets our MJX env's solver options: only for an evaluation "
                                        "with --backend mjx"):
        check_args(EvalArgs(policy=Path("p"), backend="gym", physics="cheap"))


def test_the_loop_builds_its_env_with_the_option():
    # Loop's env from the config (no compile: Loop traces the env's reset shape only)
    from tqc_jax.config import LoopConfig, TQCConfig
    from tqc_jax.training.loop import Loop

    cfg = TrainConfig(env="halfcheetah", physics="playground",
                      agent=TQCConfig(n_quantiles=5, n_critics=2, actor_hidden=(8,), critic_hidden=(8,)),
                      loop=LoopConfig(num_envs=2, total_steps=20, learning_starts=10, batch_size=4,
                                      grad_updates_per_step=1, steps_per_chunk=5, eval_every=0, num_eval_envs=2))
    o = Loop(cfg).env.brax_env.sys.opt
    assert (int(o.iterations), int(o.ls_iterations), int(o.disableflags)) == (4, 8, EULERDAMP)


@pytest.mark.slow
@pytest.mark.parametrize("task,physics", sorted(EXPECTED))
def test_a_step_runs_under_each_option(task, physics):
    # 4 envs, 30 steps of uniform random actions from a jitted reset: the states stay finite (no blow-up of the
    # cheaper solver within the first steps; the GPU measurement's statistics cover whole episodes).
    import jax

    env = envs.make(task, physics=physics)
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    state = jax.jit(jax.vmap(env.reset))(keys)

    def run(state, key):
        def body(s, k):
            s = jax.vmap(env.step)(s, jax.random.uniform(k, (4, env.action_size), minval=-1.0, maxval=1.0))
            return s, s.obs
        return jax.lax.scan(body, state, jax.random.split(key, 30))

    state, obs = jax.jit(run)(state, jax.random.PRNGKey(1))
    assert obs.shape == (30, 4, env.observation_size) and bool(np.isfinite(np.asarray(obs)).all())
    assert bool(np.isfinite(np.asarray(state.reward)).all())


def bench(name):
    """A module of benchmarks/ (they import their neighbour `common` by name)."""
    import importlib
    import sys

    bench_dir = str(Path(__file__).resolve().parent.parent / "benchmarks")
    sys.path.insert(0, bench_dir)
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(bench_dir)


def test_physics_speed_summary_by_hand():
    # 10 vector steps x 4 envs x 2 seeds = 80 env steps per call. default: calls of 0.4, 0.2, 0.3 s -> median 0.3 s,
    # 266.7 env steps/s (133.3 per seed); cheap: 0.1, 0.1, 0.2 -> 0.1 s, 800/s: 3.0x the default. Rewards: the mean
    # of the calls' means; episodes ended per 1,000 env steps: (2 + 1 + 0) / 240 x 1000 = 12.5.
    ps = bench("physics_speed")
    args = ps.parse(["--envs", "hopper", "--physics", "default", "cheap", "--num-envs", "4", "--seeds", "2",
                     "--steps", "10", "--repeats", "3"])
    stats = lambda r, d: {"reward": r, "episodes_ended": d, "finite": True}  # noqa: E731
    measured = {"hopper:default": (5.0, [0.4, 0.2, 0.3], [stats(1.0, 2), stats(2.0, 1), stats(3.0, 0)]),
                "hopper:cheap": (4.0, [0.1, 0.1, 0.2], [stats(1.0, 0), stats(1.0, 0), stats(1.0, 0)])}
    rows = ps.summarise({"hopper:default": ("hopper", "default"), "hopper:cheap": ("hopper", "cheap")}, measured, args)
    d, c = rows["hopper:default"], rows["hopper:cheap"]
    assert d["median_s"] == 0.3 and d["env_steps_per_s"] == pytest.approx(80 / 0.3)
    assert d["env_steps_per_s_per_seed"] == pytest.approx(40 / 0.3) and d["speed_vs_default"] == 1.0
    assert d["reward_per_step"] == 2.0 and d["episodes_ended_per_1000"] == pytest.approx(12.5)
    assert c["env_steps_per_s"] == pytest.approx(800.0) and c["speed_vs_default"] == pytest.approx(3.0)
    md = ps.markdown(rows, args, "CPU")
    assert "| hopper | cheap | 800 | 400 | 3.00 | 4.0 | 1.000 | 0.00 | yes |" in md


def test_physics_speed_writes_its_file_after_every_env(tmp_path, monkeypatch):
    # A call stopped by its time limit keeps the envs it finished: hopper's two programs are measured and written,
    # then walker2d's measurement dies (as a `timeout` kill would end it) and the file still holds hopper's rows.
    ps = bench("physics_speed")
    stats = {"reward": 1.0, "episodes_ended": 0, "finite": True}
    monkeypatch.setattr(ps, "make_program", lambda e, ph, *a: (e, ph))

    def measure(group, repeats):
        if any(e == "walker2d" for e, _ in group.values()):
            raise KeyboardInterrupt
        return {name: (1.0, [0.5] * repeats, [stats] * repeats) for name in group}

    monkeypatch.setattr(ps, "measure", measure)
    out = tmp_path / "speed.json"
    with pytest.raises(KeyboardInterrupt):
        ps.main(["--envs", "hopper", "walker2d", "--physics", "default", "cheap", "--num-envs", "2", "--seeds", "1",
                 "--steps", "5", "--repeats", "2", "--out", str(out)])
    written = json.loads(out.read_text())
    assert sorted(written["results"]) == ["hopper:cheap", "hopper:default"] and written["envs_done"] == ["hopper"]
    assert "| hopper | cheap | 20 | 20 | 1.00 |" in out.with_suffix(".md").read_text()


def test_physics_speed_refuses_an_option_a_task_does_not_offer(capsys):
    ps = bench("physics_speed")
    with pytest.raises(SystemExit) as e:
        ps.parse(["--envs", "ant", "--physics", "default", "cheap"])
    assert e.value.code == 2
    assert "--envs ant --physics cheap: physics='cheap' is offered for halfcheetah, hopper, walker2d only" in \
        capsys.readouterr().err


def test_physics_transfer_ratio_by_hand(tmp_path):
    # Trained with cheap: per-seed returns 100, 200, 300 (mean 200); under default 95, 190, 280 (mean 188.33):
    # 188.33 / 200 = 0.9417 < 0.95, so the policies do not keep 0.95 of their return.
    pt = bench("physics_transfer")
    out = pt.transfer({"cheap": [100.0, 200.0, 300.0], "default": [95.0, 190.0, 280.0]}, "cheap")
    assert out["mean_over_seeds"] == {"cheap": 200.0, "default": pytest.approx(565 / 3)}
    assert out["ratio_to_trained"]["cheap"] == 1.0
    assert out["ratio_to_trained"]["default"] == pytest.approx(565 / 600) and out["keeps_0.95"] is False
    assert pt.transfer({"cheap": [100.0], "default": [95.0]}, "cheap")["keeps_0.95"] is True  # 0.95 exactly keeps
    assert "keeps_0.95" not in pt.transfer({"default": [1.0]}, "default")  # nothing to transfer
    # a K-seed run dir: seed_<s>/policy in seed order (10 after 2); a one-seed run: RUN_DIR/policy; an export itself
    for s in (10, 2):
        (tmp_path / "run" / f"seed_{s}" / "policy").mkdir(parents=True)
    assert [p.parent.name for p in pt.policy_dirs(tmp_path / "run")] == ["seed_2", "seed_10"]
    (tmp_path / "one" / "policy").mkdir(parents=True)
    assert pt.policy_dirs(tmp_path / "one") == [tmp_path / "one" / "policy"]
    with pytest.raises(SystemExit, match="no exported policy"):
        pt.policy_dirs(tmp_path / "empty")


def test_the_gpu_script_measures_what_it_says():
    script = (Path(__file__).resolve().parent.parent / "benchmarks" / "gpu" / "gpu_cheap_physics.sh").read_text()
    assert "source benchmarks/gpu/gpu_setup.sh" in script
    assert 'DEADLINE_S=${DEADLINE_S:-570}' in script  # 9.5 min
    assert 'NUM_ENVS=${NUM_ENVS:-128}; SEEDS=${SEEDS:-5}' in script
    assert 'ENVS=${ENVS:-"hopper walker2d halfcheetah"}; PHYSICS=${PHYSICS:-"default cheap"}' in script
    assert 'TRANSFER_SEEDS=${TRANSFER_SEEDS:-3}' in script and 'EPISODES=${EPISODES:-100}' in script
    assert "--physics default --episodes" in script  # the transfer is judged under the default options


def test_evaluate_builds_its_env_with_the_physics_asked_for(monkeypatch):
    # evaluate_mjx's env: the override only where not the default (captured before anything is built or compiled)
    from tqc_jax.analysis import evaluation

    asked = []

    class Built(Exception):
        pass

    def fake_make(name, **overrides):
        asked.append((name, overrides))
        raise Built

    monkeypatch.setattr(envs, "make", fake_make)
    for physics in ("cheap", "default"):
        with pytest.raises(Built):
            evaluation.evaluate_mjx(None, "hopper", episodes=1, seed=0, physics=physics)
    assert asked == [("hopper", {"physics": "cheap"}), ("hopper", {})]
