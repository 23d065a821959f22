"""How far a PointMaze goal is in cells, and success counted by it: the map geometry that
`benchmarks/maze_horizon.py` and the maze failure pictures (`maze_failures`) share.

* `maze_of(env_name)`: the map of a PointMaze env name ("PointMaze_MediumDense" -> "Medium");
* `cell_of(xy, maze)`: the (row, col) cell holding a position, in `envs.point_maze.maps`' geometry
  (cell (i, j) is centred at x = j + 0.5 - W/2, y = H/2 - (i + 0.5));
* `shortest_paths(maze, start)`: breadth-first path lengths in cells from one free cell to every free cell it
  reaches (4-connected: a step goes to a row or column neighbour, never diagonally);
* `path_cells(maze, start_xy, goal_xy)`: the shortest path between the cells of two positions;
  `closest_path_cells(maze, path, goal_xy)`: the nearest that positions along an episode came to the goal's cell;
* `reset_path_lengths(maze)`: the path lengths of the reset distribution (goal cell uniform over the free cells,
  the start uniform over the other free cells, as `envs.point_maze` and the original draw them);
* `by_path_length(rows)`, `by_goal_cell(rows)`, `steps_per_cell(rows)`: episodes summarised by their path
  length, by their goal's cell, and the env steps a cell of path took.

NumPy and the maps only (`envs.point_maze.maps`); no JAX, no env.
"""

from __future__ import annotations

import re
from collections import deque
from functools import lru_cache
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from envs.point_maze.maps import MAPS, MazeLayout, layout

Cell = Tuple[int, int]


def maze_of(env_name: Optional[str]) -> Optional[str]:
    """The map ("UMaze", "Open", "Medium", "Large") of a PointMaze env name, sparse or Dense; None for any other."""
    m = re.fullmatch(r"PointMaze_([A-Za-z]+?)(Dense)?", env_name or "")
    return m.group(1) if m is not None and m.group(1) in MAPS else None


@lru_cache(maxsize=None)
def maze_layout(maze: str) -> MazeLayout:
    """The map's `MazeLayout` (built once per map); a `ValueError` naming the known maps for another name."""
    if maze not in MAPS:
        raise ValueError(f"unknown maze {maze!r}; known: {', '.join(MAPS)}")
    return layout(maze)


def cell_of(xy, maze: str) -> Cell:
    """The (row, col) cell holding the position `xy` (x, y)."""
    i, j = maze_layout(maze).xy_cell(float(xy[0]), float(xy[1]))
    return int(i), int(j)


def free_cells(maze: str) -> List[Cell]:
    """The free cells of the map, row by row."""
    return [(int(i), int(j)) for i, j in maze_layout(maze).free_cells]


def shortest_paths(maze: str, start: Cell) -> Dict[Cell, int]:
    """Path lengths in cells from the free cell `start` to every free cell it reaches (breadth-first)."""
    walls = maze_layout(maze).walls
    start = (int(start[0]), int(start[1]))
    h, w = walls.shape
    if not (0 <= start[0] < h and 0 <= start[1] < w) or walls[start]:
        raise ValueError(f"cell {start} of maze {maze!r} is not a free cell")
    dist = {start: 0}
    queue = deque([start])
    while queue:
        i, j = queue.popleft()
        for n in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1)):
            if not walls[n] and n not in dist:  # every map is walled all round: n stays on the grid
                dist[n] = dist[(i, j)] + 1
                queue.append(n)
    return dist


def path_cells(maze: str, start_xy, goal_xy) -> Optional[int]:
    """The shortest path in cells from the cell of `start_xy` to that of `goal_xy` (None if it cannot be reached)."""
    return shortest_paths(maze, cell_of(start_xy, maze)).get(cell_of(goal_xy, maze))


def closest_path_cells(maze: str, path, goal_xy) -> Optional[int]:
    """The fewest cells of path between the goal's cell and any cell that the positions `path` (T, 2) pass through:
    how near the goal an episode got, counted along the maze (0: it entered the goal's cell)."""
    to_goal = shortest_paths(maze, cell_of(goal_xy, maze))  # 4-connected: the distance either way is the same
    path = np.asarray(path, np.float64)
    i, j = maze_layout(maze).xy_cell(path[:, 0], path[:, 1])
    near = [to_goal[c] for c in set(zip(i.astype(int).tolist(), j.astype(int).tolist())) if c in to_goal]
    return min(near) if near else None


def reset_path_lengths(maze: str) -> np.ndarray:
    """Path lengths (cells) over the reset distribution: every (goal cell, other free cell) pair, equally likely."""
    cells = free_cells(maze)
    out = []
    for g in cells:
        d = shortest_paths(maze, g)
        out += [d[c] for c in cells if c != g]
    return np.asarray(out)


def by_path_length(rows: Sequence[dict]) -> List[dict]:
    """Per path length (the rows' "path_cells", ascending): the number of episodes, their success rate (the mean of
    "success") and the median "first_success_step" of those that reached the goal (None if none did)."""
    out = []
    for n in sorted({r["path_cells"] for r in rows}):
        sel = [r for r in rows if r["path_cells"] == n]
        firsts = [r["first_success_step"] for r in sel if r["first_success_step"] is not None]
        out.append({"path_cells": n, "episodes": len(sel), "success": float(np.mean([r["success"] for r in sel])),
                    "median_first_success_step": float(np.median(firsts)) if firsts else None})
    return out


def by_goal_cell(rows: Sequence[dict]) -> List[dict]:
    """Per goal cell (the rows' "goal_cell", in row-major order): the number of episodes and their success rate."""
    out = []
    for cell in sorted({tuple(r["goal_cell"]) for r in rows}):
        sel = [r["success"] for r in rows if tuple(r["goal_cell"]) == cell]
        out.append({"goal_cell": list(cell), "episodes": len(sel), "success": float(np.mean(sel))})
    return out


def steps_per_cell(rows: Sequence[dict]) -> float:
    """Median of (first success step / path cells) over the episodes that reached the goal from another cell."""
    v = [r["first_success_step"] / r["path_cells"] for r in rows if r["first_success_step"] and r["path_cells"]]
    return float(np.median(v))
