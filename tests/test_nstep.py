"""n-step returns (`tqc_jax.data.nstep`, `replay.make_nstep_buffer`): hand-worked windows across an episode's end
by termination, by truncation and at the newest step, with HER's relabelled rewards recomputed along the n
steps; the bundle against a NumPy loop over its own buffer; n = 1 is the one-step bundle. gamma = 0.5 in the
hand-worked cases, so every number below is exact in float32."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from toy_envs import PointGoalEnv
from tqc_jax.config import BufferConfig, HerConfig, LoopConfig, TQCConfig, TrainConfig
from tqc_jax.data import buffer as rb
from tqc_jax.data import nstep
from tqc_jax.data.replay import make_her_buffer, make_nstep_buffer, make_replay


def fill(ends, steps, rows=16, goal_path=None):
    """One env, `steps` vector steps: step s has obs [s], reward s + 1, next_obs [s + 0.5] (its true final
    observation at an episode's end); `ends` maps a step to "terminated" or "truncated", which ends its
    episode there. With `goal_path` (the achieved goal after each step) the observations are goal dicts whose
    desired goal, -100, is never reached (reward -1)."""
    obs0 = jnp.zeros(1) if goal_path is None else {"observation": jnp.zeros(1), "achieved_goal": jnp.zeros(1),
                                                   "desired_goal": jnp.zeros(1)}
    state = rb.init(rb.plan(rows, 1, obs0, 1), obs0, 1)
    for s in range(steps):
        term, trunc = float(ends.get(s) == "terminated"), float(ends.get(s) == "truncated")
        obs, next_obs, reward = [float(s)], [s + 0.5], float(s + 1)
        if goal_path is not None:
            before = goal_path[s - 1] if s > 0 and ends.get(s - 1) is None else 0.0
            obs = {"observation": obs, "achieved_goal": [before], "desired_goal": [-100.0]}
            next_obs = {"observation": next_obs, "achieved_goal": [goal_path[s]], "desired_goal": [-100.0]}
            reward = -1.0
        tr = {"obs": obs, "action": [0.0], "reward": reward, "terminated": term, "truncated": trunc,
              "next_obs": next_obs}
        tr = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32)[None], tr)
        state = rb.add(state, tr, jnp.asarray([term + trunc]))
    return state


def transitions(state, ts, n, gamma=0.5, goal=None, mask=None, env=None):
    t = jnp.asarray(ts, jnp.int32)
    e = jnp.zeros_like(t)
    data = rb.gather(state, t, e, fields=("obs", "action"))
    return jax.device_get(nstep.nstep_transitions(state, data, t, e, n, gamma, goal, mask, env))


def test_three_step_returns_across_episode_ends_by_hand():
    # Episodes: steps 0-3 (terminated at 3), 4-6 (truncated at 6), 7-8 (still running; 8 is the newest step).
    # Rewards r_s = s + 1, gamma = 0.5, n = 3:
    #   t=0: steps 0,1,2       R = 1 + .5*2 + .25*3 = 2.75  not terminated  next obs 2.5  discount .125
    #   t=2: steps 2,3 (end)   R = 3 + .5*4 = 5             terminated      next obs 3.5  discount .25
    #   t=3: step 3            R = 4                        terminated      next obs 3.5  discount .5
    #   t=4: steps 4,5,6       R = 5 + .5*6 + .25*7 = 9.75  truncated: bootstrap from the true final obs 6.5, .125
    #   t=5: steps 5,6 (end)   R = 6 + .5*7 = 9.5           truncated       next obs 6.5  discount .25
    #   t=7: steps 7,8 (newest) R = 8 + .5*9 = 12.5          running         next obs 8.5  discount .25
    #   t=8: step 8            R = 9                                        next obs 8.5  discount .5
    state = fill({3: "terminated", 6: "truncated"}, 9)
    out = transitions(state, [0, 2, 3, 4, 5, 7, 8], 3)
    np.testing.assert_array_equal(out["reward"], [2.75, 5.0, 4.0, 9.75, 9.5, 12.5, 9.0])
    np.testing.assert_array_equal(out["terminated"], [0, 1, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(out["next_obs"][:, 0], [2.5, 3.5, 3.5, 6.5, 6.5, 8.5, 8.5])
    np.testing.assert_array_equal(out["discount"], [0.125, 0.25, 0.5, 0.125, 0.25, 0.25, 0.5])
    np.testing.assert_array_equal(out["obs"][:, 0], [0, 2, 3, 4, 5, 7, 8])  # obs and action of step t
    # n = 1: the stored transition, discount gamma
    one = transitions(state, [0, 3, 6], 1)
    np.testing.assert_array_equal(one["reward"], [1.0, 4.0, 7.0])
    np.testing.assert_array_equal(one["terminated"], [0, 1, 0])
    np.testing.assert_array_equal(one["discount"], [0.5, 0.5, 0.5])


@pytest.mark.parametrize("terminate_on_success", [False, True])
def test_her_rewards_recomputed_along_the_window_by_hand(terminate_on_success):
    # One episode of 5 steps (truncated at 4); achieved goal after step s: 0, .3, .6, .9, 1.2; the stored goal
    # -100 is never reached (stored reward -1). Reward for goal g: -(|ag - g| > 0.1). gamma = 0.5, n = 3.
    #   t=0, g=.6 (relabelled): r = -1, -1, 0            R = -1 - .5 + 0 = -1.5    k = 3, discount .125
    #       terminate-on-success: step 2 reaches g: the same R and k, terminated
    #   t=1, g=.6 (relabelled): r = -1, 0, -1            R = -1 + 0 - .25 = -1.25  k = 3, next obs 3.5
    #       terminate-on-success: cut after step 2       R = -1, k = 2, terminated, next obs 2.5, discount .25
    #   t=1, own goal (not relabelled): stored r = -1, -1, -1   R = -1.75, k = 3, goal -100
    #   t=3, g=1.2 (relabelled): window 3, 4 (the episode's truncated end): r = -1, 0   R = -1, k = 2, next obs
    #       4.5 (its true final obs): bootstrap with .25; terminate-on-success: terminated at 4
    env = PointGoalEnv(terminate_on_success=terminate_on_success)
    path = [0.0, 0.3, 0.6, 0.9, 1.2]
    state = fill({4: "truncated"}, 5, goal_path=path)
    goal = jnp.array([[0.6], [0.6], [-100.0], [1.2]], jnp.float32)
    goal = goal.at[:2, 0].set(state.data["next_obs"]["achieved_goal"][2, 0, 0])  # the stored .6, bit for bit
    goal = goal.at[3, 0].set(state.data["next_obs"]["achieved_goal"][4, 0, 0])
    mask = jnp.array([True, True, False, True])
    out = transitions(state, [0, 1, 1, 3], 3, goal=goal, mask=mask, env=env)
    if terminate_on_success:
        want_r, want_term, want_next, want_disc = [-1.5, -1.0, -1.75, -1.0], [1, 1, 0, 1], [2.5, 2.5, 3.5, 4.5], \
            [0.125, 0.25, 0.125, 0.25]
    else:
        want_r, want_term, want_next, want_disc = [-1.5, -1.25, -1.75, -1.0], [0, 0, 0, 0], [2.5, 3.5, 3.5, 4.5], \
            [0.125, 0.125, 0.125, 0.25]
    np.testing.assert_array_equal(out["reward"], want_r)
    np.testing.assert_array_equal(out["terminated"], want_term)
    np.testing.assert_array_equal(out["next_obs"]["observation"][:, 0], want_next)
    np.testing.assert_array_equal(out["discount"], want_disc)
    np.testing.assert_array_equal(out["obs"]["desired_goal"], np.asarray(goal))  # relabelled obs and next obs
    np.testing.assert_array_equal(out["next_obs"]["desired_goal"], np.asarray(goal))


GOAL_OBS = {"observation": jnp.zeros(2), "achieved_goal": jnp.zeros(1), "desired_goal": jnp.zeros(1)}


def random_goal_buffer(rows=12, envs=3, steps=40, seed=0):
    """Random episodes of several envs, wrapped around, as `PointGoalEnv(terminate_on_success=True)` would
    store them for the desired goal .5: observation (env, step), the achieved goal after a step a random value
    on a grid of .25 (so that goals are reached); an episode ends by termination on success or by truncation
    (1 in 5 steps)."""
    rng = np.random.default_rng(seed)
    state = rb.init(rb.plan(rows * envs, envs, GOAL_OBS, 1), GOAL_OBS, 1)
    add = jax.jit(rb.add)
    for s in range(steps):
        ag = np.round(rng.uniform(-1, 1, (envs, 1)) * 4) / 4
        term = (np.abs(ag[:, 0] - 0.5) <= 0.1).astype(np.float32)
        trunc = (rng.random(envs) < 0.2).astype(np.float32) * (1 - term)
        ob = np.stack([np.arange(envs), np.full(envs, s)], 1).astype(np.float32)
        dg = np.full((envs, 1), 0.5, np.float32)
        tr = {"obs": {"observation": ob, "achieved_goal": np.zeros((envs, 1), np.float32), "desired_goal": dg},
              "action": np.zeros((envs, 1), np.float32), "reward": term - 1,
              "terminated": term, "truncated": trunc,
              "next_obs": {"observation": ob + [0, 0.5], "achieved_goal": ag.astype(np.float32), "desired_goal": dg}}
        state = add(state, tr, jnp.asarray(term + trunc))
    return state


def reference(state, e, t, goal, n, gamma, env):
    """The n-step target of entry (t, e) for desired goal `goal`, stepping through the stored steps in Python."""
    rows = state.rows
    _, end = rb.episode_bounds(state, jnp.asarray([t]), jnp.asarray([e]))
    ret, k, term = 0.0, 0, 0.0
    for i in range(n):
        s = t + i
        if s > int(end[0]):
            break
        ag = np.asarray(state.data["next_obs"]["achieved_goal"][s % rows, e])
        ret += gamma ** i * float(env.compute_reward(ag, goal))
        k += 1
        term = float(env.compute_terminated(ag, goal))
        if term:
            break
    return ret, term, np.asarray(state.data["next_obs"]["observation"][(t + k - 1) % rows, e]), gamma ** k


def test_nstep_bundle_with_her_against_a_python_loop():
    """Sampled batches (HER future, k = 4, an env that terminates on success, n = 4) against `reference`: every
    sample's reward, termination, next observation and discount. The sample's (env, step) is read back from
    its observation; its goal from its desired goal. Tolerance: the float32 sums of 4 terms against float64."""
    env = PointGoalEnv(terminate_on_success=True)
    state = random_goal_buffer()
    gamma, n = 0.9, 4
    replay = make_nstep_buffer(rb.plan(36, 3, GOAL_OBS, 1), GOAL_OBS, 1, batch_size=25, n_step=n, gamma=gamma,
                               her=HerConfig("future", 4), env=env)
    b = jax.device_get(jax.jit(replay.sample, static_argnums=2)(state, jax.random.PRNGKey(0), 4))
    obs, nxt = b.obs.reshape(100, 3), b.next_obs.reshape(100, 3)
    reward, term, disc = b.reward.reshape(-1), b.terminated.reshape(-1), b.discount.reshape(-1)
    relabelled = 0
    for i in range(100):
        e, t, goal = int(obs[i, 0]), int(obs[i, 1]), obs[i, 2:]
        relabelled += goal[0] != 0.5
        r_ref, term_ref, next_ref, disc_ref = reference(state, e, t, goal, n, gamma, env)
        assert reward[i] == pytest.approx(r_ref, abs=1e-6), i
        assert term[i] == term_ref and disc[i] == pytest.approx(disc_ref, rel=1e-6), i
        np.testing.assert_array_equal(nxt[i, :2], next_ref)
        np.testing.assert_array_equal(nxt[i, 2:], goal)
    assert relabelled >= 60 and (disc < gamma ** n - 1e-6).sum() == 0 and (disc > gamma ** n + 1e-6).any()
    assert term.any() and (~term.astype(bool)).any()


def test_one_step_is_the_her_bundle():
    """n = 1: the same entries, goals, rewards and terminations as `make_her_buffer` (the loop's default,
    which leaves `discount` None), with discount gamma."""
    env = PointGoalEnv(terminate_on_success=True)
    state = random_goal_buffer(seed=1)
    plan = rb.plan(36, 3, GOAL_OBS, 1)
    key = jax.random.PRNGKey(3)
    one = make_her_buffer(plan, GOAL_OBS, 1, 20, her=HerConfig("future", 4), env=env).sample(state, key, 2)
    n1 = make_nstep_buffer(plan, GOAL_OBS, 1, 20, n_step=1, gamma=0.9, her=HerConfig("future", 4), env=env).sample(
        state, key, 2)
    assert one.discount is None
    for name in ("obs", "action", "reward", "terminated", "next_obs"):
        np.testing.assert_array_equal(getattr(n1, name), getattr(one, name), err_msg=name)
    np.testing.assert_array_equal(n1.discount, np.full((2, 20), 0.9, np.float32))


def test_the_config_picks_the_bundle():
    agent = TQCConfig(n_quantiles=5, n_critics=2, drop_per_critic=1, actor_hidden=(8,), critic_hidden=(8,))
    env = PointGoalEnv()
    obs = {"observation": jnp.zeros(2), "achieved_goal": jnp.zeros(1), "desired_goal": jnp.zeros(1)}
    plan = rb.plan(40, 4, obs, 1)
    state = make_her_buffer(plan, obs, 1, 8).init()
    for n, has_discount in ((1, False), (3, True)):
        cfg = TrainConfig(env="toy_point_goal", agent=agent, buffer=BufferConfig(capacity=40, n_step=n),
                          loop=LoopConfig(num_envs=4, batch_size=8))
        batch = jax.eval_shape(lambda s: make_replay(cfg, env, plan, obs, 1, 8).sample(s, jax.random.PRNGKey(0), 2),
                               state)
        assert (batch.discount is not None) == has_discount and batch.reward.shape == (2, 8)
    from tqc_jax.config import ConfigError

    with pytest.raises(ConfigError, match="BufferConfig.n_step must be a positive integer, got 0"):
        BufferConfig(n_step=0)


def test_cli_flag(capsys):
    from tqc_jax.cli.main import EXIT_BAD_INPUT, parse_train_args, spec_from_args, train_main

    args = parse_train_args(["--env", "toy_point_goal", "--buffer.capacity", "4000", "--buffer.n-step", "3"])
    assert spec_from_args(args).cfg.buffer.n_step == 3
    assert parse_train_args(["--env", "toy_point_goal"]).config.buffer.n_step == 1  # default: one-step targets
    assert train_main(["--env", "toy_point_goal", "--buffer.n-step", "0"]) == EXIT_BAD_INPUT
    assert capsys.readouterr().err.strip() == "error: BufferConfig.n_step must be a positive integer, got 0"
