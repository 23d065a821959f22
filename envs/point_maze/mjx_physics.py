"""MJX physics for PointMaze (``physics="mjx"``): the original MuJoCo model stepped by `mujoco.mjx`.

The model is Gymnasium-Robotics' `assets/point/point.xml` plus one box geom per wall cell, built with
`mujoco.MjSpec` (the same geoms `Maze.make_maze` writes into its temporary XML; the compiled models
agree field for field). It is kept as a reference and for benchmarking: it is much slower than the
analytic model, and it does not match C MuJoCo at wall contacts, because MJX's sphere-box collider
reports no contact until the ball actually penetrates the box, ignoring the 0.004 contact margin
(see `docs/ENV_POINTMAZE.md`).

Only qpos/qvel are carried between steps (the env state is the same for both back ends): each step
starts from a template `mjx.Data`, so the solver starts cold; the constraint problem is strictly
convex and Newton converges to its unique solution, so warm starts would not change the result.
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np

from envs.point_maze.maps import MazeLayout
from envs.point_maze.physics import VELOCITY_CLIP

WALL_HEIGHT = 0.4  # PointMazeEnv's maze_height (x maze_size_scaling 1)


def point_xml_path() -> str:
    import gymnasium_robotics

    return os.path.join(os.path.dirname(gymnasium_robotics.__file__), "envs", "assets", "point", "point.xml")


def build_mj_model(lay: MazeLayout):
    """C `mujoco.MjModel` of the maze: point.xml + a box per wall cell (row-major, like the original)."""
    import mujoco

    spec = mujoco.MjSpec.from_file(point_xml_path())
    half = 0.5  # cell size 1
    for (x, y), (i, j) in zip(lay.wall_boxes, np.argwhere(lay.walls)):
        spec.worldbody.add_geom(
            name=f"block_{i}_{j}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=[float(x), float(y), WALL_HEIGHT / 2],
            size=[half, half, WALL_HEIGHT / 2],
            contype=1,
            conaffinity=1,
        )
    return spec.compile()


class MjxPhysics:
    """`step(qpos, qvel, action)` through `mjx.step` (impl='jax')."""

    def __init__(self, lay: MazeLayout):
        from tqc_platform import import_mjx

        mjx = import_mjx()  # without warp-lang's "Failed to import" lines
        self._mjx = mjx
        self.mj_model = build_mj_model(lay)
        self.model = mjx.put_model(self.mj_model, impl="jax")
        self.template = mjx.make_data(self.model, impl="jax")

    def step(self, qpos: jax.Array, qvel: jax.Array, action: jax.Array):
        ctrl = jnp.clip(action, -1.0, 1.0)
        qvel = jnp.clip(qvel, -VELOCITY_CLIP, VELOCITY_CLIP)
        d = self.template.replace(qpos=qpos, qvel=qvel, ctrl=ctrl)
        d = self._mjx.step(self.model, d)
        return d.qpos, d.qvel
