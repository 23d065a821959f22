"""benchmarks/maze_horizon.py: cells, shortest paths and the reset distribution's path lengths, worked by hand."""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import maze_horizon as mh  # noqa: E402


def test_cell_of_and_shortest_paths_on_the_u_maze():
    # UMaze (5 x 5): free cells (1,1) (1,2) (1,3) / (2,3) / (3,3) (3,2) (3,1), one corridor of 7 cells.
    # Cell (1,1) is centred at x = 1 + 0.5 - 2.5 = -1, y = 2.5 - 1.5 = 1; (3,3) at x = 1, y = -1.
    assert mh.cell_of(np.array([-1.0, 1.0]), "UMaze") == (1, 1)
    assert mh.cell_of(np.array([1.2, -0.8]), "UMaze") == (3, 3)
    assert mh.bfs("UMaze", (1, 1)) == {(1, 1): 0, (1, 2): 1, (1, 3): 2, (2, 3): 3, (3, 3): 4, (3, 2): 5, (3, 1): 6}
    # Ordered pairs of distinct cells on a corridor of 7: distance k occurs 2 (7 - k) times (42 pairs in all);
    # the 21st and 22nd smallest are both 2, so the median is 2.
    lengths = mh.reset_path_lengths("UMaze")
    assert sorted(np.bincount(lengths)[1:].tolist()) == sorted([12, 10, 8, 6, 4, 2])
    assert len(lengths) == 42 and np.median(lengths) == 2 and lengths.max() == 6


def test_per_path_length_summary():
    rows = [{"path_cells": 2, "first_success_step": 30, "success": 1.0, "steps": 300},
            {"path_cells": 2, "first_success_step": None, "success": 0.0, "steps": 300},
            {"path_cells": 4, "first_success_step": 80, "success": 1.0, "steps": 300}]
    assert mh.by_path_length(rows) == [
        {"path_cells": 2, "episodes": 2, "success": 0.5, "median_first_success_step": 30.0},
        {"path_cells": 4, "episodes": 1, "success": 1.0, "median_first_success_step": 80.0}]
    assert mh.steps_per_cell(rows) == 17.5  # median of 30 / 2 = 15 and 80 / 4 = 20
