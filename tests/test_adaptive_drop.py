"""TQC's adaptive d (issue 34 item 6; Dorka et al.'s ACC rule): the soft truncation weights, the update of d by hand,
the loop's Monte-Carlo return tracking on the toy counting env, the clip, the checkpoint and resume, and a tiny run
through the CLI in which d moves. Toy envs only (no MJX compile)."""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tiny
import toy_envs
from tqc_jax.agents.tqc import TQC, adaptive
from tqc_jax.agents.tqc.adaptive import DropCalibration
from tqc_jax.cli.main import train_main
from tqc_jax.config import ConfigError, TQCConfig, TrainConfig
from tqc_jax.core import losses
from tqc_jax.run.checkpoint import Checkpointer
from tqc_jax.training import returns
from tqc_jax.training.loop import Loop
from tqc_jax.training.programs import HParamTrainer, Trainer

ADAPTIVE = dataclasses.replace(tiny.TQC, adaptive_drop=True, gamma=0.5, drop_max=3.0)


# ------------------------------------------------------------------------------------- the soft truncation
def test_soft_weights_by_hand():
    # C = 2 critics of N = 3 atoms: C (N - d) atoms of the 6 sorted pooled ones are kept.
    w = lambda d: np.asarray(losses.soft_truncation_weights(2, 3, d))  # noqa: E731
    np.testing.assert_array_equal(w(0.25), [1, 1, 1, 1, 1, 0.5])  # 5.5 kept: the 6th at half weight
    np.testing.assert_array_equal(w(0.5), [1, 1, 1, 1, 1, 0])  # C d = 1: a whole atom
    np.testing.assert_array_equal(w(1.75), [1, 1, 0.5, 0, 0, 0])  # 2.5 kept
    # 1.2 kept: 2 (3 - 2.4) in float32 is 1.2000000477, so the second weight is 0.2 to float32 rounding only.
    np.testing.assert_allclose(w(2.4), [1, 0.2, 0, 0, 0, 0], rtol=1e-6, atol=0)
    for d in (0, 1, 2):  # integer d: exactly the hard mask, as 0.0 and 1.0
        assert np.array_equal(w(d), np.asarray(losses.truncation_mask(2, 3, d)).astype(np.float32))
        assert np.array_equal(np.asarray(jax.jit(losses.soft_truncation_weights, static_argnums=(0, 1))(2, 3, jnp.float32(d))),
                              w(d))


def test_weighted_loss_by_hand_at_a_fractional_d():
    # One sample, C = 1 critic of N = 2 atoms predicting [0, 0]; the sorted target [1, 3]; d = 0.5 keeps 1.5 atoms:
    # weights [1, 0.5]. tau = [0.25, 0.75]; every delta (1 or 3) is positive, so each term is tau * huber(delta):
    # huber(1) = 0.5, huber(3) = 3 - 0.5 = 2.5. Sum of weighted terms: 0.25 (0.5 + 0.5 * 2.5) + 0.75 (0.5 + 0.5 * 2.5)
    # = 0.4375 + 1.3125 = 1.75, over B C N sum(w) = 1 * 1 * 2 * 1.5 = 3: 0.58333.
    pred, target = jnp.zeros((1, 1, 2)), jnp.array([[1.0, 3.0]])
    weights = losses.soft_truncation_weights(1, 2, 0.5)
    np.testing.assert_array_equal(weights, [1.0, 0.5])
    np.testing.assert_allclose(losses.weighted_quantile_huber_loss(pred, target, weights), 1.75 / 3, rtol=1e-7)
    # The weighted mean of the target: (1 * 1 + 0.5 * 3) / 1.5 = 5 / 3.
    np.testing.assert_allclose(losses.weighted_mean(target, weights), 5 / 3, rtol=1e-7)


