"""Hyperparameters as a vmap axis (issue 28, item 1): the learning rates, tau, gamma and TQC's d as values bound to
the agent (`ActorCritic.with_hparams`), d as a mask over the sorted pooled atoms, and cells that differ only in
such values trained as one vmapped program (`programs.HParamTrainer`; the grid's `--vmap-values`).

What is exact and what is close, and why (exact float equality only where one program runs on the same inputs;
elsewhere a tolerance with its reason, tests/close.py):

* Adam with a traced learning rate and Adam with the constant, the Polyak step with tau and 1 - tau given as values
  and optax's with the Python number: the same float32 operations on the same float32 values, but two compiled
  programs (a constant can be folded into its neighbours, a product contracted into an FMA): equal to one or two
  roundings. Bit-identical on the CPUs seen so far; not promised by XLA.
* d as a mask keeps exactly the slice's atoms (the same values at the same positions of the sorted pool: a sort
  and a gather move values, they compute none), so that is exact; the critic's targets computed from them with
  gamma a value against gamma a constant are two programs again (a rounding); the masked loss sums the same terms
  over a longer, zero-padded axis, in another order: equal to float rounding only (rtol 1e-6).
* SAC bound to its own config's values against the default SAC, in one jitted `update_many`: two programs, the
  same operations (equal to a rounding: 1e-6).
* A whole training program with the values as runtime scalars against the cell's own program: XLA fuses a product
  with a runtime scalar differently from one with a constant, so the last bits differ (~1e-8 after 200 env steps).
* A run of the vmapped program of G > 1 settings against the same cell trained alone: besides that, the matrix
  products are batched over G K runs instead of K (rounded differently, ~1e-7) and TQC's loss is the masked one;
  after a short run the states agree to rtol 1e-4 / atol 1e-5 (as seeds against the single run, tests/test_seeds.py).
* Concatenating and splitting carries moves values: exact.
"""

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from close import assert_trees_close
from tqc_jax.agents.common import Batch, polyak
from tqc_jax.config import LoopConfig, SACConfig, TQCConfig, TrainConfig
from tqc_jax.core import losses
from tqc_jax.training.loop import Loop
from tqc_jax.training.programs import HParamTrainer, SeedTrainer, concat_runs, split_runs

AGENT = TQCConfig(n_quantiles=5, n_critics=2, drop_per_critic=1, actor_hidden=(8,), critic_hidden=(8,), gamma=0.5)
LOOP = LoopConfig(num_envs=4, total_steps=200, learning_starts=40, batch_size=16, grad_updates_per_step=1,
                  steps_per_chunk=25, eval_every=100, num_eval_envs=2)
CFG = TrainConfig(env="toy_counting", agent=AGENT, loop=LOOP)


def leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def batch(rng, n=16, d=3, a=2):
    return Batch(obs=jnp.asarray(rng.normal(size=(n, d)), jnp.float32),
                 action=jnp.asarray(rng.uniform(-1, 1, (n, a)), jnp.float32),
                 reward=jnp.asarray(rng.normal(size=n), jnp.float32),
                 terminated=jnp.asarray(rng.uniform(size=n) < 0.2, jnp.float32),
                 next_obs=jnp.asarray(rng.normal(size=(n, d)), jnp.float32))


# One float32 rounding more or less in a value of magnitude m moves it by ~1.2e-7 m; the values compared below
# are O(1) (normal draws, |x| < 5), so rtol 1e-6 with atol 1e-6 allows a few roundings and nothing more.
ROUNDING = dict(rtol=1e-6, atol=1e-6)


