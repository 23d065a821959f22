"""TQC losses against values worked out by hand, and truncation against a NumPy reference."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tqc_jax.core import losses


def test_quantile_midpoints():
    np.testing.assert_allclose(losses.quantile_midpoints(4), [0.125, 0.375, 0.625, 0.875])


def test_quantile_huber_one_critic_by_hand():
    # N = 2 atoms, tau = (0.25, 0.75); pred = (0, 1); targets (0.5, 3).
    # delta = target - pred:  j=0: (0.5, 3)   j=1: (-0.5, 2)
    # huber (kappa 1):        j=0: (0.125, 2.5)   j=1: (0.125, 1.5)
    # |tau - 1{delta<0}|:     j=0: (0.25, 0.25)   j=1: (|0.75-1|=0.25, 0.75)
    # products: 0.03125, 0.625, 0.03125, 1.125 -> sum 1.8125, mean over 4 pairs = 0.453125
    pred = jnp.array([[[0.0, 1.0]]])
    target = jnp.array([[0.5, 3.0]])
    assert float(losses.quantile_huber_loss(pred, target)) == pytest.approx(0.453125, abs=1e-7)
    # kappa = 2: huber(3) = 2*(3-1) = 4, huber(2) = 2^2/2 = 2 (inside the threshold), others unchanged
    # products: 0.03125, 1.0, 0.03125, 1.5 -> sum 2.5625 / 4 = 0.640625
    assert float(losses.quantile_huber_loss(pred, target, kappa=2.0)) == pytest.approx(0.640625, abs=1e-7)


def test_quantile_huber_mean_over_batch_and_critics_by_hand():
    # B = 2, C = 2, N = 1 (tau = 0.5), M = 1 target per row.
    # row 0: target 2, critics predict 0 and 4 -> delta 2 and -2 -> huber 1.5 each, weight 0.5 -> 0.75, 0.75
    # row 1: target 0, critics predict 0 and 0.5 -> delta 0 and -0.5 -> huber 0 and 0.125, weight 0.5 -> 0, 0.0625
    # mean over the 4 (batch, critic, quantile, target) terms = (0.75 + 0.75 + 0 + 0.0625) / 4 = 0.390625
    pred = jnp.array([[[0.0], [4.0]], [[0.0], [0.5]]])
    target = jnp.array([[2.0], [0.0]])
    assert float(losses.quantile_huber_loss(pred, target)) == pytest.approx(0.390625, abs=1e-7)


def test_quantile_huber_no_gradient_into_target():
    pred = jnp.array([[[0.0, 1.0]]])
    g = jax.grad(lambda t: losses.quantile_huber_loss(pred, t))(jnp.array([[0.5, 3.0]]))
    np.testing.assert_array_equal(g, 0.0)


def test_quantile_huber_gradient_by_hand():
    # d/dpred_j of mean(w * huber(target - pred)) = -(1/4) * sum_m w_jm * huber'(delta_jm)
    # huber'(d) = d inside |d|<=1, sign(d) outside.  j=0: deltas (0.5, 3): -(0.25*0.5 + 0.25*1)/4 = -0.09375
    # j=1: deltas (-0.5, 2): -(0.25*(-0.5) + 0.75*1)/4 = -0.15625
    pred = jnp.array([[[0.0, 1.0]]])
    g = jax.grad(lambda p: losses.quantile_huber_loss(p, jnp.array([[0.5, 3.0]])))(pred)
    np.testing.assert_allclose(g, [[[-0.09375, -0.15625]]], atol=1e-7)


def test_quantile_huber_rejects_bad_shapes():
    with pytest.raises(ValueError, match="pred"):
        losses.quantile_huber_loss(jnp.zeros((2, 3)), jnp.zeros((2, 4)))


@pytest.mark.parametrize("b,c,n,d", [(5, 3, 25, 2), (4, 2, 7, 0), (3, 5, 10, 5), (1, 1, 3, 2)])
def test_truncated_target_atoms_against_numpy(b, c, n, d):
    rng = np.random.default_rng(b * 100 + c * 10 + n + d)
    atoms = rng.normal(size=(b, c, n)).astype(np.float32)
    ref = np.sort(atoms.reshape(b, c * n), axis=1)[:, : c * n - d * c]
    out = losses.truncated_target_atoms(jnp.asarray(atoms), d)
    assert out.shape == (b, c * (n - d))
    np.testing.assert_array_equal(np.asarray(out), ref)


def test_truncated_target_atoms_by_hand():
    # 2 critics x 3 atoms, d = 1: pool {5, 1, 3, 2, 6, 4} -> sorted 1..6 -> drop the largest 2 -> (1, 2, 3, 4)
    atoms = jnp.array([[[5.0, 1.0, 3.0], [2.0, 6.0, 4.0]]])
    np.testing.assert_array_equal(losses.truncated_target_atoms(atoms, 1), [[1.0, 2.0, 3.0, 4.0]])


def test_top_k_truncation_equals_sort_by_hand():
    # 2 critics x 4 atoms, d = 1 (drop the largest 2 of 8). Row 0 has a tie at the cut (two 3s, one kept, one
    # dropped) and negative atoms; row 1 has -0.0 and 0.0 and a tie among the dropped.
    # row 0 pool {3, -1, 3, 0.5, 2, -2, 7, 1}: kept (ascending) -2, -1, 0.5, 1, 2, 3 (dropped 3 and 7)
    # row 1 pool {0, -0.0, 5, 5, 0.25, -4, 2, 2}: kept -4, -0.0/0, 0/-0.0, 0.25, 2, 2 (dropped 5, 5)
    atoms = jnp.array([[[3.0, -1.0, 3.0, 0.5], [2.0, -2.0, 7.0, 1.0]],
                       [[0.0, -0.0, 5.0, 5.0], [0.25, -4.0, 2.0, 2.0]]])
    by_sort = losses.truncated_target_atoms(atoms, 1, "sort")
    by_top_k = losses.truncated_target_atoms(atoms, 1, "top_k")
    np.testing.assert_array_equal(by_sort[0], [-2.0, -1.0, 0.5, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(by_top_k[0], [-2.0, -1.0, 0.5, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(by_top_k[1], [-4.0, 0.0, 0.0, 0.25, 2.0, 2.0])  # -0.0 == 0.0
    # The loss is a mean over every (pred, target) pair: the same to float tolerance (here exactly) for any
    # order of the kept atoms, so also for a shuffled one.
    pred = jnp.array([[[0.0, 1.0, 2.0, 3.0], [-1.0, 0.5, 1.5, 4.0]], [[0.0, 0.0, 1.0, 1.0], [-3.0, -1.0, 1.0, 3.0]]])
    ref = losses.quantile_huber_loss(pred, by_sort)
    np.testing.assert_allclose(losses.quantile_huber_loss(pred, by_top_k), ref, rtol=1e-6)
    np.testing.assert_allclose(losses.quantile_huber_loss(pred, by_top_k[:, ::-1]), ref, rtol=1e-6)
    # and the actor's truncated Q
    np.testing.assert_allclose(losses.actor_loss(0.1, jnp.zeros(2), atoms, 1, "top_k"),
                               losses.actor_loss(0.1, jnp.zeros(2), atoms, 1, "sort"), rtol=1e-6)


@pytest.mark.parametrize("b,c,n,d", [(64, 2, 25, 2), (7, 3, 25, 5), (3, 5, 10, 0)])
def test_top_k_truncation_equals_sort_random(b, c, n, d):
    atoms = jnp.asarray(np.random.default_rng(b + n + d).normal(size=(b, c, n)).astype(np.float32))
    np.testing.assert_array_equal(losses.truncated_target_atoms(atoms, d, "top_k"),
                                  losses.truncated_target_atoms(atoms, d, "sort"))


def test_truncation_rejects_unknown_method():
    with pytest.raises(ValueError, match="truncation method must be one of sort, top_k, got 'heap'"):
        losses.truncated_target_atoms(jnp.zeros((1, 2, 3)), 1, "heap")


def test_truncated_target_atoms_rejects_d_not_below_n():
    with pytest.raises(ValueError, match="drop_per_critic"):
        losses.truncated_target_atoms(jnp.zeros((1, 2, 3)), 3)


def test_critic_target_by_hand():
    # y = r + gamma (1 - terminated) (z - alpha log pi'), gamma 0.9, alpha 0.2, log pi' 0.5 -> alpha log pi' = 0.1
    # row 0 (not terminated): 1 + 0.9 * ((1, 2) - 0.1) = (1.81, 2.71)
    # row 1 (terminated): just the reward (2, 2)
    y = losses.critic_target(
        reward=jnp.array([1.0, 2.0]),
        terminated=jnp.array([0.0, 1.0]),
        kept_atoms=jnp.array([[1.0, 2.0], [3.0, 4.0]]),
        next_log_prob=jnp.array([0.5, 0.5]),
        alpha=jnp.asarray(0.2),
        gamma=0.9,
    )
    np.testing.assert_allclose(y, [[1.81, 2.71], [2.0, 2.0]], rtol=1e-6)


def test_critic_target_with_a_discount_per_sample_by_hand():
    # n-step returns: each row bootstraps with its own gamma**k instead of one gamma, alpha log pi' = 0.1
    # row 0, discount 0.5 (k = 1 at gamma 0.5): 1 + 0.5 * ((1, 2) - 0.1) = (1.45, 1.95)
    # row 1, discount 0.125 (k = 3): 2 + 0.125 * ((3, 4) - 0.1) = (2.3625, 2.4875)
    # row 2, terminated: the reward (3, 3), whatever its discount
    y = losses.critic_target(
        reward=jnp.array([1.0, 2.0, 3.0]),
        terminated=jnp.array([0.0, 0.0, 1.0]),
        kept_atoms=jnp.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]),
        next_log_prob=jnp.array([0.5, 0.5, 0.5]),
        alpha=jnp.asarray(0.2),
        gamma=jnp.array([0.5, 0.125, 0.25]),
    )
    np.testing.assert_allclose(y, [[1.45, 1.95], [2.3625, 2.4875], [3.0, 3.0]], rtol=1e-6)
    # the baselines' clipped double-Q target: min over critics (3, 2) -> 1 + 0.5 * 3 = 2.5, 2 + 0.25 * 2 = 2.5
    y = losses.min_q_target(jnp.array([1.0, 2.0]), jnp.array([0.0, 0.0]), jnp.array([[3.0, 5.0], [4.0, 2.0]]),
                            None, 0.0, jnp.array([0.5, 0.25]))
    np.testing.assert_allclose(y, [2.5, 2.5], rtol=1e-6)


def test_actor_loss_by_hand():
    # alpha 0.5, log pi = (-1, 1); one critic with atoms (1, 3) and (2, 4) -> Q = (2, 3)
    # loss = mean(0.5 * -1 - 2, 0.5 * 1 - 3) = mean(-2.5, -2.5) = -2.5
    atoms = jnp.array([[[1.0, 3.0]], [[2.0, 4.0]]])
    log_prob = jnp.array([-1.0, 1.0])
    assert float(losses.actor_loss(jnp.asarray(0.5), log_prob, atoms)) == pytest.approx(-2.5)
    # Variant: drop the top atom per critic -> Q = (1, 2) -> mean(-0.5 - 1, 0.5 - 2) = -1.5
    assert float(losses.actor_loss(jnp.asarray(0.5), log_prob, atoms, drop_per_critic=1)) == pytest.approx(-1.5)


def test_cvar_by_hand():
    # Row 0: 2 critics x 3 atoms (5, 1, 3) and (2, 6, 4): pooled and sorted 1, 2, 3, 4, 5, 6 (C*N = 6).
    # Row 1: (-3, 0, 9) and (3, -6, 6): pooled and sorted -6, -3, 0, 3, 6, 9.
    #   alpha 1    -> k = 6: plain means 21/6 = 3.5 and 9/6 = 1.5
    #   alpha 0.5  -> k = round(3.0) = 3: (1+2+3)/3 = 2 and (-6-3+0)/3 = -3
    #   alpha 0.4  -> k = round(2.4) = 2: (1+2)/2 = 1.5 and (-6-3)/2 = -4.5
    #   alpha 0.25 -> k = round(1.5) = 2 (Python rounds halves to even): 1.5 and -4.5
    #   alpha 0.1  -> k = max(1, round(0.6)) = 1: the smallest atom, 1 and -6
    #   alpha 0.01 -> k = max(1, round(0.06)) = max(1, 0) = 1: again 1 and -6
    atoms = jnp.array([[[5.0, 1.0, 3.0], [2.0, 6.0, 4.0]], [[-3.0, 0.0, 9.0], [3.0, -6.0, 6.0]]])
    for a, want in ((1.0, [3.5, 1.5]), (1, [3.5, 1.5]), (0.5, [2.0, -3.0]), (0.4, [1.5, -4.5]),
                    (0.25, [1.5, -4.5]), (0.1, [1.0, -6.0]), (0.01, [1.0, -6.0])):
        np.testing.assert_allclose(losses.cvar(atoms, a), want, rtol=1e-6, err_msg=f"alpha={a}")
    # alpha = 1 is the plain mean of all atoms (up to summation order).
    np.testing.assert_allclose(losses.cvar(atoms, 1.0), jnp.mean(atoms, axis=(1, 2)), rtol=1e-6)


def test_cvar_gradient_by_hand():
    # alpha 0.5 on row 0 above: cvar = (1 + 2 + 3) / 3, so d/d atom = 1/3 for the atoms 1, 2, 3
    # (critic 0's atom 1 and 3 at positions 1 and 2, critic 1's atom 2 at position 0) and 0 for 4, 5, 6.
    atoms = jnp.array([[[5.0, 1.0, 3.0], [2.0, 6.0, 4.0]]])
    g = jax.grad(lambda x: losses.cvar(x, 0.5)[0])(atoms)
    np.testing.assert_allclose(g, [[[0.0, 1 / 3, 1 / 3], [1 / 3, 0.0, 0.0]]], rtol=1e-6)


@pytest.mark.parametrize("bad", [0.0, 0, -0.25, 1.5, float("nan"), float("inf"), True, "0.5", None])
def test_cvar_rejects_alpha_outside_0_1(bad):
    with pytest.raises(ValueError, match=f"cvar alpha must be a number in \\(0, 1\\], got {re.escape(repr(bad))}"):
        losses.cvar(jnp.zeros((1, 2, 3)), bad)


def test_actor_loss_with_risk_alpha_by_hand():
    # Same atoms as test_actor_loss_by_hand (B = 2, one critic with atoms (1, 3) and (2, 4)), alpha 0.5,
    # log pi = (-1, 1). risk_alpha 0.5 -> k = round(0.5 * 2) = 1: Q = the smallest atom = (1, 2)
    # loss = mean(0.5 * -1 - 1, 0.5 * 1 - 2) = mean(-1.5, -1.5) = -1.5 (the mean-actor gives -2.5).
    atoms = jnp.array([[[1.0, 3.0]], [[2.0, 4.0]]])
    log_prob = jnp.array([-1.0, 1.0])
    assert float(losses.actor_loss(jnp.asarray(0.5), log_prob, atoms, risk_alpha=0.5)) == pytest.approx(-1.5)
    assert float(losses.actor_loss(jnp.asarray(0.5), log_prob, atoms, risk_alpha=1.0)) == pytest.approx(-2.5)
    with pytest.raises(ValueError, match="risk_alpha=0.5 < 1 does not combine with drop_per_critic=1"):
        losses.actor_loss(jnp.asarray(0.5), log_prob, atoms, drop_per_critic=1, risk_alpha=0.5)


def test_temperature_loss_by_hand():
    # -log(alpha) * mean(log pi + H_target) with alpha = 2, log pi = (0, 1) (mean 0.5), H_target = -1:
    # -(0.693147) * (0.5 - 1) = 0.3465736. Gradient wrt log alpha = -(0.5 - 1) = 0.5 > 0: the entropy (-0.5)
    # is above the target (-1), so gradient descent lowers alpha.
    la = jnp.log(2.0)
    lp = jnp.array([0.0, 1.0])
    assert float(losses.temperature_loss(la, lp, -1.0)) == pytest.approx(0.3465736, rel=1e-6)
    assert float(jax.grad(losses.temperature_loss)(la, lp, -1.0)) == pytest.approx(0.5)