@pytest.mark.parametrize("d", [0, 1, 2, 4])
def test_soft_weights_at_integer_d_equal_the_hard_mask_bit_for_bit(d):
    rng = np.random.default_rng(d)
    b, c, n = 8, 3, 5
    pred = jnp.asarray(rng.normal(size=(b, c, n)), jnp.float32)
    target = losses.sorted_pooled_atoms(jnp.asarray(rng.normal(size=(b, c, n)), jnp.float32))
    mask, weights = losses.truncation_mask(c, n, d), losses.soft_truncation_weights(c, n, float(d))
    masked = jax.jit(losses.masked_quantile_huber_loss)(pred, target, mask)
    weighted = jax.jit(losses.weighted_quantile_huber_loss)(pred, target, weights)
    assert np.array_equal(np.asarray(masked), np.asarray(weighted))
    assert np.array_equal(np.asarray(losses.masked_mean(target, mask)), np.asarray(losses.weighted_mean(target, weights)))
    g_masked = jax.grad(lambda p: losses.masked_quantile_huber_loss(p, target, mask))(pred)
    g_weighted = jax.grad(lambda p: losses.weighted_quantile_huber_loss(p, target, weights))(pred)
    assert np.array_equal(np.asarray(g_masked), np.asarray(g_weighted))


@pytest.mark.slow  # three update programs (~30 s); the smoke tier keeps the loss-level bit test above
def test_an_adaptive_update_at_integer_d_is_the_masked_update_of_that_d():
    """TQC with the adaptive d at 1 (its target weighted) against TQC with d = 1 bound as a value (the masked
    target of `with_hparams`): the same losses and metrics, bit for bit on this CPU; the new critic params to float
    rounding (seen: 4.7e-10), since the bound agent's Adam takes its learning rate as a value, which XLA fuses
    otherwise than the constant of the adaptive agent (tests/test_hparams.py)."""
    rng = np.random.default_rng(0)
    agent_a = TQC(ADAPTIVE, obs_size=3, action_size=2)
    fixed = dataclasses.replace(ADAPTIVE, adaptive_drop=False, drop_max=5.0)
    agent_m = TQC(fixed, obs_size=3, action_size=2)
    agent_m = agent_m.with_hparams(agent_m.hparam_values(fixed))
    state = agent_a.init(jax.random.PRNGKey(1))
    assert float(state.calibration.drop) == 1.0  # drop_init None: drop_per_critic
    batch = tiny_batch(rng)
    key = jax.random.PRNGKey(2)
    new_a, m_a = jax.jit(agent_a.update)(state, batch, key)
    new_m, m_m = jax.jit(agent_m.update)(state.replace(calibration=None), batch, key)
    for name in ("critic_loss", "actor_loss", "target_mean", "q_mean"):
        assert np.array_equal(np.asarray(m_a[name]), np.asarray(m_m[name])), name
    for x, y in zip(jax.tree_util.tree_leaves(new_a.critic_params), jax.tree_util.tree_leaves(new_m.critic_params)):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-6, atol=1e-8)
    assert float(m_a["drop_per_critic_adaptive"]) == 1.0
    # At d = 1.5 the target keeps one atom less than at 1 (2 (5 - 1.5) = 7 of 10, against 8): another loss.
    _, m_half = jax.jit(agent_a.update)(state.replace(calibration=state.calibration.replace(drop=jnp.float32(1.5))),
                                        batch, key)
    assert float(m_half["critic_loss"]) != float(m_a["critic_loss"])
    assert float(m_half["target_mean"]) < float(m_a["target_mean"])  # the dropped atoms are the largest


def tiny_batch(rng, n=16, d=3, a=2):
    from tqc_jax.agents.common import Batch

    return Batch(obs=jnp.asarray(rng.normal(size=(n, d)), jnp.float32),
                 action=jnp.asarray(rng.uniform(-1, 1, (n, a)), jnp.float32),
                 reward=jnp.asarray(rng.normal(size=n), jnp.float32),
                 terminated=jnp.asarray(rng.uniform(size=n) < 0.2, jnp.float32),
                 next_obs=jnp.asarray(rng.normal(size=(n, d)), jnp.float32))


