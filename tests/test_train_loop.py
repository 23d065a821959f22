"""The on-device loop: one program (the physics traced once, evaluation inside), no recompilation across chunks,
the in-program evaluation = the separate rollout, seeds, truncation vs termination end to end."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import tiny
import toy_envs
from close import RUN, assert_metrics_close
from tqc_jax.config import BufferConfig
from tqc_jax.training.loop import chunk_phase, eval_key
from tqc_jax.training.programs import Trainer

EVAL_KEYS = ("eval_return", "eval_return_std", "eval_length", "eval_success")

toy_cfg = tiny.counting_cfg  # the counting env with an agent that learns its known Q values


def test_no_recompilation_across_chunks():
    trainer = Trainer(toy_cfg(total_steps=4 * 100 * 3), env=toy_envs.CountingEnv())
    carry = trainer.init()
    before = dict(toy_envs.TRACES)
    carry, m1 = trainer.chunk(carry)
    after_first = dict(toy_envs.TRACES)
    assert after_first["step"] > before["step"], "the first chunk traces the env"
    assert "eval_return" not in m1
    for step in (None, 800, None):  # chunks with and without their evaluation: the same program
        carry, m = trainer.chunk(carry, eval_step=step)
        assert ("eval_return" in m) == (step is not None)
    carry, _ = trainer.evaluate(carry, 1600)  # evaluation alone: the same program again
    assert toy_envs.TRACES == after_first, "later chunks must reuse the compiled chunk"
    assert trainer.chunk_program._cache_size() == 1
    assert int(carry.vec_step) == 400 and int(carry.buffer.insert_count) == 400


def test_the_training_program_traces_the_physics_once():
    """What is counted: the Python calls of `CountingEnv.step` / `.reset` while JAX traces, i.e. the copies of
    the env's step (and reset) in the compiled program. Compiling the training program (its evaluation
    inside) traces `step` once and `reset` once: the training and the evaluation rows go through the same
    vectorised step, and the same vectorised reset serves the finished training envs and the evaluation
    rounds; `init` traces neither (the first chunk resets the new run's envs). Running it with and without
    evaluations, and evaluating alone, traces nothing more. `compile` returns a compiled copy and leaves the
    program as it was, so it compiles again."""
    trainer = Trainer(toy_cfg(total_steps=4 * 100 * 3, eval_every=800, num_eval_envs=6), env=toy_envs.CountingEnv())
    before = dict(toy_envs.TRACES)
    carry = trainer.init()
    assert toy_envs.TRACES == before, "init leaves the env to the first chunk: no reset compiled there"
    jitted = trainer.chunk_program
    program = trainer.compile(carry)
    assert set(program.compile_times) == {"chunk"}  # one program: nothing else to compile
    assert trainer.chunk_program is jitted and not trainer.compile_times and program.chunk_program is not jitted
    assert toy_envs.TRACES["step"] - before["step"] == 1
    assert toy_envs.TRACES["reset"] - before["reset"] == 1
    compiled = dict(toy_envs.TRACES)
    again = trainer.compile(carry)
    assert set(again.compile_times) == {"chunk"} and again.chunk_program is not program.chunk_program
    carry, history = program.train(carry)
    assert ["eval_return" in h for h in history] == [False, True, True]
    carry, [ev] = program.evaluate(carry, 1200)
    # the same episodes as the run's final evaluation: one compiled program, the same agent and key, so exact
    assert ev == {k: history[-1][k] for k in ev}
    assert toy_envs.TRACES == compiled


def goal_cfg(**loop):
    return tiny.goal_cfg(**{"eval_every": 100, "seed": 2, **loop})


@pytest.mark.parametrize("num_eval_envs", [3, 10])
def test_in_program_evaluation_is_the_separate_rollout(num_eval_envs):
    """The evaluation inside the chunk's program gives the metrics of `rollout_episodes` (`Loop.evaluate`)
    for the agent the chunk leaves and the key `eval_key(PRNGKey(seed), step)`: 3 episodes on 4 rows (one round, a
    row masked out) and 10 (three rounds, the last one half masked). Episodes end at different steps
    (success terminates them), so the masking after an episode's end is exercised too. The chunk and the jitted
    `Loop.evaluate` are two compiled programs of the same episodes: their metrics agree to `close.RUN` (a
    success or an episode length that flipped would be off by 1/n, far outside it)."""
    trainer = Trainer(goal_cfg(num_eval_envs=num_eval_envs), env=toy_envs.PointGoalEnv(episode_length=9,
                                                                                      terminate_on_success=True))
    assert trainer.loop.eval_rounds == (1 if num_eval_envs == 3 else 3)
    reference = jax.jit(trainer.loop.evaluate)
    want = {}

    def hook(carry, step, m):  # the carry is still valid here: the next chunk has not taken it yet
        want[step] = {k: float(v) for k, v in reference(carry.agent, eval_key(jax.random.PRNGKey(2), step)).items()}

    carry, history = trainer.train(on_chunk=hook)
    evaluated = [h for h in history if "eval_return" in h]
    assert [h["env_steps"] for h in evaluated] == [100, 200, 300]
    for h in evaluated:
        assert_metrics_close({k: h[k] for k in EVAL_KEYS}, want[h["env_steps"]], **RUN, what=h["env_steps"])
    # evaluation alone (training switched off): the same numbers, the carry given back unchanged (exact: the
    # program passes it through without arithmetic)
    before = jax.device_get(carry)
    carry, [ev] = trainer.evaluate(carry, 777)
    assert_metrics_close(ev, {k: float(v) for k, v in reference(carry.agent, eval_key(jax.random.PRNGKey(2), 777)).items()},
                         **RUN)
    for a, b in zip(jax.tree_util.tree_leaves(before), jax.tree_util.tree_leaves(carry)):
        np.testing.assert_array_equal(a, np.asarray(b))
    assert min(h["eval_length"] for h in evaluated) < 9, "episodes ended early: their later steps were masked out"


def test_two_seeds_give_different_results_and_same_seed_repeats():
    env = toy_envs.CountingEnv()
    trainer = Trainer(toy_cfg(total_steps=400), env=env)
    outs = []
    for seed in (0, 0, 1):
        carry, _ = trainer.chunk(trainer.init(seed=seed))
        outs.append(jax.tree_util.tree_leaves(carry.agent.actor_params))
    assert all(np.array_equal(a, b) for a, b in zip(outs[0], outs[1]))  # one program, the same inputs: exact
    assert any(not np.allclose(a, b) for a, b in zip(outs[0], outs[2]))


@pytest.fixture(scope="module")
def trained():
    """Reward 1 per step; episodes end at step 5 by truncation (time limit) in one env and by termination
    in the other. In the truncated env the observation is constant (~0), so the MDP has one state whose
    value is 1 / (1 - gamma); in the terminating env it is t / 5."""
    results = {}
    for kind, env in (("truncation", toy_envs.CountingEnv(episode_length=5, horizon=1e9)),
                      ("termination", toy_envs.CountingEnv(episode_length=1000, terminate_at=5))):
        trainer = Trainer(toy_cfg(), env=env)
        carry, history = trainer.train()
        results[kind] = (trainer, carry, history)
    return results


@pytest.mark.parametrize("kind", ["truncation", "termination"])
def test_buffer_keeps_true_final_obs_and_separates_flags(kind):
    env = (toy_envs.CountingEnv(episode_length=5) if kind == "truncation"
           else toy_envs.CountingEnv(episode_length=1000, terminate_at=5))
    trainer = Trainer(toy_cfg(total_steps=400, learning_starts=10_000), env=env)
    carry, _ = trainer.chunk(trainer.init())
    n = int(carry.buffer.insert_count)
    data = jax.tree_util.tree_map(lambda x: np.asarray(x[:n]), carry.buffer.data)
    t_next = np.round(data["next_obs"][..., 0] * 5.0)  # step index after the transition
    t_obs = np.round(data["obs"][..., 0] * 5.0)
    ends = t_next == 5.0
    assert ends.any()
    # The stored successor of a final step is the true final observation (t = 5), not the reset one.
    np.testing.assert_array_equal(t_obs[ends], 4.0)
    np.testing.assert_array_equal(t_next, t_obs + 1.0)
    if kind == "truncation":
        np.testing.assert_array_equal(data["truncated"][ends], 1.0)
        np.testing.assert_array_equal(data["truncated"][~ends], 0.0)
        np.testing.assert_array_equal(data["terminated"], 0.0)
    else:
        np.testing.assert_array_equal(data["terminated"][ends], 1.0)
        np.testing.assert_array_equal(data["terminated"][~ends], 0.0)
        np.testing.assert_array_equal(data["truncated"], 0.0)
    # The env the policy acts on was reset after the end.
    assert float(np.asarray(carry.env.env.obs[..., 0]).max()) <= 0.8 + 1e-6


def test_loop_bootstraps_through_truncation_not_termination(trained):
    # gamma = 0.9, reward 1 per step. Bootstrapping through the time limit: Q = 1 / (1 - 0.9) = 10 at every
    # step. Terminating at step 5: Q(t=0) = 1 + .9 + .81 + .729 + .6561 = 4.0951 and Q(t=4) = 1.
    q = {}
    for kind, (trainer, carry, _) in trained.items():
        obs = jnp.array([[0.0, 0.0], [0.8 if kind == "termination" else 0.0, 0.0]])
        atoms = trainer.loop.agent.critic_atoms(carry.agent, obs, jnp.zeros((2, 1)))
        q[kind] = np.asarray(atoms.mean(axis=(0, 2)))
    assert 8.5 < q["truncation"][0] < 11.5 and 8.5 < q["truncation"][1] < 11.5, q
    assert 3.6 < q["termination"][0] < 4.6 and 0.7 < q["termination"][1] < 1.3, q


@pytest.mark.slow
def test_nstep_returns_bootstrap_through_truncation_not_termination():
    """The same two MDPs as `trained`, learned from 3-step returns (`--buffer.n-step 3`): the same values, so the
    window stops at the episode's end, bootstraps with gamma**k from the true final observation after a time
    limit and not at all after a termination."""
    q = {}
    for kind, env in (("truncation", toy_envs.CountingEnv(episode_length=5, horizon=1e9)),
                      ("termination", toy_envs.CountingEnv(episode_length=1000, terminate_at=5))):
        cfg = toy_cfg()
        trainer = Trainer(cfg.replace(buffer=BufferConfig(capacity=cfg.buffer.capacity, n_step=3)), env=env)
        assert trainer.loop.replay.sample.__qualname__.startswith("make_nstep_buffer")
        carry, _ = trainer.train()
        obs = jnp.array([[0.0, 0.0], [0.8 if kind == "termination" else 0.0, 0.0]])
        atoms = trainer.loop.agent.critic_atoms(carry.agent, obs, jnp.zeros((2, 1)))
        q[kind] = np.asarray(atoms.mean(axis=(0, 2)))
    assert 8.5 < q["truncation"][0] < 11.5 and 8.5 < q["truncation"][1] < 11.5, q
    assert 3.6 < q["termination"][0] < 4.6 and 0.7 < q["termination"][1] < 1.3, q


def test_history_and_eval(trained):
    trainer, carry, history = trained["truncation"]
    assert len(history) == trainer.loop.num_chunks == 6
    last = history[-1]
    assert last["env_steps"] == 2400 and "eval_return" in last
    assert last["eval_return"] == pytest.approx(5.0)  # 5 steps of reward 1 before the time limit
    assert last["train_return"] == pytest.approx(5.0)
    assert np.isfinite(last["critic_loss"])


def test_chunk_phase_by_hand():
    """The chunk's index arithmetic, worked out by hand for 3 training iterations and 2 evaluation rounds of 2
    steps: 1 + 3 + 1 + 2 * 2 = 9 iterations. i = 0 resets the training rows, 1..3 train (output rows 0..2),
    4 resets the rows for round 0, 5..8 are evaluation steps j = i - 5 = 0..3 (round j // 2, step j % 2);
    step 1 of round 0 (i = 6) ends a round with a successor, so it resets the rows with round 1's keys. Outside
    the evaluation steps rnd = t = 0, and the iterations that do not train write the spare row 3."""
    names = ("first_reset", "training", "eval_reset", "evaluating", "rnd", "t", "round_ends", "reset_round",
             "out_row")
    want = {  # i: the fields in the order of `names`
        0: (1, 0, 0, 0, 0, 0, 0, 1, 3),
        1: (0, 1, 0, 0, 0, 0, 0, 1, 0),
        2: (0, 1, 0, 0, 0, 0, 0, 1, 1),
        3: (0, 1, 0, 0, 0, 0, 0, 1, 2),
        4: (0, 0, 1, 0, 0, 0, 0, 0, 3),
        5: (0, 0, 0, 1, 0, 0, 0, 1, 3),
        6: (0, 0, 0, 1, 0, 1, 1, 1, 3),
        7: (0, 0, 0, 1, 1, 0, 0, 1, 3),
        8: (0, 0, 0, 1, 1, 1, 0, 1, 3),
    }
    phases = jax.jit(jax.vmap(lambda i: chunk_phase(i, 3, 2, 2)))(jnp.arange(9))
    for i, row in want.items():
        got = tuple(int(getattr(phases, n)[i]) for n in names)
        assert got == row, (i, dict(zip(names, got)))
    assert [bool(phases.on_training_rows[i]) for i in range(9)] == [True] * 4 + [False] * 5
    assert Trainer(toy_cfg(steps_per_chunk=3, num_eval_envs=8), env=toy_envs.CountingEnv(episode_length=2)
                   ).loop.chunk_iterations == 9  # 8 eval episodes on 4 rows: 2 rounds
