"""Seeds as a vmap axis: carry shapes, seeds differ, seed i of a K-seed run = the single run with that seed,
each seed's in-program evaluation = its separate rollout, the auto-reset a real branch under vmap, and
`--num-seeds` through the CLI."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tiny
import toy_envs
from close import RUN, assert_metrics_close, assert_trees_close
from envs import VectorEnv
from tqc_jax.cli.main import EXIT_BAD_INPUT, train_main
from tqc_jax.config import TrainConfig
from tqc_jax.training.loop import eval_key
from tqc_jax.training.programs import SEED_AXIS, SeedTrainer, Trainer, select_seed

AGENT = tiny.TQC_TWO_LAYERS
LOOP = tiny.loop_cfg(total_steps=400, eval_every=200, seed=3)
CFG = TrainConfig(env="toy_point_goal", agent=AGENT, loop=LOOP)
K = 3


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


@pytest.fixture(scope="module")
def trainer():
    return Trainer(CFG)


@pytest.fixture(scope="module")
def seed_run(trainer):
    st = SeedTrainer(trainer, K)
    carry, histories = st.train()
    return trainer, st, carry, histories


def test_pure_init_equals_trainer_init(trainer):
    # the jitted init against the same function run op by op: two programs (keys exactly, floats to a rounding
    # of the initialisers' arithmetic)
    a, b = trainer.init(seed=4), trainer.loop.init(jax.random.PRNGKey(4))
    assert_trees_close(a, b, rtol=1e-6, atol=1e-7)


def test_carry_has_a_leading_seed_axis(seed_run):
    trainer, st, carry, histories = seed_run
    single = jax.eval_shape(trainer.init)
    for batched, one in zip(jax.tree_util.tree_leaves(carry.agent), jax.tree_util.tree_leaves(single.agent)):
        assert batched.shape == (K,) + one.shape
    assert carry.buffer.data["action"].shape == (K,) + single.buffer.data["action"].shape
    assert carry.key.shape == (K, 2)
    assert carry.vec_step.shape == ()  # shared: the seeds step in lockstep
    assert st.env_steps(carry) == 400 and st.seeds == [3, 4, 5]
    assert len(histories) == K and all(len(h) == trainer.loop.num_chunks for h in histories)
    assert [h[-1]["seed"] for h in histories] == [3, 4, 5]
    assert all("eval_return" in h[-1] and "critic_loss" in h[-1] for h in histories)


def test_seeds_differ(seed_run):
    _, _, carry, histories = seed_run
    a, b = _leaves(select_seed(carry.agent.actor_params, 0)), _leaves(select_seed(carry.agent.actor_params, 1))
    assert any(not np.allclose(x, y) for x, y in zip(a, b))
    assert histories[0][-1]["critic_loss"] != histories[1][-1]["critic_loss"]


def test_seed_i_matches_the_single_seed_run(seed_run):
    # Not bit-exact on this CPU: vmap batches the matrix products, which round differently (observed
    # differences ~1e-7 in the parameters after 400 env steps). Same keys, same computation otherwise.
    trainer, st, carry, histories = seed_run
    i = 1
    s = st.seeds[i]  # what `--seed s` does: init and eval keys from s
    single, hist = Trainer(CFG, seed=s).train()
    for x, y in zip(_leaves(single.agent), _leaves(select_seed(carry.agent, i))):
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-5)
    for a, b in zip(hist, histories[i]):
        for k in ("critic_loss", "actor_loss", "alpha", "train_reward", "eval_return", "eval_success"):
            if k in a:
                np.testing.assert_allclose(a[k], b[k], rtol=1e-4, atol=1e-5, err_msg=k)


@pytest.mark.slow
def test_each_seeds_evaluation_is_its_separate_rollout():
    """K = 2 seeds, 6 evaluation episodes on 4 rows (two rounds, the second half masked), success ending
    episodes early: every seed's in-program evaluation gives the metrics of `rollout_episodes` for its agent
    and its key eval_key(PRNGKey(seed), step). The vmapped program traces the env's step once (`CountingEnv`'s
    counter: see tests/test_train_loop.py). The vmapped chunk and the jitted `Loop.evaluate` are two programs:
    their metrics agree to `close.RUN`."""
    env = toy_envs.PointGoalEnv(episode_length=9, terminate_on_success=True)
    cfg = CFG.replace(loop=tiny.loop_cfg(eval_every=100, num_eval_envs=6, seed=2))
    st = SeedTrainer(Trainer(cfg, env=env), 2)
    reference = jax.jit(st.loop.evaluate)
    want = {}

    def hook(carry, step, ms):
        for i, s in enumerate(st.seeds):
            want[step, s] = {k: float(v) for k, v in reference(select_seed(carry.agent, i),
                                                              eval_key(jax.random.PRNGKey(s), step)).items()}

    carry, histories = st.train(on_chunk=hook)
    lengths = []
    for s, hist in zip(st.seeds, histories):
        evaluated = [h for h in hist if "eval_return" in h]
        assert [h["env_steps"] for h in evaluated] == [100, 200, 300]
        for h in evaluated:
            assert_metrics_close({k: h[k] for k in want[h["env_steps"], s]}, want[h["env_steps"], s], **RUN,
                                 what=(s, h["env_steps"]))
            lengths.append(h["eval_length"])
    assert min(lengths) < 9, "episodes ended early: their later steps were masked out"
    carry, evs = st.evaluate(carry, 555)
    for i, (s, ev) in enumerate(zip(st.seeds, evs)):
        want_ev = reference(select_seed(carry.agent, i), eval_key(jax.random.PRNGKey(s), 555))
        assert_metrics_close(ev, {k: float(v) for k, v in want_ev.items()}, **RUN)

    counting = SeedTrainer(Trainer(cfg.replace(env="counting"), env=toy_envs.CountingEnv()), 2)
    carry = counting.init()
    before = dict(toy_envs.TRACES)
    assert set(counting.compile(carry).compile_times) == {"chunk"}
    assert toy_envs.TRACES["step"] - before["step"] == 1 and toy_envs.TRACES["reset"] - before["reset"] == 1


def test_auto_reset_stays_a_branch_under_vmapped_seeds():
    """Under vmap a `lax.cond` on a batched predicate becomes a select computing both branches (the reset
    every step). The vector env reduces `any(done)` over the named seed axis: the predicate is not batched,
    the jaxpr keeps its `cond`, and the states are the same as with the select."""
    vec = VectorEnv(toy_envs.CountingEnv(episode_length=3), 2)
    state = jax.vmap(vec.reset)(jax.random.split(jax.random.PRNGKey(0), 3))
    action = jnp.zeros((3, 2, 1))

    def steps(axis_names):
        def f(s, a):
            dones = []
            for _ in range(4):
                s, tr = vec.step(s, a, axis_names)
                dones.append(tr.done)
            return s, jnp.stack(dones)
        return jax.vmap(f, axis_name=SEED_AXIS)

    def primitives(axis_names):
        jaxpr = jax.make_jaxpr(steps(axis_names))(state, action)
        return {e.primitive.name for e in jaxpr.eqns}

    assert "cond" in primitives((SEED_AXIS,))
    assert "cond" not in primitives(())  # the batched predicate: a select
    a, b = steps((SEED_AXIS,))(state, action), steps(())(state, action)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):  # counts and count / 5: exact
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    np.testing.assert_array_equal(np.asarray(a[1]).sum(axis=(0, 2)), [0, 0, 6, 0])  # all 6 ended at step 3 ...
    np.testing.assert_array_equal(np.asarray(a[0].env.obs)[..., 0], np.float32(1 / 5))  # ... and restarted


@pytest.mark.slow  # ~20 s; the smoke tier trains K seeds through the grid (test_experiments.py) and SeedTrainer here
def test_num_seeds_through_the_cli(tmp_path, capsys):
    d = tmp_path / "k2"
    args = tiny.args("toy_counting", "--agent.actor-hidden", "8", "--agent.critic-hidden", "8", "--buffer.capacity", "2000",
                     "--loop.batch-size", "16", "--loop.grad-updates-per-step", "1", "--loop.eval-every", "100",
                     "--loop.num-eval-envs", "2", "--log.no-tensorboard", "--total-steps", "200", "--seed", "7")
    assert train_main(args + ["--num-seeds", "2", "--run-dir", str(d)]) == 0
    summary = json.loads((d / "summary.json").read_text())
    assert summary["seeds"] == [7, 8] and summary["env_steps"] == 200
    assert set(summary["final_mean_std"]["eval_return"]) == {"mean", "std", "n"}
    rows = (d / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("seed,step,")
    assert sorted({r.split(",")[0] for r in rows[1:]}) == ["7", "8"] and len(rows) == 1 + 2 * 2
    for s in (7, 8):
        stored = json.loads((d / f"seed_{s}" / "config.json").read_text())
        assert stored["train"]["loop"]["seed"] == s
        assert (d / f"seed_{s}" / "policy" / "actor.npz").is_file()
        policy = json.loads((d / f"seed_{s}" / "policy" / "config.json").read_text())
        assert policy["train_config"]["loop"]["seed"] == s  # its own seed, not the run's first
        assert (d / f"seed_{s}" / "metrics.jsonl").is_file()
    assert (d / "curves.png").is_file()
    # One checkpoint holds both seeds; a resumed K-seed run continues every seed's logs.
    assert (d / "checkpoints" / "200").is_dir()
    capsys.readouterr()
    assert train_main(["--resume", str(d), "--total-steps", "300", "--log.no-progress-bar"]) == 0
    summary = json.loads((d / "summary.json").read_text())
    assert summary["seeds"] == [7, 8] and summary["env_steps"] == 300
    for s in (7, 8):
        assert [json.loads(line)["step"] for line in (d / f"seed_{s}" / "metrics.jsonl").read_text().splitlines()] == [
            100, 200, 300]
    capsys.readouterr()
    for extra, msg in ((["--num-seeds", "0", "--run-dir", str(tmp_path / "bad")], "--num-seeds must be a positive integer, got 0"),
                       (["--num-seeds", "3", "--resume", str(d)], "the run trains 2 seed(s), not 3"),
                       (["--num-seeds", "2", "--host-env", "FetchReach-v4", "--run-dir", str(tmp_path / "bad")],
                        "--host-env is not supported with --num-seeds 2")):
        assert train_main(args + extra) == EXIT_BAD_INPUT
        assert msg in capsys.readouterr().err
        assert not (tmp_path / "bad").exists()