# ---------------------------------------------------------------------------------------- the rule of d
def cal(**values):
    c = DropCalibration.create(values.pop("drop", 2.0))
    return c.replace(**{k: jnp.asarray(v, getattr(c, k).dtype) for k, v in values.items()})


def test_the_update_of_d_by_hand():
    # g = 6 / 3 = 2 (Q above G); scale = 0.95 * 4 + 0.05 * 2 = 3.9; d = 2 + 0.1 * 2 / 3.9 = 2.0512820.
    out = adaptive.update(cal(drop=2.0, gap_scale=4.0, updates=3, gap_sum=6.0, gap_count=3.0), 0.1, 0.05, 5.0)
    np.testing.assert_allclose([out.drop, out.gap_scale, out.gap, out.pairs], [2.0 + 0.2 / 3.9, 3.9, 2.0, 3.0], rtol=1e-6)
    assert int(out.updates) == 4 and float(out.gap_sum) == 0.0 and float(out.gap_count) == 0.0
    # The first update: the scale starts at |g| = 1.5 (Q below G), so d moves by -lr: 2 - 0.1 = 1.9.
    first = adaptive.update(cal(drop=2.0, gap_sum=-3.0, gap_count=2.0), 0.1, 0.05, 5.0)
    np.testing.assert_allclose([first.drop, first.gap_scale], [1.9, 1.5], rtol=1e-6)


def test_d_is_clipped_at_0_and_at_d_max():
    # 0.05 + 0.1 * (-2) / 2 = -0.05 -> 0 (scale 0.5 * 2 + 0.5 * 2 = 2); 4.98 + 0.1 * 3 / 3 = 5.08 -> d_max 5.
    low = adaptive.update(cal(drop=0.05, gap_scale=2.0, updates=1, gap_sum=-2.0, gap_count=1.0), 0.1, 0.5, 5.0)
    high = adaptive.update(cal(drop=4.98, gap_scale=3.0, updates=1, gap_sum=3.0, gap_count=1.0), 0.1, 0.5, 5.0)
    assert float(low.drop) == 0.0 and float(high.drop) == 5.0


def test_d_is_updated_every_drop_every_env_steps_from_the_pairs_summed_since():
    cfg = dataclasses.replace(ADAPTIVE, drop_every=1000, drop_lr=0.1)
    c = cal(drop=1.0)
    one = jnp.ones(3)
    # Before the updates start (learning False) nothing is summed.
    assert float(adaptive.step(c, jnp.array([1.0, 2.0, 3.0]), one, False, 512, cfg).gap_count) == 0.0
    # At env step 512 < 1000: summed, no update (gaps 1 and 2; the third pair did not finish).
    c = adaptive.step(c, jnp.array([1.0, 2.0, 3.0]), jnp.array([1.0, 1.0, 0.0]), True, 512, cfg)
    assert [float(c.gap_sum), float(c.gap_count), int(c.updates), float(c.drop)] == [3.0, 2.0, 0, 1.0]
    # At 1024: one more pair (gap 4), then the update: g = 7 / 3, the first scale |g|, d = 1 + 0.1.
    c = adaptive.step(c, jnp.array([4.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.0]), True, 1024, cfg)
    np.testing.assert_allclose([c.drop, c.gap, c.gap_scale, c.pairs], [1.1, 7 / 3, 7 / 3, 3.0], rtol=1e-6)
    assert int(c.last_update) == 1024 and float(c.gap_count) == 0.0
    # 1536 - 1024 < 1000: no update; at 2048 a due step without finished pairs waits for them (no 0 / 0).
    c = adaptive.step(c, jnp.array([-5.0, 0.0, 0.0]), jnp.array([1.0, 0.0, 0.0]), True, 1536, cfg)
    assert int(c.updates) == 1 and float(c.gap_sum) == -5.0
    c = adaptive.step(c.replace(gap_sum=jnp.float32(0), gap_count=jnp.float32(0)), jnp.zeros(3), jnp.zeros(3), True,
                      2048, cfg)
    assert int(c.updates) == 1 and np.isfinite(float(c.drop)) and float(c.drop) == pytest.approx(1.1)


