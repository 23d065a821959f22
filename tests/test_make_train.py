"""`tqc_jax.make_train`: one jitted function, the same run as `Trainer` and the CLI (params, training metrics,
evaluations), seeds differ; the one `eval_key`.

The whole run under one jit and the chunk program called chunk by chunk are two compiled programs of the same
arithmetic: the same keys, counters and buffer indices exactly, the floats to `close.RUN` (equal bit for bit on
the CPUs seen so far, which XLA does not promise: fusion and vector width may differ between two programs)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tiny
import tqc_jax
from close import RUN, assert_trees_close
from tqc_jax.training import driver
from tqc_jax.training.programs import Trainer
from tqc_jax.training.loop import EVAL_KEY_OFFSET, eval_key
from tqc_jax.training.make_train import eval_schedule

SEED = 3
TIMING = ("wall_time", "sps")


def toy_cfg(algo):
    agent = tiny.TQC if algo == "tqc" else tiny.SAC
    # 4 chunks of 100 env steps, warm-up for the first (no updates) and part of the second, evaluations after
    # chunks 2 and 4
    return tiny.goal_cfg("toy_point_goal", agent, algo, total_steps=400, learning_starts=120, eval_every=200,
                         seed=SEED)


def leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(jax.device_get(tree))]


@pytest.mark.parametrize("algo", ["tqc", pytest.param("sac", marks=pytest.mark.slow)])
def test_make_train_is_the_trainer_run(algo):
    cfg = toy_cfg(algo)
    train = jax.jit(tqc_jax.make_train(cfg))
    carry, hist = train(jax.random.PRNGKey(SEED))
    hist = jax.device_get(hist)

    trainer = Trainer(cfg)
    ref_carry, ref_hist = driver.train_chunks(trainer)
    ref_hist = ref_hist[0]

    # the same parameters, optimiser states, normaliser, buffer and keys (keys and counters exactly)
    assert_trees_close(carry, ref_carry, **RUN)
    assert len(ref_hist) == trainer.loop.num_chunks == 4
    np.testing.assert_array_equal(hist["env_steps"], [100, 200, 300, 400])
    assert list(eval_schedule(trainer.loop)) == [False, True, False, True]
    evaluated = [driver.has_eval(m) for m in ref_hist]
    assert evaluated == [False, True, False, True]
    for i, m in enumerate(ref_hist):  # every metric, the evaluations' included
        for k, v in m.items():
            if k in TIMING:
                continue
            np.testing.assert_allclose(float(hist[k][i]), v, **RUN, err_msg=f"{k} {i}")
        # what the driver leaves out of a chunk's record is NaN in the history, and nothing else is
        for k, v in hist.items():
            if k not in m:
                assert math.isnan(v[i]), (k, i)
    assert set(hist) == {k for m in ref_hist for k in m if k not in TIMING}
    assert "critic_loss" not in ref_hist[0] and math.isnan(hist["critic_loss"][0])  # warm-up: no updates
    assert "critic_loss" in ref_hist[1]

    # the evaluations are the loop's, with the keys eval_key(key, step): the same episodes as `Loop.evaluate`
    ev = jax.jit(trainer.loop.evaluate)(ref_carry.agent, eval_key(jax.random.PRNGKey(SEED), 400))
    for k, v in jax.device_get(ev).items():  # a third program: to RUN
        np.testing.assert_allclose(hist[k][3], v, **RUN, err_msg=k)
    for k in ev:
        assert math.isnan(hist[k][0]) and math.isnan(hist[k][2]) and not math.isnan(hist[k][1])

    # another seed (the same compiled function): other parameters and other training metrics
    other, other_hist = train(jax.random.PRNGKey(SEED + 1))
    assert any(not np.array_equal(x, y) for x, y in zip(leaves(other.agent), leaves(carry.agent)))
    assert not np.array_equal(np.asarray(other_hist["train_reward"]), np.asarray(hist["train_reward"]))


@pytest.mark.parametrize("seed", [0, 3, 2**31 - 1, 2**32 - EVAL_KEY_OFFSET - 1, 2**32 - EVAL_KEY_OFFSET, 2**32 - 1])
def test_one_eval_key_for_seeds_and_keys(seed):
    """`eval_key(PRNGKey(s), t)` is the key the programs have always used for seed s, fold_in(PRNGKey(s +
    EVAL_KEY_OFFSET), t), also where s + EVAL_KEY_OFFSET passes 2**32 (jax keeps the seed's low 32 bits: the
    base key's last word wraps the same way); jitted, with a traced step, and for a typed key too."""
    want = jax.random.fold_in(jax.random.PRNGKey(seed + EVAL_KEY_OFFSET), 1200)
    key = jax.random.PRNGKey(seed)
    np.testing.assert_array_equal(eval_key(key, 1200), want)
    np.testing.assert_array_equal(jax.jit(eval_key)(key, jnp.int32(1200)), want)
    typed = eval_key(jax.random.key(seed), 1200)
    assert jnp.issubdtype(typed.dtype, jax.dtypes.prng_key)
    np.testing.assert_array_equal(jax.random.key_data(typed), want)
    assert not np.array_equal(eval_key(key, 1201), want) and not np.array_equal(eval_key(want, 1200), want)


@pytest.mark.slow
def test_make_train_evaluates_as_the_cli(tmp_path):
    """`scripts/train.py --seed 3` (through `train_main`, its run directory's metrics.jsonl) and
    `make_train(cfg)(PRNGKey(3))` on the config the run wrote: the same evaluations (two programs: to RUN)."""
    import json

    from tqc_jax.cli.main import train_main
    from tqc_jax.config import from_dict

    args = ["--env", "toy_point_goal", "--agent.n-quantiles", "5", "--agent.n-critics", "2",
            "--agent.drop-per-critic", "1", "--agent.actor-hidden", "16", "--agent.critic-hidden", "16",
            "--buffer.capacity", "800", "--loop.num-envs", "4", "--loop.batch-size", "32",
            "--loop.grad-updates-per-step", "2", "--loop.steps-per-chunk", "25", "--loop.learning-starts", "120",
            "--loop.eval-every", "200", "--loop.num-eval-envs", "4", "--total-steps", "400", "--seed", str(SEED),
            "--log.no-progress-bar", "--run-dir", str(tmp_path / "run")]
    assert train_main(args) == 0
    cfg = from_dict(json.loads((tmp_path / "run" / "config.json").read_text())["train"])
    assert cfg.loop.seed == SEED
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    _, hist = jax.jit(tqc_jax.make_train(cfg))(jax.random.PRNGKey(SEED))
    hist = jax.device_get(hist)
    evaluated = [(i, r) for i, r in enumerate(rows) if "eval_return" in r]
    assert [r["step"] for _, r in evaluated] == [200, 400]
    for i, r in evaluated:
        for k in ("eval_return", "eval_return_std", "eval_length", "eval_success"):
            np.testing.assert_allclose(float(hist[k][i]), r[k], **RUN, err_msg=f"{k} {r['step']}")


@pytest.mark.slow
def test_vmapped_seeds_differ():
    cfg = toy_cfg("tqc")
    train = tqc_jax.make_train(cfg)
    carry, hist = jax.jit(jax.vmap(train))(jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1)]))
    params = jax.device_get(carry.agent.actor_params)
    a = leaves(jax.tree_util.tree_map(lambda x: x[0], params))
    b = leaves(jax.tree_util.tree_map(lambda x: x[1], params))
    assert any(not np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(np.asarray(hist["train_reward"][0]), np.asarray(hist["train_reward"][1]))
