"""Replay ring buffer: exact contents at every step past capacity, sampling, episode bounds, memory plan."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tqc_jax.data import buffer as rb

ROWS, ENVS = 4, 3


def _transition(t, e_count=ENVS):
    # Value encodes (step, env): 10 * t + e. next_obs = value + 0.5 so obs and next_obs are distinguishable.
    v = 10.0 * t + jnp.arange(e_count, dtype=jnp.float32)
    return {
        "obs": v[:, None] * jnp.ones((1, 2)),
        "action": -v[:, None],
        "reward": v,
        "terminated": jnp.zeros(e_count),
        "truncated": jnp.zeros(e_count),
        "next_obs": (v + 0.5)[:, None] * jnp.ones((1, 2)),
    }


@pytest.fixture(scope="module")
def ops():
    p = rb.plan(ROWS * ENVS, ENVS, jnp.zeros(2), 1)
    add = jax.jit(rb.add)
    return p, add


def test_plan_counts_bytes_before_allocating():
    p = rb.plan(1000, 8, {"observation": jnp.zeros(25), "achieved_goal": jnp.zeros(3), "desired_goal": jnp.zeros(3)}, 4)
    # obs and next_obs: 2 * 31 floats, action 4, reward/terminated/truncated 3 -> 69 floats = 276 B, + 12 B bookkeeping
    assert p.rows == 125 and p.capacity == 1000
    assert p.bytes_per_transition == 69 * 4 + 12
    assert p.total_bytes == 1000 * (69 * 4 + 12)


def test_too_large_buffer_raises_before_allocation():
    p = rb.plan(10**13, 1, jnp.zeros(100), 10)
    with pytest.raises(rb.BufferTooLargeError, match=r"buffer.capacity=10,000,000,000,000 needs"):
        rb.check_fits(p, 0.5)


def test_largest_capacity_is_what_check_fits_accepts(monkeypatch):
    # 1 MiB free, half of it usable = 524,288 B; a transition of jnp.zeros(2) obs with 1-dim action:
    # obs + next_obs 4 floats, action 1, reward/terminated/truncated 3 -> 8 floats = 32 B, + 12 B bookkeeping = 44 B.
    # 524,288 // 44 = 11,915 transitions, rounded down to whole steps of 8 envs -> 11,912.
    monkeypatch.setattr(rb, "free_device_memory", lambda device=None: (1 << 20, "test"))
    p = rb.plan(8, 8, jnp.zeros(2), 1)
    assert p.bytes_per_transition == 44
    cap, where = rb.largest_capacity(p, 0.5)
    assert (cap, where) == (11_912, "test")
    rb.check_fits(rb.plan(cap, 8, jnp.zeros(2), 1), 0.5)  # fits exactly
    with pytest.raises(rb.BufferTooLargeError, match="use --buffer.capacity 11,912 or less"):
        rb.check_fits(rb.plan(cap + 8, 8, jnp.zeros(2), 1), 0.5)


def test_capacity_below_num_envs_is_an_error():
    with pytest.raises(rb.BufferTooLargeError, match="smaller than num_envs=8"):
        rb.plan(4, 8, jnp.zeros(2), 1)


def test_filled_past_capacity_exact_contents_every_step(ops):
    p, add = ops
    state = rb.init(p, jnp.zeros(2), 1)
    for t in range(11):  # almost three laps of a 4-row ring
        state = add(state, _transition(t), jnp.zeros(ENVS))
        assert int(state.insert_count) == t + 1
        assert int(rb.size(state)) == min(t + 1, ROWS)
        for row in range(ROWS):
            # The step stored in a row is the newest t' <= t with t' % ROWS == row (if any was written).
            written = [s for s in range(t + 1) if s % ROWS == row]
            if not written:
                np.testing.assert_array_equal(state.data["reward"][row], 0.0)
                continue
            s = written[-1]
            v = 10.0 * s + np.arange(ENVS)
            np.testing.assert_array_equal(state.data["reward"][row], v)
            np.testing.assert_array_equal(state.data["obs"][row], np.repeat(v[:, None], 2, 1))
            np.testing.assert_array_equal(state.data["next_obs"][row], np.repeat(v[:, None] + 0.5, 2, 1))
            np.testing.assert_array_equal(state.data["action"][row, :, 0], -v)


def test_sampling_is_uniform_over_valid_entries_only(ops):
    p, add = ops
    state = rb.init(p, jnp.zeros(2), 1)
    for t in range(6):  # steps 2..5 alive after wrap
        state = add(state, _transition(t), jnp.zeros(ENVS))
    data, t, e = jax.jit(rb.sample, static_argnums=2)(state, jax.random.PRNGKey(0), 24000)
    t, e = np.asarray(t), np.asarray(e)
    assert t.min() == 2 and t.max() == 5
    np.testing.assert_array_equal(np.asarray(data["reward"]), 10.0 * t + e)
    counts = np.zeros((4, ENVS))
    np.add.at(counts, (t - 2, e), 1)
    # 12 entries, 2000 expected each; binomial std ~ 43
    assert np.abs(counts - 2000).max() < 250


def _episode_model(done_seq):
    """Brute force: per env, list of (start, end) absolute steps of every episode (end None if open)."""
    eps = []
    for e in range(done_seq.shape[1]):
        cur, lst = 0, []
        for t in range(done_seq.shape[0]):
            if done_seq[t, e]:
                lst.append((cur, t))
                cur = t + 1
        lst.append((cur, None))
        eps.append(lst)
    return eps


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_episode_bounds_match_brute_force_through_many_wraps(seed):
    rows, envs, steps = 5, 4, 40
    rng = np.random.default_rng(seed)
    # Mixed episode lengths 1..7 (terminations and truncations look the same to the buffer).
    done_seq = rng.random((steps, envs)) < 0.3
    p = rb.plan(rows * envs, envs, jnp.zeros(2), 1)
    state = rb.init(p, jnp.zeros(2), 1)
    add = jax.jit(rb.add)
    bounds = jax.jit(rb.episode_bounds)
    model = _episode_model(done_seq)
    for step in range(steps):
        state = add(state, _transition(step, envs), jnp.asarray(done_seq[step], jnp.float32))
        oldest = max(0, step + 1 - rows)
        ts, es = np.meshgrid(np.arange(oldest, step + 1), np.arange(envs), indexing="ij")
        ts, es = ts.ravel(), es.ravel()
        start, end = (np.asarray(x) for x in bounds(state, jnp.asarray(ts), jnp.asarray(es)))
        for i, (t, e) in enumerate(zip(ts, es)):
            s, en = next((s, en) for s, en in model[e] if s <= t and (en is None or t <= en))
            assert start[i] == max(s, oldest), (step, t, e)
            assert end[i] == (step if en is None or en > step else en), (step, t, e)


def test_finished_episode_sampling_by_hand(ops):
    # ROWS = 4, ENVS = 3, six vector steps (absolute 0..5; 2..5 stored after the wrap). Episode ends (done):
    #   env 0 at steps 1 and 4 -> open episode starts at 5: finished stored entries 2, 3, 4   (3 entries)
    #   env 1 never            -> open episode starts at 0 (< oldest 2): none                  (0 entries)
    #   env 2 at step 3        -> open episode starts at 4: finished stored entries 2, 3       (2 entries)
    # So the 5 entries (2,0) (3,0) (4,0) (2,2) (3,2) are drawn uniformly: 1/5 each, never env 1 or steps >= 5.
    p, add = ops
    state = rb.init(p, jnp.zeros(2), 1)
    done = {1: [1, 0, 0], 3: [0, 0, 1], 4: [1, 0, 0]}
    for t in range(6):
        state = add(state, _transition(t), jnp.asarray(done.get(t, [0, 0, 0]), jnp.float32))
    np.testing.assert_array_equal(np.asarray(rb.finished_counts(state)), [3, 0, 2])
    t, e = (np.asarray(x) for x in jax.jit(rb.sample_finished_indices, static_argnums=2)(state, jax.random.PRNGKey(1), 20000))
    pairs = {(int(a), int(b)) for a, b in zip(t, e)}
    assert pairs == {(2, 0), (3, 0), (4, 0), (2, 2), (3, 2)}
    for pair in pairs:  # 4000 expected each; binomial std ~ 57
        assert abs(np.sum((t == pair[0]) & (e == pair[1])) - 4000) < 300
    # Before any episode has finished, the rule falls back to all stored entries.
    fresh = add(rb.init(p, jnp.zeros(2), 1), _transition(0), jnp.zeros(ENVS))
    t0, e0 = rb.sample_finished_indices(fresh, jax.random.PRNGKey(2), 64)
    assert set(np.asarray(t0).tolist()) == {0} and set(np.asarray(e0).tolist()) <= {0, 1, 2}


def test_end_open_episodes_by_hand(ops):
    # ROWS = 4, ENVS = 3, five vector steps (absolute 0..4; 1..4 stored after the wrap). Episode ends (done):
    #   env 0 at step 1          -> open episode 1 of steps 2..4: ended at 4; episode 2 starts at 5
    #   env 1 never              -> open episode 0 of steps 0..4 (1..4 stored): ended at 4
    #   env 2 at step 4 (newest) -> its open episode 1 has no entry yet: left as it is
    p, add = ops
    state = rb.init(p, jnp.zeros(2), 1)
    done = {1: [1, 0, 0], 4: [0, 0, 1]}
    for t in range(5):
        state = add(state, _transition(t), jnp.asarray(done.get(t, [0, 0, 0]), jnp.float32))
    ended = jax.jit(rb.end_open_episodes)(state)
    np.testing.assert_array_equal(np.asarray(ended.current_episode), [2, 1, 1])
    np.testing.assert_array_equal(np.asarray(ended.current_start), [5, 5, 5])
    t = jnp.array([2, 3, 4, 2, 4, 4])
    e = jnp.array([0, 0, 0, 1, 1, 2])
    start, end = rb.episode_bounds(ended, t, e)
    np.testing.assert_array_equal(np.asarray(start), [2, 2, 2, 1, 1, 1])  # envs 1, 2: begun at 0 < oldest 1
    np.testing.assert_array_equal(np.asarray(end), [4, 4, 4, 4, 4, 4])
    # Before: the same bounds (the newest step ends an open episode), but the open episodes grow with the next
    # insert (step 5, which overwrites step 1); after: the next insert starts new episodes, the old ones end at 4.
    later = add(ended, _transition(5), jnp.zeros(ENVS))
    _, end_later = rb.episode_bounds(later, t, e)
    np.testing.assert_array_equal(np.asarray(end_later), [4, 4, 4, 4, 4, 4])
    _, end_open = rb.episode_bounds(add(state, _transition(5), jnp.zeros(ENVS)), t, e)
    np.testing.assert_array_equal(np.asarray(end_open), [5, 5, 5, 5, 5, 4])
    assert np.asarray(rb.episode_bounds(later, jnp.array([5, 5, 5]), jnp.arange(3))[0]).tolist() == [5, 5, 5]
    # The stored entries themselves are untouched.
    jax.tree_util.tree_map(np.testing.assert_array_equal, ended.data, state.data)
    np.testing.assert_array_equal(np.asarray(rb.finished_counts(ended)), [4, 4, 4])