# ----------------------------------------------------------------------------------------- the returns
def test_the_tracker_by_hand():
    """Two envs, K = 2 slots, horizon 3 (a pair starts every ceil(3 / 2) = 2 steps), gamma 0.5, rewards 1, 2, 4, 8.
    Env 0 runs steps 0-3 of one episode; env 1 terminates at its step 1 and starts a new episode at step 2."""
    tr = returns.init(2, 2, 1, 1)
    obs = lambda t: jnp.array([[10.0 + t], [20.0 + t]])  # noqa: E731
    steps = [(0, 1.0, [0, 0], [1, 1]), (1, 2.0, [0, 1], [2, 2]), (2, 4.0, [0, 0], [3, 1]), (3, 8.0, [0, 0], [4, 2])]
    outs = []
    for t, r, term, ep_len in steps:
        tr, out = returns.observe(tr, obs(t), jnp.full((2, 1), t / 10), jnp.full(2, r), jnp.array(term, jnp.float32),
                                  jnp.zeros(2), obs(t + 1), jnp.array(ep_len), 0.5, horizon=3)
        outs.append(jax.device_get(out))
    # Step 1: env 1's pair from step 0 terminates: G = 1 + 0.5 * 2 = 2, no tail.
    assert outs[1].weight.tolist() == [[0, 0], [1, 0]] and outs[1].ret[1, 0] == 2.0 and outs[1].tail_discount[1, 0] == 0
    assert outs[1].obs[1, 0, 0] == 20.0
    # Step 2: env 0's pair from step 0 reaches the horizon: G = 1 + 1 + 1 = 3 (r_t gamma^k = 1, 0.5 * 2, 0.25 * 4),
    # its tail gamma^3 = 0.125 from the observation after step 2 (13).
    assert outs[2].weight.tolist() == [[1, 0], [0, 0]]
    assert outs[2].ret[0, 0] == 3.0 and outs[2].tail_discount[0, 0] == 0.125 and outs[2].tail_obs[0, 0] == 13.0
    # Step 3: nothing finishes; env 0's second pair (from step 2: 4 + 0.5 * 8 = 8) and env 1's pair of its new
    # episode (from the step with episode_length 1, obs 22: 4 + 0.5 * 8 = 8) are in flight with gamma^2.
    assert outs[3].weight.sum() == 0
    assert tr.active.tolist() == [[False, True], [True, False]]
    assert float(tr.ret[0, 1]) == 8.0 and float(tr.ret[1, 0]) == 8.0 and float(tr.discount[0, 1]) == 0.25
    assert float(tr.obs[0, 1, 0]) == 12.0 and float(tr.obs[1, 0, 0]) == 22.0 and tr.action[0, 1, 0] == np.float32(0.2)


def test_a_truncation_bootstraps_and_a_termination_does_not():
    tr = returns.init(2, 1, 1, 1)
    o = jnp.zeros((2, 1))
    tr, out = returns.observe(tr, o, o, jnp.ones(2), jnp.array([1.0, 0.0]), jnp.array([1.0, 1.0]), o + 7,
                              jnp.array([1, 1]), 0.9, horizon=300)
    # Both finish after one reward; env 0 is terminated (and truncated: the termination wins), env 1 only truncated.
    assert out.weight.tolist() == [[1.0], [1.0]] and out.ret.tolist() == [[1.0], [1.0]]
    np.testing.assert_allclose(out.tail_discount, [[0.0], [0.9]])
    assert not tr.active.any()


class RecordingTQC(TQC):
    """TQC whose `calibrate` sums what the loop gives it (no critics involved): the finished pairs' returns in
    gap_sum, their count in gap_count and their tail discounts in gap."""

    def calibrate(self, state, finished, key, learning, env_steps):
        c, w = state.calibration, finished.weight
        return c.replace(gap_sum=c.gap_sum + jnp.sum(w * finished.ret), gap_count=c.gap_count + jnp.sum(w),
                         gap=c.gap + jnp.sum(w * finished.tail_discount))