# ------------------------------------------------------------------- the arithmetic, to a rounding
def test_adam_with_a_traced_learning_rate_is_adam_with_the_constant():
    """Five Adam steps in a `lax.scan` from a state passed in (as the loop steps it: the step count is state).
    (Unrolled from `init` inside one jit, the count is a compile-time constant and XLA may fold the constant
    learning rate into the bias correction; then the last bit of the two can differ: 1.2e-7 seen here.)"""
    rng = np.random.default_rng(0)
    params = {"w": jnp.asarray(rng.normal(size=(7, 5)), jnp.float32), "b": jnp.zeros(5, jnp.float32)}
    grads = jax.tree_util.tree_map(lambda p: jnp.asarray(rng.normal(size=(5,) + p.shape), jnp.float32), params)

    def steps(lr, params, opt_state):
        tx = optax.adam(lr)

        def step(carry, g):
            p, s = carry
            updates, s = tx.update(g, s, p)
            return (optax.apply_updates(p, updates), s), None

        return jax.lax.scan(step, (params, opt_state), grads)[0]

    state = optax.adam(3e-4).init(params)
    a = jax.jit(lambda p, s: steps(3e-4, p, s))(params, state)
    b = jax.jit(steps)(jnp.float32(3e-4), params, state)
    assert jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)  # the same optimiser state
    assert_trees_close(a, b, **ROUNDING)  # two programs (the rate folded in or not): to a rounding; the count exact
    c = jax.jit(steps)(jnp.float32(1e-3), params, state)
    # the value is used: 5 steps of 7e-4 more move every weight by ~3.5e-3, far outside ROUNDING
    assert np.abs(leaves(c)[0] - leaves(a)[0]).min() > 1e-4


def test_polyak_with_given_rates_is_optax_incremental_update():
    rng = np.random.default_rng(1)
    new, old = (jnp.asarray(rng.normal(size=(6, 4)), jnp.float32) for _ in range(2))
    for tau in (0.005, 0.05, 0.3):
        want = jax.jit(lambda n, o: optax.incremental_update(n, o, tau))(new, old)
        keep = np.float32(1.0 - tau)  # rounded once from the Python number, like the constant
        got = jax.jit(polyak)(new, old, jnp.float32(tau), jnp.asarray(keep))
        # two programs (tau a value or a constant; tau * new + keep * old may become an FMA): to a rounding
        np.testing.assert_allclose(np.asarray(got), np.asarray(want), **ROUNDING, err_msg=str(tau))


# ------------------------------------------------------------------------------------------------ d as a mask
def test_the_truncation_mask_by_hand():
    # C = 2 critics of N = 3 atoms, d = 1: the C (N - d) = 4 smallest of the 6 pooled atoms are kept.
    np.testing.assert_array_equal(losses.truncation_mask(2, 3, 1), [True, True, True, True, False, False])
    np.testing.assert_array_equal(losses.truncation_mask(2, 3, 0), [True] * 6)
    np.testing.assert_array_equal(jax.jit(losses.truncation_mask, static_argnums=(0, 1))(2, 3, jnp.int32(2)),
                                  [True, True, False, False, False, False])
    atoms = jnp.array([[[3.0, 1.0, 5.0], [0.0, 4.0, 2.0]]])  # (B=1, C=2, N=3)
    np.testing.assert_array_equal(losses.sorted_pooled_atoms(atoms), [[0, 1, 2, 3, 4, 5]])
    # The masked mean of a target (B=1, M=6) over the 4 kept atoms: (0 + 1 + 2 + 3) / 4.
    assert float(losses.masked_mean(losses.sorted_pooled_atoms(atoms), losses.truncation_mask(2, 3, 1))) == 1.5


