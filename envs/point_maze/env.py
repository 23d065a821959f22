"""PointMaze as a pure JAX goal env, faithful to Gymnasium-Robotics `PointMaze_<map>{,Dense}-v3`.

Semantics of the original (`envs/maze/maze_v4.py`, `point_maze.py`, `point.py` in gymnasium-robotics
1.4.2), all reproduced here:

* reset: the goal is a uniformly drawn goal cell's centre plus U(-0.25, 0.25) noise per axis; the
  reset cell is drawn uniformly until its centre is more than 0.5 from that (noisy) goal, then gets
  its own U(-0.25, 0.25) noise. Rejection sampling from a uniform draw is the uniform draw over the
  accepted cells, which is what we sample directly (one categorical draw, no loop). qvel starts at 0.
* step: action clipped to [-1, 1], qvel clipped to [-5, 5], one MuJoCo step (dt 0.01).
  obs = {observation: [qpos, qvel], achieved_goal: qpos, desired_goal: goal}.
* reward: sparse (d <= 0.45) as 1.0/0.0, dense exp(-d), d = |achieved - desired|.
  is_success = (d <= 0.45). terminated = is_success when ``continuing_task=False``, else 0.
* ``reset_target=True`` (continuing tasks only): once the goal is reached, new goals are drawn (cell +
  noise) until one is more than 0.45 from the ball. As in the original, the step that reached the goal
  still reports the old goal in its observation (reward and success are scored against it); the new
  goal appears from the next step on. The redraw is a `lax.while_loop`, so it is exact.
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.core import GoalEnv, State, make_state
from envs.point_maze.maps import CELL_SIZE, EPISODE_LENGTHS, MAPS, layout
from envs.point_maze import physics as analytic

GOAL_THRESHOLD = 0.45  # success radius and sparse-reward radius
RESET_MIN_DISTANCE = 0.5 * CELL_SIZE  # reset cell centre must be farther than this from the goal
POSITION_NOISE = 0.25 * CELL_SIZE  # half-width of the uniform noise on goal and reset positions

MAZES = tuple(MAPS)
REWARD_TYPES = ("sparse", "dense")
PHYSICS = ("analytic", "mjx")


@struct.dataclass
class PointMazeData:
    """Physical state plus the goal the next step is scored against."""

    qpos: jax.Array  # (2,) float32 ball x, y
    qvel: jax.Array  # (2,) float32
    goal: jax.Array  # (2,) float32
    key: jax.Array  # (2,) uint32 raw PRNG key, used to redraw goals when reset_target=True


def _raw_key(key: jax.Array) -> jax.Array:
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        return jax.random.key_data(key)
    return key


class PointMaze(GoalEnv):
    """One PointMaze env. Build it with `make_point_maze` (which validates the arguments)."""

    def __init__(
        self,
        maze: str,
        reward_type: str,
        continuing_task: bool = True,
        reset_target: bool = False,
        physics: str = "analytic",
        episode_length: Optional[int] = None,
    ):
        self.maze = maze
        self.reward_type = reward_type
        self.continuing_task = continuing_task
        self.reset_target = reset_target
        self.physics = physics
        self.name = f"PointMaze_{maze}{'Dense' if reward_type == 'dense' else ''}"
        self.episode_length = EPISODE_LENGTHS[maze] if episode_length is None else int(episode_length)
        self.layout = layout(maze)
        # Goal and reset cells are the free cells in all four maps (none marks r/g/c cells).
        self._cells_xy = jax.device_put(self.layout.free_xy)  # float32 already: a transfer, no eager op (compile)
        self._redraw_goals = continuing_task and reset_target and len(self.layout.free_xy) > 1
        if physics == "analytic":
            grid = analytic.WallGrid(self.layout)
            self._physics_step = lambda qpos, qvel, action: analytic.step(grid, qpos, qvel, action)
            self.mjx_physics = None
        else:
            from envs.point_maze.mjx_physics import MjxPhysics

            self.mjx_physics = MjxPhysics(self.layout)
            self._physics_step = self.mjx_physics.step

    # ---- interface ----
    @property
    def action_size(self) -> int:
        return 2

    @property
    def observation_size(self):
        return {"observation": 4, "achieved_goal": 2, "desired_goal": 2}

    def compute_reward(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        d = jnp.linalg.norm(achieved_goal - desired_goal, axis=-1)
        if self.reward_type == "dense":
            return jnp.exp(-d).astype(jnp.float32)
        return (d <= GOAL_THRESHOLD).astype(jnp.float32)

    def compute_success(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        d = jnp.linalg.norm(achieved_goal - desired_goal, axis=-1)
        return (d <= GOAL_THRESHOLD).astype(jnp.float32)

    def compute_terminated(self, achieved_goal: jax.Array, desired_goal: jax.Array) -> jax.Array:
        if self.continuing_task:
            return super().compute_terminated(achieved_goal, desired_goal)
        return self.compute_success(achieved_goal, desired_goal)

    # ---- sampling ----
    def _draw_goal(self, key: jax.Array) -> jax.Array:
        k_cell, k_noise = jax.random.split(key)
        cell = jax.random.randint(k_cell, (), 0, self._cells_xy.shape[0])
        noise = jax.random.uniform(k_noise, (2,), jnp.float32, -POSITION_NOISE, POSITION_NOISE)
        return self._cells_xy[cell] + noise

    def _draw_reset(self, key: jax.Array, goal: jax.Array) -> jax.Array:
        k_cell, k_noise = jax.random.split(key)
        far = jnp.linalg.norm(self._cells_xy - goal, axis=-1) > RESET_MIN_DISTANCE
        cell = jax.random.categorical(k_cell, jnp.where(far, 0.0, -jnp.inf))
        noise = jax.random.uniform(k_noise, (2,), jnp.float32, -POSITION_NOISE, POSITION_NOISE)
        return self._cells_xy[cell] + noise

    def _obs(self, qpos, qvel, goal):
        return {
            "observation": jnp.concatenate([qpos, qvel]),
            "achieved_goal": qpos,
            "desired_goal": goal,
        }

    def reset(self, key: jax.Array) -> State:
        k_goal, k_reset, k_carry = jax.random.split(_raw_key(key), 3)
        goal = self._draw_goal(k_goal)
        qpos = self._draw_reset(k_reset, goal)
        return self.init_state(qpos, goal, key=k_carry)

    def init_state(self, qpos, goal, qvel=None, key=None) -> State:
        """The state `reset` would return for a given ball position and goal (qvel defaults to 0; `key`
        seeds later goal redraws when reset_target=True, default PRNGKey(0))."""
        qpos = jnp.asarray(qpos, jnp.float32)
        goal = jnp.asarray(goal, jnp.float32)
        qvel = jnp.zeros((2,), jnp.float32) if qvel is None else jnp.asarray(qvel, jnp.float32)
        key = jax.random.PRNGKey(0) if key is None else _raw_key(key)
        data = PointMazeData(qpos=qpos, qvel=qvel, goal=goal, key=key)
        info = {"is_success": self.compute_success(qpos, goal)}
        return make_state(data, self._obs(qpos, qvel, goal), info=info)

    def step(self, state: State, action: jax.Array) -> State:
        data = state.data
        qpos, qvel = self._physics_step(data.qpos, data.qvel, jnp.asarray(action, jnp.float32))
        goal = data.goal
        reward = self.compute_reward(qpos, goal)
        success = self.compute_success(qpos, goal)
        terminated = self.compute_terminated(qpos, goal)
        obs = self._obs(qpos, qvel, goal)
        key = data.key
        if self._redraw_goals:

            def too_close(carry):
                return jnp.linalg.norm(qpos - carry[0]) <= GOAL_THRESHOLD

            def redraw(carry):
                k_next, k_goal = jax.random.split(carry[1])
                return self._draw_goal(k_goal), k_next

            goal, key = jax.lax.while_loop(too_close, redraw, (goal, key))
        data = PointMazeData(qpos=qpos, qvel=qvel, goal=goal, key=key)
        info = dict(state.info, is_success=success)
        return make_state(data, obs, reward=reward, terminated=terminated, info=info)


def _check_choice(what: str, value, valid) -> None:
    if not isinstance(value, str) or value not in valid:
        raise ValueError(f"PointMaze: invalid {what} {value!r}; valid values: {', '.join(map(repr, valid))}")


def _check_bool(what: str, value) -> None:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"PointMaze: invalid {what} {value!r}; valid values: True, False")


def make_point_maze(maze: str, reward_type: str, **overrides) -> PointMaze:
    """Builds `PointMaze_<maze>{,Dense}`. Overrides: see `override_names` (defaults as in v3).

    continuing_task (True): never terminate; False terminates on success.
    reset_target (False): in a continuing task, draw a new goal once the goal is reached.
    physics ("analytic"): "analytic" (exact soft-contact model, fast) or "mjx" (MJX, for reference).
    episode_length (300/300/600/800): the time limit `TimeLimit` applies.
    """
    _check_choice("maze", maze, MAZES)
    _check_choice("reward_type", reward_type, REWARD_TYPES)
    bad = sorted(set(overrides) - set(OVERRIDES))
    if bad:
        raise ValueError(
            f"PointMaze: unknown override(s) {', '.join(map(repr, bad))}; valid overrides: {', '.join(sorted(OVERRIDES))}"
        )
    kw = dict(OVERRIDES, **overrides)
    _check_bool("continuing_task", kw["continuing_task"])
    _check_bool("reset_target", kw["reset_target"])
    _check_choice("physics", kw["physics"], PHYSICS)
    length = kw["episode_length"]
    if length is not None and (not isinstance(length, (int, np.integer)) or isinstance(length, bool) or length <= 0):
        raise ValueError(f"PointMaze: invalid episode_length {length!r}; valid values: a positive int, or None for the default")
    if kw["reset_target"] and not kw["continuing_task"]:
        raise ValueError(
            "PointMaze: invalid reset_target True with continuing_task False: the original only moves the goal in "
            "continuing tasks, so it would be ignored; valid: reset_target=False, or continuing_task=True"
        )
    return PointMaze(
        maze,
        reward_type,
        continuing_task=bool(kw["continuing_task"]),
        reset_target=bool(kw["reset_target"]),
        physics=kw["physics"],
        episode_length=None if length is None else int(length),
    )


# Override name -> default.
OVERRIDES = {"continuing_task": True, "reset_target": False, "physics": "analytic", "episode_length": None}


def _override_names(**_fixed) -> list[str]:
    return sorted(OVERRIDES)


make_point_maze.override_names = _override_names