@pytest.mark.parametrize("terminate_at", [None, pytest.param(3, marks=pytest.mark.slow)])  # a chunk program each;
# the smoke tier keeps the time-limit one (terminations by hand: test_a_truncation_bootstraps_and_a_termination_...)
def test_the_loop_tracks_the_counting_envs_returns(terminate_at):
    """The counting env (reward 1 per step, episodes of 5 steps) through the loop's training chunk: 4 envs, 25
    vector steps (5 episodes each) after the first reset, gamma 0.5, horizon 3, K = 2 (pairs start at steps 0, 2, 4).
    Time limit: per episode, the pair from step 0 ends at its horizon (G = 1 + 0.5 + 0.25 = 1.75, tail 0.125), the
    one from step 2 at the horizon and the time limit (1.75, 0.125), the one from step 4 at the time limit (1, 0.5):
    G 4.5, 3 pairs, tails 0.75 per episode. Termination after 3 steps (at step 2): the pairs from steps 0 and 2 end
    there, G 1.75 and 1, tails 0: G 2.75, 2 pairs per episode of 3 steps, 8 episodes and 1 step per env. (The
recording agent replaces `calibrate`, so the totals are the loop's alone.)"""
    agent = dataclasses.replace(ADAPTIVE, drop_horizon=3, drop_pairs=2)
    cfg = TrainConfig(env="counting", agent=agent, loop=tiny.loop_cfg(total_steps=100, learning_starts=4))
    env = toy_envs.CountingEnv(episode_length=5, terminate_at=terminate_at)
    trainer = Trainer(cfg, env=env, agent_factory=RecordingTQC)
    carry, _ = trainer.train()
    c = carry.agent.calibration
    per_env = (4.5 * 5, 3 * 5, 0.75 * 5) if terminate_at is None else (2.75 * 8, 2 * 8, 0.0)
    np.testing.assert_allclose([c.gap_sum, c.gap_count, c.gap], np.array(per_env) * 4, rtol=1e-6)
    if terminate_at is None:  # every episode ended with the 25th step: nothing in flight
        assert not carry.returns.active.any()
    else:  # the 25th step is step 0 of the 9th episode: its pair is in flight, G = 1 so far
        assert carry.returns.active[:, 0].all() and np.array_equal(carry.returns.ret[:, 0], np.ones(4, np.float32))


# ----------------------------------------------------------------------------------- config and wiring
def test_the_fields_are_checked_with_one_line_each():
    with pytest.raises(ConfigError, match=r"^TQCConfig.drop_lr=0.2 is read only with adaptive_drop=True$"):
        TQCConfig(drop_lr=0.2)
    with pytest.raises(ConfigError, match=r"drop_max must be in \[0.0, 25\), got 25.0"):
        TQCConfig(adaptive_drop=True, drop_max=25.0)
    with pytest.raises(ConfigError, match=r"drop_init must be in \[0.0, 5.0\], got 6.0"):
        TQCConfig(adaptive_drop=True, drop_init=6.0)
    with pytest.raises(ConfigError, match=r"drop_per_critic=6 \(the adaptive d's initial value\) exceeds drop_max=5.0"):
        TQCConfig(adaptive_drop=True, drop_per_critic=6)
    with pytest.raises(ConfigError, match=r"drop_gap_rate must be in \(0.0, 1.0\], got 0.0"):
        TQCConfig(adaptive_drop=True, drop_gap_rate=0.0)
    with pytest.raises(ConfigError, match=r"drop_every must be a positive integer, got 0"):
        TQCConfig(adaptive_drop=True, drop_every=0)
    with pytest.raises(ConfigError, match=r"drop_pairs=301 exceeds drop_horizon=300"):
        TQCConfig(adaptive_drop=True, drop_pairs=301)
    with pytest.raises(ConfigError, match=r"truncation='top_k' is unused with adaptive_drop=True"):
        TQCConfig(adaptive_drop=True, truncation="top_k")
    TQCConfig(adaptive_drop=True, truncation="top_k", actor_drop_per_critic=1)  # the actor uses it


