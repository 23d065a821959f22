"""Tiny pure-JAX envs for tests: cheap to compile, with known values and trace counters."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.core import Env, GoalEnv, State, make_state

TRACES = {"reset": 0, "step": 0}


class CountingEnv(Env):
    """obs = [t / horizon, 0]; reward 1 per step. With `terminate_at` the MDP terminates at that step,
    otherwise it never terminates (only a time limit can end it). Counts how often it is traced."""

    name = "counting"

    def __init__(self, episode_length: int = 5, terminate_at: int | None = None, horizon: float = 5.0,
                 nan_at: int | None = None):
        self.episode_length = episode_length
        self.terminate_at = terminate_at
        self.horizon = horizon
        self.nan_at = nan_at  # reward NaN at this step of every episode (tests the non-finite guard)

    @property
    def action_size(self) -> int:
        return 1

    def reset(self, key):
        TRACES["reset"] += 1
        t = jnp.zeros((), jnp.float32)
        return make_state({"t": t}, jnp.stack([t / self.horizon, jnp.zeros(())]))

    def step(self, state, action):
        TRACES["step"] += 1
        t = state.data["t"] + 1.0
        term = 0.0 if self.terminate_at is None else (t >= self.terminate_at).astype(jnp.float32)
        reward = 1.0 if self.nan_at is None else jnp.where(t == self.nan_at, jnp.nan, 1.0)
        return make_state({"t": t}, jnp.stack([t / self.horizon, jnp.zeros(())]), reward=reward, terminated=term,
                          info=state.info)


class PointGoalEnv(GoalEnv):
    """A 1-D point: position x, action moves it by 0.1 * a. Goal in [-1, 1]. Sparse Fetch-style reward
    -(|x - g| > 0.1); success |x - g| <= 0.1; `terminate_on_success` ends the episode on success.
    Random episode lengths are not needed: the time limit or success end it. obs['observation'] also
    carries the env's episode counter so tests can check where a relabeled goal came from."""

    name = "point_goal"

    def __init__(self, episode_length: int = 7, terminate_on_success: bool = False):
        self.episode_length = episode_length
        self.terminate_on_success = terminate_on_success

    @property
    def action_size(self) -> int:
        return 1

    def _obs(self, x, g, ep):
        return {"observation": jnp.stack([x, ep]), "achieved_goal": x[None], "desired_goal": g[None]}

    def reset(self, key):
        k1, k2 = jax.random.split(key)
        x = jax.random.uniform(k1, (), minval=-1.0, maxval=1.0)
        g = jax.random.uniform(k2, (), minval=-1.0, maxval=1.0)
        ep = jnp.zeros((), jnp.float32)
        return make_state({"x": x, "g": g}, self._obs(x, g, ep), info={"is_success": jnp.zeros((), jnp.float32)})

    def step(self, state, action):
        x = state.data["x"] + 0.1 * jnp.clip(action[0], -1.0, 1.0)
        g = state.data["g"]
        ag, dg = x[None], g[None]
        succ = self.compute_success(ag, dg)
        term = succ if self.terminate_on_success else jnp.zeros((), jnp.float32)
        return make_state({"x": x, "g": g}, self._obs(x, g, state.obs["observation"][1]),
                          reward=self.compute_reward(ag, dg), terminated=term, info={"is_success": succ})

    def compute_reward(self, achieved_goal, desired_goal):
        return -(jnp.linalg.norm(achieved_goal - desired_goal, axis=-1) > 0.1).astype(jnp.float32)

    def compute_success(self, achieved_goal, desired_goal):
        return (jnp.linalg.norm(achieved_goal - desired_goal, axis=-1) <= 0.1).astype(jnp.float32)

    def compute_terminated(self, achieved_goal, desired_goal):
        if self.terminate_on_success:
            return self.compute_success(achieved_goal, desired_goal)
        return super().compute_terminated(achieved_goal, desired_goal)
