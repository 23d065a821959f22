"""tqc_jax.analysis.maze_paths (the geometry `benchmarks/maze_horizon.py` and the maze failure pictures share):
cells, shortest paths, the reset distribution's path lengths and the per-length summaries, worked by hand."""

import numpy as np
import pytest

from tqc_jax.analysis import maze_paths as mp

# UMaze (5 x 5): free cells (1,1) (1,2) (1,3) / (2,3) / (3,3) (3,2) (3,1), one corridor of 7 cells.
CORRIDOR = [(1, 1), (1, 2), (1, 3), (2, 3), (3, 3), (3, 2), (3, 1)]


def test_maze_names():
    assert mp.maze_of("PointMaze_Medium") == "Medium"
    assert mp.maze_of("PointMaze_LargeDense") == "Large"
    for bad in ("PointMaze_Dense", "PointMaze_Huge", "FetchPush", "", None):
        assert mp.maze_of(bad) is None, bad
    with pytest.raises(ValueError, match="unknown maze 'Huge'; known: UMaze, Open, Medium, Large"):
        mp.maze_layout("Huge")


def test_cell_of_and_shortest_paths_on_the_u_maze():
    # Cell (1,1) is centred at x = 1 + 0.5 - 2.5 = -1, y = 2.5 - 1.5 = 1; (3,3) at x = 1, y = -1.
    assert mp.cell_of(np.array([-1.0, 1.0]), "UMaze") == (1, 1)
    assert mp.cell_of(np.array([1.2, -0.8]), "UMaze") == (3, 3)
    assert mp.cell_of(np.array([-0.49, 0.51]), "UMaze") == (1, 2)  # x in [-0.5, 0.5), y in (0.5, 1.5]
    assert mp.free_cells("UMaze") == sorted(CORRIDOR)
    assert mp.shortest_paths("UMaze", (1, 1)) == {c: k for k, c in enumerate(CORRIDOR)}
    with pytest.raises(ValueError, match=r"cell \(2, 2\) of maze 'UMaze' is not a free cell"):
        mp.shortest_paths("UMaze", (2, 2))
    # from (-1, 1) in (1,1) to (-0.9, -1.2) in (3,1): the two ends of the corridor, 6 cells apart (the wall row
    # between them is in the way); to (0.1, 0.9) in (1,2): 1 cell
    assert mp.path_cells("UMaze", (-1.0, 1.0), (-0.9, -1.2)) == 6
    assert mp.path_cells("UMaze", (-1.0, 1.0), (0.1, 0.9)) == 1
    assert mp.path_cells("UMaze", (-1.0, 1.0), (-0.8, 1.1)) == 0
    # a path from (1,1) along the top row into (1,3) and back, the goal in (3,1): nearest at (1,3), 4 cells away
    path = [(-1.0, 1.0), (0.0, 1.1), (1.2, 0.9), (0.1, 1.0)]
    assert mp.closest_path_cells("UMaze", path, (-1.0, -1.0)) == 4
    assert mp.closest_path_cells("UMaze", path, (0.9, 1.2)) == 0  # the goal's cell (1,3) was entered


def test_reset_path_lengths_on_the_u_maze():
    # Ordered pairs of distinct cells on a corridor of 7: distance k occurs 2 (7 - k) times (42 pairs in all);
    # the 21st and 22nd smallest are both 2, so the median is 2.
    lengths = mp.reset_path_lengths("UMaze")
    assert np.bincount(lengths).tolist() == [0, 12, 10, 8, 6, 4, 2]
    assert len(lengths) == 42 and np.median(lengths) == 2 and lengths.max() == 6


def test_medium_maze_shortest_path_worked_by_hand():
    # Medium, rows 1-6 (# wall, . free):  #..##..#  /  #..#...#  /  ##...###  /  #..#...#  /  #.#..#.#  /  #...#..#
    # From (1,1) (top left) to (1,6) (top right) the only way round the walls between them is through row 3:
    # (1,1) -> (2,1) -> (2,2) -> (3,2) -> (3,3) -> (3,4) -> (2,4) -> (2,5) -> (1,5) -> (1,6): 9 cells.
    assert mp.shortest_paths("Medium", (1, 1))[(1, 6)] == 9
    # (6,6) (bottom right) from (1,1): to (3,4) as above (5), then (4,4) -> (4,5) -> (4,6) -> (5,6) -> (6,6): 10
    assert mp.shortest_paths("Medium", (1, 1))[(6, 6)] == 10


def test_per_path_length_and_goal_cell_summaries():
    rows = [{"path_cells": 2, "first_success_step": 30, "success": 1.0, "steps": 300, "goal_cell": [1, 3]},
            {"path_cells": 2, "first_success_step": None, "success": 0.0, "steps": 300, "goal_cell": [3, 3]},
            {"path_cells": 4, "first_success_step": 80, "success": 1.0, "steps": 300, "goal_cell": [3, 3]}]
    assert mp.by_path_length(rows) == [
        {"path_cells": 2, "episodes": 2, "success": 0.5, "median_first_success_step": 30.0},
        {"path_cells": 4, "episodes": 1, "success": 1.0, "median_first_success_step": 80.0}]
    assert mp.by_goal_cell(rows) == [{"goal_cell": [1, 3], "episodes": 1, "success": 1.0},
                                     {"goal_cell": [3, 3], "episodes": 2, "success": 0.5}]
    assert mp.steps_per_cell(rows) == 17.5  # median of 30 / 2 = 15 and 80 / 4 = 20