def test_off_leaves_the_state_metrics_and_carry_as_they_were():
    loop = Loop(TrainConfig(env="toy_counting", agent=tiny.TQC, loop=tiny.loop_cfg()))
    carry = jax.eval_shape(loop.init, jax.random.PRNGKey(0))
    assert carry.agent.calibration is None and carry.returns is None and not loop.tracks_returns
    assert not set(adaptive.METRICS) & set(loop.agent.metric_shapes())
    on = Loop(TrainConfig(env="toy_counting", agent=ADAPTIVE, loop=tiny.loop_cfg()))
    assert set(adaptive.METRICS) <= set(on.agent.metric_shapes())
    shapes = jax.eval_shape(on.init, jax.random.PRNGKey(0))
    assert shapes.returns.obs.shape == (4, 8, 2) and shapes.agent.calibration.drop.shape == ()


def test_a_vmapped_d_is_refused_with_the_adaptive_d():
    from tqc_platform.errors import InputValueError

    cfg = TrainConfig(env="toy_counting", agent=ADAPTIVE, loop=tiny.loop_cfg())
    with pytest.raises(InputValueError, match=r"drop_per_critic as a vmapped value \(1, 2\) with --agent.adaptive-drop"):
        HParamTrainer(Loop(cfg), [ADAPTIVE, dataclasses.replace(ADAPTIVE, drop_per_critic=2)], 1)


def test_checkpoint_round_trip_and_exact_resume_keep_d(tmp_path):
    """Checkpoint after 2 of 4 chunks, restore into a fresh trainer, train on: the same d, tracker and params as
    the uninterrupted run, bit for bit."""
    cfg = TrainConfig(env="toy_counting", agent=dataclasses.replace(ADAPTIVE, drop_every=8, drop_horizon=4,
                                                                    drop_pairs=2),
                      loop=tiny.loop_cfg(total_steps=400))
    trainer = Trainer(cfg)
    ckpt = Checkpointer(tmp_path / "ck")
    saved = {}

    def on_chunk(carry, step, metrics):
        if step == 200:
            ckpt.save(step, carry, {})
            saved["carry"] = jax.tree_util.tree_map(lambda x: np.array(x, copy=True), jax.device_get(carry))

    final, history = trainer.train(on_chunk=on_chunk)
    ckpt.close()
    fresh = Trainer(cfg)
    carry, _ = Checkpointer(tmp_path / "ck").restore(fresh.init(), 200)
    for x, y in zip(jax.tree_util.tree_leaves(jax.device_get(carry)), jax.tree_util.tree_leaves(saved["carry"])):
        np.testing.assert_array_equal(np.asarray(x), y)
    assert float(carry.agent.calibration.drop) == float(saved["carry"].agent.calibration.drop)
    resumed, _ = fresh.train(carry)
    for x, y in zip(jax.tree_util.tree_leaves(jax.device_get(resumed)), jax.tree_util.tree_leaves(jax.device_get(final))):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    drops = [h["drop_per_critic_adaptive"] for h in history if "drop_per_critic_adaptive" in h]
    assert int(final.agent.calibration.updates) > 0 and len(set(drops)) > 1  # d moved