@pytest.mark.parametrize("d", [0, 1, 2, 4])
def test_d_as_a_mask_equals_d_as_a_slice(d):
    rng = np.random.default_rng(d)
    b, c, n = 8, 3, 5
    atoms = jnp.asarray(rng.normal(size=(b, c, n)), jnp.float32)
    reward, terminated = jnp.asarray(rng.normal(size=b), jnp.float32), jnp.asarray(rng.uniform(size=b) < .3, jnp.float32)
    log_prob, alpha = jnp.asarray(rng.normal(size=b), jnp.float32), jnp.float32(0.2)
    sliced = losses.truncated_target_atoms(atoms, d)
    mask = losses.truncation_mask(c, n, d)
    pooled = losses.sorted_pooled_atoms(atoms)
    assert np.array_equal(np.asarray(pooled[:, mask]), np.asarray(sliced))  # the same atoms, the same places
    # As the agents compute them, jitted: the default with d and gamma Python numbers, the bound one with values.
    target_slice = jax.jit(lambda *x: losses.critic_target(*x[:2], losses.truncated_target_atoms(x[2], d), *x[3:],
                                                           0.99))(reward, terminated, atoms, log_prob, alpha)
    target_mask = jax.jit(lambda *x: losses.critic_target(*x[:2], losses.sorted_pooled_atoms(x[2]), *x[3:]))(
        reward, terminated, atoms, log_prob, alpha, jnp.float32(0.99))
    # the same atoms through two programs (gamma a value or a constant): the same targets to a rounding
    np.testing.assert_allclose(np.asarray(target_mask[:, mask]), np.asarray(target_slice), **ROUNDING)
    pred = jnp.asarray(rng.normal(size=(b, c, n)), jnp.float32)
    # The same terms summed in another order (over M = C N with zeros, not the C (N - d) kept): float rounding.
    np.testing.assert_allclose(losses.masked_quantile_huber_loss(pred, target_mask, mask),
                               losses.quantile_huber_loss(pred, target_slice), rtol=1e-6)
    np.testing.assert_allclose(losses.masked_mean(target_mask, mask), jnp.mean(target_slice), rtol=1e-6)


def test_two_d_values_give_different_targets():
    from tqc_jax.agents.tqc import TQC

    agent = TQC(AGENT, 3, 2)
    state = agent.init(jax.random.PRNGKey(0))
    b = batch(np.random.default_rng(2))
    values = agent.hparam_values(AGENT)

    @jax.jit
    def step(d):
        bound = agent.with_hparams(dict(values, drop_per_critic=d))
        return bound.update(state, b, jax.random.PRNGKey(3))

    (s0, m0), (s3, m3) = step(jnp.int32(0)), step(jnp.int32(3))
    assert float(m3["target_mean"]) < float(m0["target_mean"])  # d = 3 drops the largest atoms: a lower target
    assert float(m0["critic_loss"]) != float(m3["critic_loss"])
    assert not np.array_equal(leaves(s0.critic_params)[0], leaves(s3.critic_params)[0])
    # d = 0 bound as a value is the untruncated default agent (to float rounding: the masked loss).
    _, m_default = jax.jit(TQC(dataclasses.replace(AGENT, drop_per_critic=0), 3, 2).update)(state, b,
                                                                                           jax.random.PRNGKey(3))
    # Nothing masked: the same mean of the same 16 x 10 target atoms, but summed by two programs (the masked mean
    # over the pool against jnp.mean of the slice), in an order the CPU's vector width decides: equal to float32
    # rounding of a mean of 160 terms of magnitude ~1 (~sqrt(160) x 6e-8 = 8e-7), not bit for bit. Seen:
    # -0.055724967 against -0.055725005 (3.8e-8) on an AMD EPYC with AVX-512; up to 1.5e-7 between either
    # program built for SSE4.2 and for AVX2 here. d = 3 above moves the mean by 0.145, far outside atol 2e-6.
    np.testing.assert_allclose(float(m0["target_mean"]), float(m_default["target_mean"]), rtol=0, atol=2e-6)
    np.testing.assert_allclose(float(m0["critic_loss"]), float(m_default["critic_loss"]), rtol=1e-5)


@pytest.mark.slow  # ~12 s; the smoke tier keeps the one-setting equality and the two-d-values test
def test_an_agent_bound_to_its_own_values_is_the_default_agent():
    from tqc_jax.agents.sac import SAC
    from tqc_jax.agents.tqc import TQC

    b = batch(np.random.default_rng(4))
    for cls, cfg in ((SAC, SACConfig(actor_hidden=(8,), critic_hidden=(8,), tau=0.05, gamma=0.9, critic_lr=1e-3)),
                     (TQC, AGENT)):
        agent = cls(cfg, 3, 2)
        state = agent.init(jax.random.PRNGKey(0))
        values = {k: jnp.asarray(v) for k, v in agent.hparam_values(cfg).items()}
        bound = jax.jit(lambda s, v: agent.with_hparams(v).update_many(s, jax.tree_util.tree_map(
            lambda *x: jnp.stack(x), b, b, b), jax.random.PRNGKey(5)))(state, values)
        default = jax.jit(lambda s: agent.update_many(s, jax.tree_util.tree_map(lambda *x: jnp.stack(x), b, b, b),
                                                      jax.random.PRNGKey(5)))(state)
        if cls is SAC:  # no mask: the same operations on the same values, in two programs (values or constants)
            assert_trees_close(bound, default, **ROUNDING)
        else:  # the masked quantile loss rounds differently from the sliced one
            for x, y in zip(leaves(bound), leaves(default)):
                np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="values for drop_per_critic are missing"):
        TQC(AGENT, 3, 2).with_hparams(SAC.hparam_values(SACConfig()))


