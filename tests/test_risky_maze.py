"""RiskyPointMaze (envs/risky_maze.py): every rule of its module docstring, one test each."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from envs.point_maze.physics import DAMPING, GEAR, MASS, TIMESTEP
from envs.risky_maze import OVERRIDES, crosses_entrance, in_top_corridor, in_windy_zone, make_risky_maze, route

ENV = envs.make("RiskyPointMaze")


def free_motion(x, v, a, substeps=5):
    """Reference: the PointMaze ball away from walls, `substeps` MuJoCo Euler steps with implicit damping,
    qacc = (GEAR a - DAMPING v) / MASS, v += h m/(m + h B) qacc, x += h v (no velocity clip reached here)."""
    for _ in range(substeps):
        qacc = (GEAR * a - DAMPING * v) / MASS
        v = v + TIMESTEP * MASS / (MASS + TIMESTEP * DAMPING) * qacc
        x = x + TIMESTEP * v
    return x, v


def test_registered_with_overrides_and_clear_errors():
    assert "RiskyPointMaze" in envs.list_envs()
    assert envs.override_names("RiskyPointMaze") == sorted(OVERRIDES)
    assert ENV.action_size == 2 and ENV.observation_size == 4 and ENV.episode_length == 100
    assert not ENV.is_goal_env
    with pytest.raises(ValueError, match=r"invalid gust_prob 1.5; valid values: a number in \[0.0, 1.0\]"):
        envs.make("RiskyPointMaze", gust_prob=1.5)
    with pytest.raises(ValueError, match="has no override .wind.; valid overrides: episode_length, frame_skip"):
        envs.make("RiskyPointMaze", wind=1)
    with pytest.raises(ValueError, match="invalid frame_skip 0"):
        envs.make("RiskyPointMaze", frame_skip=0)


def test_reset_at_start_or_anywhere_at_rest_with_all_info_keys():
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    at_s = jax.vmap(make_risky_maze(random_start_prob=0.0).reset)(keys)
    xy = np.asarray(at_s.obs[:, :2])
    assert np.all(np.abs(xy - np.array([-2.0, -1.0])) <= 0.1) and xy.std(0).min() > 0.04
    np.testing.assert_array_equal(at_s.obs[:, 2:], 0.0)
    # random_start_prob 1: a uniformly drawn free cell other than the goal's (11 cells), +- 0.25 per axis.
    xy = np.asarray(jax.vmap(make_risky_maze(random_start_prob=1.0).reset)(keys).obs[:, :2])
    centres = np.round(xy)
    assert np.all(np.abs(xy - centres) <= 0.25)
    cells, counts = np.unique(centres, axis=0, return_counts=True)
    assert len(cells) == 11 and not any((c == [2.0, -1.0]).all() for c in cells)
    assert not any(((c[1] == 0.0) & (abs(c[0]) <= 1.0)) for c in cells)  # never in the central wall block
    assert counts.min() > 4000 / 11 * 0.75 and counts.max() < 4000 / 11 * 1.25
    # The default 0.5: half the resets at S (+ the few random ones that land within 0.1 of it).
    xy = np.asarray(jax.vmap(ENV.reset)(keys).obs[:, :2])
    near_s = np.mean(np.all(np.abs(xy - np.array([-2.0, -1.0])) <= 0.1, axis=1))
    assert abs(near_s - (0.5 + 0.5 / 11 * 0.16)) < 0.04
    one = ENV.reset(jax.random.PRNGKey(1))
    after = ENV.step(one, jnp.zeros(2))
    assert set(one.info) == set(after.info) == {"is_success", "gust", "visited_windy", "visited_top"}
    assert jax.tree_util.tree_structure(one) == jax.tree_util.tree_structure(after)


def test_reward_is_progress_minus_time_cost():
    # Ball at rest at (0, -1) (inside the windy zone; gusts off), action (+1, 0) for one env step of 5 physics
    # steps: free motion, so x' from the reference above and y unchanged. Goal (2, -1): the distance falls from
    # 2 to 2 - (x' - 0), so the reward is the progress x' minus the time cost 0.25.
    env = make_risky_maze(gust_prob=0.0)
    x1, v1 = free_motion(0.0, 0.0, 1.0)
    s = env.step(env.init_state(jnp.array([0.0, -1.0])), jnp.array([1.0, 0.0]))
    # float32 env vs the float64 reference over 5 Euler steps of free motion (no contact, nothing chaotic):
    # worst |err| / (atol + rtol |ref|) 2.2e-3, reward error 5.7e-8, native and with --xla_cpu_max_isa=SSE4_2.
    np.testing.assert_allclose(s.obs, [x1, -1.0, v1, 0.0], rtol=1e-5, atol=1e-6)
    assert float(s.reward) == pytest.approx(x1 - 0.25, abs=1e-5)
    assert float(s.terminated) == 0.0 and float(s.info["is_success"]) == 0.0 and float(s.truncated) == 0.0
    # At rest outside the windy zone with no action: no progress, just the time cost.
    s = ENV.step(ENV.init_state(jnp.array([-2.0, -1.0])), jnp.zeros(2))
    assert float(s.reward) == pytest.approx(-0.25, abs=1e-6) and float(s.terminated) == 0.0


def test_success_terminates_with_the_goal_bonus():
    # At rest 0.4 from the goal (within 0.45), no action: progress 0, reward -0.25 + 5 = 4.75; terminated.
    s = ENV.step(ENV.init_state(jnp.array([1.6, -1.0])), jnp.zeros(2))
    assert float(s.info["is_success"]) == 1.0 and float(s.terminated) == 1.0
    assert float(s.reward) == pytest.approx(4.75, abs=1e-5)
    assert float(s.info["gust"]) == 0.0 and float(s.truncated) == 0.0
    # 0.48 from the goal (and outside the windy zone): no success.
    s = ENV.step(ENV.init_state(jnp.array([1.52, -1.0])), jnp.zeros(2))
    assert float(s.info["is_success"]) == 0.0 and float(s.terminated) == 0.0


def test_gust_terminates_with_the_penalty_only_when_crossing_the_gap():
    # gust_prob 1: every crossing of the entrance x = -1.5 in the bottom corridor is hit. From rest at
    # (-1.52, -1), action (+1, 0): free motion moves the ball by dx = x1 + 1.52 > 0.02 (to x1 > -1.5), so the
    # step crosses the entrance. Reward = progress dx - 0.25 - 10.
    env = make_risky_maze(gust_prob=1.0)
    x1, _ = free_motion(-1.52, 0.0, 1.0)
    assert x1 > -1.5
    s = env.step(env.init_state(jnp.array([-1.52, -1.0])), jnp.array([1.0, 0.0]))
    assert float(s.info["gust"]) == 1.0 and float(s.terminated) == 1.0 and float(s.info["is_success"]) == 0.0
    assert float(s.reward) == pytest.approx((x1 + 1.52) - 0.25 - 10.0, abs=1e-5)
    # Back across (from x >= -1.5 to x < -1.5): also a crossing.
    s = env.step(env.init_state(jnp.array([-1.48, -1.0])), jnp.array([-1.0, 0.0]))
    assert float(s.info["gust"]) == 1.0
    # No crossing, no gust, even at probability 1: at rest on the line, moving inside the zone or before it,
    # and crossing x = -1.5 in the top corridor.
    for xy, a in (([-1.5, -1.0], [0.0, 0.0]), ([-1.0, -1.0], [1.0, 0.0]), ([0.5, -1.0], [1.0, 0.0]),
                  ([-1.52, 1.0], [1.0, 0.0]), ([-2.0, -1.0], [1.0, 0.0])):
        s = env.step(env.init_state(jnp.array(xy)), jnp.array(a))
        assert float(s.info["gust"]) == 0.0 and float(s.terminated) == 0.0, xy
    np.testing.assert_array_equal(
        crosses_entrance(jnp.array([[-1.6, -1.0], [-1.4, -1.0], [-1.6, 1.0], [-1.5, -1.0], [-1.6, -1.0]]),
                         jnp.array([[-1.5, -1.0], [-1.6, -1.0], [-1.4, 1.0], [-1.3, -1.0], [-1.51, -1.0]])),
        [1.0, 1.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(in_windy_zone(jnp.array([[-1.5, -1.0], [1.5, -0.6], [1.51, -1.0], [0.0, -0.5]])),
                                  [1.0, 1.0, 0.0, 0.0])


def test_gust_probability_per_crossing():
    # 200,000 independent crossings (different carried keys), default gust_prob 0.15: the hit fraction is
    # binomial, std sqrt(0.15 * 0.85 / 2e5) = 8.0e-4; allow 5 std.
    n = 200_000
    keys = jax.random.split(jax.random.PRNGKey(3), n)
    start = jax.vmap(lambda k: ENV.init_state(jnp.array([-1.52, -1.0]), key=k))(keys)
    step = jax.jit(jax.vmap(ENV.step))
    right = jnp.tile(jnp.array([1.0, 0.0]), (n, 1))
    first = step(start, right)
    g1 = np.asarray(first.info["gust"])
    assert abs(g1.mean() - 0.15) < 5 * math.sqrt(0.15 * 0.85 / n), g1.mean()
    np.testing.assert_array_equal(first.terminated, g1)
    # The state carries its key forward (split every step): a second crossing with the carried key is an
    # independent draw, P(gust | no gust the first time) = 0.15 again.
    assert not np.array_equal(np.asarray(first.data.key), np.asarray(start.data.key))
    again = first.replace(data=first.data.replace(qpos=start.data.qpos, qvel=start.data.qvel))
    g2 = np.asarray(step(again, right).info["gust"])[g1 == 0]
    assert abs(g2.mean() - 0.15) < 5 * math.sqrt(0.15 * 0.85 / g2.size), g2.mean()
    # Steps that cross nothing never draw a gust.
    still = step(start, jnp.zeros((n, 2)))
    assert float(jnp.sum(still.info["gust"])) == 0.0


def test_truncation_and_termination_are_kept_apart():
    env = envs.TimeLimit(ENV)
    # Standing still at the start: nothing terminates; the time limit truncates at step 100.
    s = env.reset(jax.random.PRNGKey(0))

    def still(state, _):
        nxt = env.step(state, jnp.zeros(2))
        return nxt, (nxt.terminated, nxt.truncated)

    _, (term, trunc) = jax.jit(lambda s: jax.lax.scan(still, s, None, length=100))(s)
    np.testing.assert_array_equal(term, 0.0)
    np.testing.assert_array_equal(np.nonzero(np.asarray(trunc))[0], [99])
    # A gust (gust_prob 1) at step 1 terminates without truncation; a success too.
    for inner, xy in ((make_risky_maze(gust_prob=1.0), [-1.52, -1.0]), (ENV, [1.6, -1.0])):
        lim = envs.TimeLimit(inner)
        s0 = lim.reset(jax.random.PRNGKey(0))
        s0 = s0.replace(data=s0.data.replace(qpos=jnp.array(xy)), obs=s0.obs.at[:2].set(jnp.array(xy)))
        s1 = lim.step(s0, jnp.array([1.0, 0.0]))
        assert float(s1.terminated) == 1.0 and float(s1.truncated) == 0.0
        # and with a time limit of 1 step, the same step is both: terminated and truncated are separate flags
        s1 = envs.TimeLimit(inner, episode_length=1).step(s0, jnp.array([1.0, 0.0]))
        assert float(s1.terminated) == 1.0 and float(s1.truncated) == 1.0


def test_route_flags_are_sticky():
    env = make_risky_maze(random_start_prob=0.0, gust_prob=0.0)
    step = jax.jit(env.step)

    def drive(target, steps):
        s = env.reset(jax.random.PRNGKey(5))
        out = []
        for _ in range(steps):
            a = jnp.clip(3.0 * (jnp.asarray(target) - s.obs[:2]) - 0.35 * s.obs[2:], -1, 1)
            s = step(s, a)
            out.append({k: float(s.info[k]) for k in ("visited_windy", "visited_top")})
        return out

    up = drive([-2.0, 1.0], 12)
    assert up[-1] == {"visited_windy": 0.0, "visited_top": 1.0}
    right = drive([0.0, -1.0], 8)
    assert right[-1]["visited_windy"] == 1.0 and right[-1]["visited_top"] == 0.0
    assert [r["visited_windy"] for r in right] == sorted(r["visited_windy"] for r in right)  # never reset to 0
    assert in_top_corridor(jnp.array([0.0, 0.6])) == 1.0 and in_top_corridor(jnp.array([0.0, 0.4])) == 0.0
    np.testing.assert_array_equal(route([1, 0, 1, 0], [0, 1, 1, 0]), ["short", "long", "both", "none"])


def test_jit_and_100_random_steps_stay_finite_and_inside_the_maze():
    env = envs.TimeLimit(make_risky_maze(gust_prob=0.0))
    n = 64
    s = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), n))

    def body(state, key):
        nxt = jax.vmap(env.step)(state, jax.random.uniform(key, (n, 2), minval=-1.0, maxval=1.0))
        return nxt, (nxt.obs, nxt.reward)

    _, (obs, rew) = jax.jit(lambda s, k: jax.lax.scan(body, s, jax.random.split(k, 100)))(s, jax.random.PRNGKey(1))
    obs, rew = np.asarray(obs), np.asarray(rew)
    assert np.isfinite(obs).all() and np.isfinite(rew).all()
    x, y = obs[..., 0], obs[..., 1]
    assert np.all(np.abs(x) < 2.5) and np.all(np.abs(y) < 1.5)  # inside the outer walls (ball radius 0.1)
    assert not np.any((np.abs(x) < 1.5) & (np.abs(y) < 0.5))  # never inside the central wall block
    assert np.abs(obs[..., 2:]).max() < 10.0  # qvel is clipped to 5 before each physics step