@pytest.mark.slow  # three CLI runs (~30 s); the smoke tier keeps the exact resume of d above
def test_a_tiny_cli_run_moves_d_and_resumes(tmp_path):
    """scripts/train.py's entry point on the counting env with --agent.adaptive-drop: d is logged, leaves its start
    (1.5), stays in [0, d_max]; a resume goes on from the checkpoint's d (the same as the uninterrupted run's)."""
    flags = ["--agent.adaptive-drop", "--agent.drop-init", "1.5", "--agent.drop-max", "3", "--agent.drop-every", "8",
             "--agent.gamma", "0.5", "--loop.eval-every", "0", "--log.no-tensorboard"]
    a, b = tmp_path / "a", tmp_path / "b"
    argv = tiny.args("toy_counting", *flags)
    assert train_main(argv + ["--total-steps", "400", "--run-dir", str(a)]) == 0
    rows = [json.loads(line) for line in (a / "metrics.jsonl").read_text().splitlines()]
    drops = [r["drop_per_critic_adaptive"] for r in rows if "drop_per_critic_adaptive" in r]
    assert drops and all(0.0 <= x <= 3.0 for x in drops) and any(abs(x - 1.5) > 0.05 for x in drops)
    assert all(np.isfinite(r["q_mc_gap"]) for r in rows if "q_mc_gap" in r)
    assert json.loads((a / "config.json").read_text())["train"]["agent"]["adaptive_drop"] is True
    assert train_main(argv + ["--total-steps", "200", "--run-dir", str(b)]) == 0
    assert train_main(["--resume", str(b), "--total-steps", "400", "--log.no-progress-bar"]) == 0
    got = [json.loads(line) for line in (b / "metrics.jsonl").read_text().splitlines()]
    # As tests/test_cli.py's resume: the resumed program is compiled anew; rounding may differ in the last bits.
    np.testing.assert_allclose([r.get("drop_per_critic_adaptive", np.nan) for r in got],
                               [r.get("drop_per_critic_adaptive", np.nan) for r in rows], rtol=1e-5)


@pytest.mark.slow  # four programs (~110 s)
def test_seeds_and_one_device_data_parallel_take_the_adaptive_d():
    """Vmapped seeds: seed 0 of a 2-seed program is the single run to float tolerance (batched products round
    otherwise, tests/test_seeds.py); the data-parallel trainer on one device is `Trainer` bit for bit."""
    from tqc_jax.training.parallel import DataParallelTrainer
    from tqc_jax.training.programs import SeedTrainer

    cfg = TrainConfig(env="toy_counting", agent=dataclasses.replace(ADAPTIVE, drop_every=8), loop=tiny.loop_cfg())
    single, _ = Trainer(cfg).train()
    seeds, _ = SeedTrainer(Trainer(cfg), 2).train()
    assert seeds.returns.obs.shape[:2] == (2, 4) and seeds.agent.calibration.drop.shape == (2,)
    np.testing.assert_allclose(seeds.agent.calibration.drop[0], single.agent.calibration.drop, rtol=1e-4, atol=1e-5)
    assert int(seeds.agent.calibration.updates[0]) == int(single.agent.calibration.updates) > 0
    dp, _ = DataParallelTrainer(cfg, devices=1).train()  # its keys have a device axis: the agent and tracker
    for part in ("agent", "returns"):
        a, b = (jax.tree_util.tree_leaves(jax.device_get(getattr(c, part))) for c in (dp, single))
        for x, y in zip(a, b):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow
def test_two_devices(tmp_path):
    """Two fake CPU devices: the tracker sharded by env, d replicated, the pairs summed over the devices."""
    from test_parallel import run_two_devices

    run_two_devices("two_devices_adaptive.py", tmp_path)


def test_the_grid_trains_tqc_cells_with_the_adaptive_d(capsys):
    from tqc_jax.experiments.grid import GridConfig, cells, main

    base = TrainConfig(env="toy_counting", agent=dataclasses.replace(tiny.TQC, n_quantiles=10), loop=tiny.loop_cfg())
    grid = GridConfig(env="toy_counting", algos=("tqc", "sac"), drop_per_critic=(0, 2), adaptive_drop=True)
    got = cells(grid, base)
    # axes: the d axis around the base (the base cell itself only without axes); each TQC cell starts d at its own.
    assert [c.label for c in got] == ["sac", "tqc N=10 d=0 Nc=2 adaptive", "tqc N=10 d=2 Nc=2 adaptive"]
    assert [c.cfg.agent.drop_per_critic for c in got if c.cfg.algo == "tqc"] == [0, 2]
    assert all(c.cfg.agent.adaptive_drop for c in got if c.cfg.algo == "tqc")
    assert main(["--env", "ant", "--algos", "tqc", "--adaptive-drop", "--dry-run"]) == 0
    assert "  tqc N=25 d=2 Nc=3 adaptive" in capsys.readouterr().out