# ----------------------------------------------------------------------------------- one program of G K runs
@pytest.mark.slow  # ~17 s; the smoke tier keeps the one-setting equality and the two-d-values test
def test_carries_concatenate_and_split_back():
    program = SeedTrainer(CFG, 2)
    a, b = program.init(), SeedTrainer(CFG, 3, base_seed=5).init()
    joined = concat_runs([a, b])
    assert joined.key.shape == (5, 2) and joined.vec_step.shape == ()
    back = split_runs(joined, [2, 3])
    for x, y in zip(leaves(a) + leaves(b), leaves(back[0]) + leaves(back[1])):
        assert np.array_equal(x, y)  # concatenate and slice move values: exact


def test_one_setting_as_values_is_the_cells_own_program_to_float_rounding():
    """SAC (no mask) with its learning rates, tau and gamma as values: the program of one setting x 2 seeds against
    the cell's own 2-seed program, the same batch of 2 runs. Not bit-identical on this CPU: XLA compiles a product
    with a runtime scalar into other fused code than one with a compile-time constant (observed here: 2e-9 in the
    parameters, 3e-8 in Adam's moments after 200 env steps; with every value bound as the Python constant instead,
    the two programs are bit-identical, checked by hand). A single update (test above) and one Adam or Polyak step
    are bit-identical."""
    sac = TrainConfig(env="toy_counting", algo="sac", loop=LOOP,
                      agent=SACConfig(actor_hidden=(8,), critic_hidden=(8,), critic_lr=1e-3, tau=0.05, gamma=0.9))
    carry, histories = HParamTrainer(Loop(sac), [sac.agent], 2).train()
    alone, hist = SeedTrainer(sac, 2).train()
    for x, y in zip(leaves(alone.agent), leaves(carry.agent)):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
    for a, b in zip(hist, histories):  # every chunk's metrics, evaluations included
        for m, n in zip(a, b):
            for k in ("critic_loss", "actor_loss", "alpha", "q_mean", "eval_return"):
                if k in m:
                    np.testing.assert_allclose(m[k], n[k], rtol=1e-5, atol=1e-6, err_msg=k)


@pytest.mark.slow  # G x K runs against each cell alone (~20 s); the one-setting equality stays in the smoke tier
def test_every_run_of_the_hparam_program_equals_its_cell_alone():
    """A d x critic_lr pair of cells, 2 seeds each, as one program of 4 runs, against each cell's own 2-seed
    program: the same keys, the same states to float rounding (see the module docstring)."""
    settings = [dataclasses.replace(AGENT, drop_per_critic=0), dataclasses.replace(AGENT, drop_per_critic=3,
                                                                                   critic_lr=1e-3, tau=0.05)]
    group = HParamTrainer(Loop(CFG), settings, 2)
    assert group.seeds == [0, 1, 0, 1] and group.num_runs == 4
    carry, histories = group.train()
    parts = split_runs(carry, [2, 2])
    for g, agent in enumerate(settings):
        alone, hist = SeedTrainer(CFG.replace(agent=agent), 2).train()
        for x, y in zip(leaves(alone.agent), leaves(parts[g].agent)):
            np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-5)
        for i in range(2):
            for a, b in zip(hist[i], histories[2 * g + i]):
                for k in ("critic_loss", "target_mean", "eval_return"):
                    if k in a:
                        np.testing.assert_allclose(a[k], b[k], rtol=1e-4, atol=1e-5, err_msg=k)
    # The settings train differently (a d of 3 keeps a lower target).
    assert histories[2][-1]["target_mean"] < histories[0][-1]["target_mean"]


