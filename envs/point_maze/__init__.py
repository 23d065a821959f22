"""PointMaze: Gymnasium-Robotics' `PointMaze_{UMaze,Open,Medium,Large}{,Dense}-v3` as pure JAX goal envs.

`make_point_maze(maze, reward_type, **overrides)` is what `envs.make("PointMaze_...")` calls. The
default physics is an exact analytic model of the MuJoCo step (`envs.point_maze.physics`);
``physics="mjx"`` runs the original MuJoCo model through MJX instead. See docs/ENV_POINTMAZE.md.
"""

from envs.point_maze.env import (
    GOAL_THRESHOLD,
    MAZES,
    OVERRIDES,
    PHYSICS,
    REWARD_TYPES,
    PointMaze,
    PointMazeData,
    make_point_maze,
)
from envs.point_maze.maps import EPISODE_LENGTHS, MAPS, MazeLayout, layout

__all__ = [
    "GOAL_THRESHOLD",
    "MAZES",
    "OVERRIDES",
    "PHYSICS",
    "REWARD_TYPES",
    "EPISODE_LENGTHS",
    "MAPS",
    "MazeLayout",
    "PointMaze",
    "PointMazeData",
    "layout",
    "make_point_maze",
]