@pytest.mark.slow
def test_the_grid_trains_value_cells_as_one_program_and_resumes(tmp_path):
    """--vmap-values: d in {0, 3} is one program; each cell is an ordinary run directory; the grid's budget stops
    both after the same chunk, and the next call resumes them together to the end."""
    from test_experiments import TestClock

    from tqc_jax.experiments.grid import GridConfig, run_grid, value_groups, cells

    g = GridConfig(env="toy_counting", algos=("tqc", "sac"), drop_per_critic=(0, 3), num_seeds=2, bias_episodes=2,
                   tail_tol=0.2, out_dir=tmp_path / "grid", max_minutes=1.0, vmap_values=True)
    todo = cells(g, CFG)
    assert [[c.label for c in grp] for grp in value_groups(g, todo)] == [
        ["sac"], ["tqc N=5 d=0 Nc=2", "tqc N=5 d=3 Nc=2"]]
    clock, lines = TestClock(), []

    def log(line):
        lines.append(line)
        if line.startswith("[tqc N=5 d=0 Nc=2] step 100 "):
            clock.now += 120.0

    first = run_grid(g, CFG, log=log, clock=clock)
    assert [c["label"] for c in first["cells"]] == ["sac"]
    assert any("one program: 2 hyperparameter settings x 2 seeds" in line for line in lines)
    assert any("stopped by the grid's time budget at env step 100" in line for line in lines)
    for d in (0, 3):
        cell = tmp_path / "grid" / "cells" / f"tqc_N=5_d={d}_Nc=2"
        assert (cell / "checkpoints" / "100").is_dir()
        assert json.loads((cell / "config.json").read_text())["train"]["agent"]["drop_per_critic"] == d
    lines = []
    res = run_grid(dataclasses.replace(g, max_minutes=None), CFG, log=lines.append)
    assert any("resuming from their checkpoints" in line for line in lines)
    assert [c["label"] for c in res["cells"]] == ["sac", "tqc N=5 d=0 Nc=2", "tqc N=5 d=3 Nc=2"]
    for c in res["cells"][1:]:
        assert c["seeds"] == [0, 1] and c["curve"]["steps"] == [100, 200] and c["bias"]["steps"] == [100, 200]
        d = c["agent"]["drop_per_critic"]
        run = tmp_path / "grid" / "cells" / f"tqc_N=5_d={d}_Nc=2"
        for s in (0, 1):
            policy = json.loads((run / f"seed_{s}" / "policy" / "config.json").read_text())
            assert policy["train_config"]["agent"]["drop_per_critic"] == d
            assert json.loads((run / f"seed_{s}" / "summary.json").read_text())["summary"]["env_steps"] == 200
    assert res["cells"][1]["train_curves"]["q_mean"] != res["cells"][2]["train_curves"]["q_mean"]  # d = 3: lower


@pytest.mark.slow
def test_the_mask_benchmark_runs(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).parent.parent
    out = subprocess.run([sys.executable, str(root / "benchmarks" / "bench_truncation_mask.py"), "--batches", "16",
                          "--updates", "2", "--repeats", "1", "--hidden", "8", "--out", str(tmp_path / "m.json")],
                         capture_output=True, text=True, timeout=900, cwd=root)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = json.loads((tmp_path / "m.json").read_text())["rows"]
    assert [r["variant"] for r in rows] == ["slice", "mask", "mask_vmap5"] and rows[0]["time_vs_slice"] == 1.0


def test_gamma_as_a_value_is_refused_with_nstep_returns():
    """The n-step buffer sums rewards with the config's gamma: a program whose settings vary gamma is refused."""
    from tqc_platform.errors import InputValueError

    cfg = dataclasses.replace(CFG, buffer=dataclasses.replace(CFG.buffer, n_step=3))
    settings = [cfg.agent, dataclasses.replace(cfg.agent, gamma=0.9)]
    with pytest.raises(InputValueError, match=r"gamma as a vmapped value \(0.5, 0.9\) with --buffer.n-step 3"):
        HParamTrainer(Loop(cfg), settings, 1)
    HParamTrainer(Loop(cfg), [cfg.agent, dataclasses.replace(cfg.agent, tau=0.01)], 1)  # other values: fine
