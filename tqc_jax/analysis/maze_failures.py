"""Why a trained PointMaze policy fails in the original env, in pictures (`scripts/evaluate.py --failures DIR` with
a PointMaze policy; `failures` draws the Fetch envs').

1. `episodes` episodes in the original ``PointMaze_<maze>[Dense]-v3`` (C MuJoCo, float64, the exported actor in
   NumPy), episode i reset with ``seed + i`` as `evaluation.evaluate_gym` resets it (so the success rate here is
   that evaluation's), the ball's position recorded after the reset and after every step (`original_episodes`).
2. The same start states (ball and goal, at rest) in our env (`envs.make(env_name)`: the analytic physics by
   default, docs/ENV_POINTMAZE.md), all episodes in one jitted, vmapped scan in float32 (`our_episodes`).

An episode fails where its last step is not within 0.45 of the goal, as the evaluations count it. Each episode's
distance is the shortest path in cells from the start's cell to the goal's (`maze_paths`). Drawn from the map
with matplotlib alone (no OpenGL), in `out_dir`:

* ``failures.png``: the maze from above with every original-env failure's path (start o, end x, goal * in the
  path's colour), beside the free cells coloured by the success rate of the episodes whose goal lies in them;
* ``failure_<i>.png``: the first `count` failures one by one, the original's path and ours from the same start;
* ``success_by_path_length.png``: success against the shortest path in cells, in both envs, with the counts;
* ``failures.json``: every episode's start, goal, their cells, path length, and in each env the outcome, final
  distance, first step within the goal radius, end cell and the nearest it came to the goal's cell (in cells of
  path); success by path length and by goal cell; what was drawn.

Every file is written whole or not at all (`tqc_platform.files`). May import: `tqc_jax.run`, `tqc_jax.core`, `envs`.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, List, Optional, Sequence

import numpy as np

from tqc_jax.analysis import maze_paths as mp
from tqc_jax.analysis.failures import FailuresError
from tqc_platform.files import atomic_write_text, save_png_atomic

GOAL_RADIUS = 0.45  # the original's success radius (point_maze.py: |achieved - goal| <= 0.45)


def maze_task(env_name: str) -> str:
    """The map of a PointMaze env name ("Medium" for "PointMaze_Medium[Dense]"); `FailuresError` for other envs."""
    maze = mp.maze_of(env_name)
    if maze is None:
        raise FailuresError(f"--failures: maze pictures are drawn for the PointMaze envs only (PointMaze_UMaze, "
                            f"_Open, _Medium, _Large and their Dense variants), got {env_name!r}")
    return maze


def first_within(path: np.ndarray, goal: np.ndarray) -> Optional[int]:
    """The first step t >= 1 at which `path[t]` lies within `GOAL_RADIUS` of `goal` (None if none does)."""
    near = np.nonzero(np.linalg.norm(np.asarray(path)[1:] - goal, axis=-1) <= GOAL_RADIUS)[0]
    return int(near[0]) + 1 if len(near) else None


def original_episodes(policy, env_name: str, episodes: int, seed: int) -> List[dict]:
    """`episodes` episodes of `policy` in the original env of `env_name` (episode i reset with `seed + i`): per
    episode the path (T + 1, 2) of the ball, its start and goal, the last step's success, the final distance to
    the goal and the first step within its radius."""
    from tqc_jax.analysis.evaluation import make_gym
    from tqc_jax.run.policy import run_episode

    env = make_gym(env_name)
    out = []
    try:
        for ep in range(episodes):
            path, goals = [], []
            record = lambda e: (path.append(e.unwrapped.point_env.data.qpos.copy()),  # noqa: E731
                                goals.append(e.unwrapped.goal.copy()))
            res = run_episode(env, policy, seed=seed + ep, on_step=record)
            path, goal = np.array(path, np.float64), goals[0]
            out.append({"path": path, "start": path[0], "goal": goal, "success": res.get("success", 0.0),
                        "distance": float(np.linalg.norm(path[-1] - goal)),
                        "first_success_step": first_within(path, goal)})
    finally:
        env.close()
    return out


def our_episodes(env, act: Callable, start: np.ndarray, goal: np.ndarray, steps: int) -> List[dict]:
    """Closed-loop episodes of our env from ``init_state(start[i], goal[i])`` (at rest), `steps` steps each, all in
    one jitted, vmapped scan: per episode the path (steps + 1, 2), the last step's success, the final distance and
    the first step within the goal radius (float32 positions, reported as float64)."""
    import jax
    import jax.numpy as jnp

    from tqc_jax.core.obs import flat_obs

    def one(start1, goal1):
        s0 = env.init_state(start1, goal1)

        def body(s, _):
            s = env.step(s, act(flat_obs(s.obs)))
            return s, s.data.qpos

        s, qpos = jax.lax.scan(body, s0, None, length=steps)
        return jnp.concatenate([s0.data.qpos[None], qpos]), s.info["is_success"]

    path, success = jax.device_get(jax.jit(jax.vmap(one))(jnp.asarray(start), jnp.asarray(goal)))
    path, goal32 = np.asarray(path, np.float64), np.asarray(goal, np.float32).astype(np.float64)
    return [{"path": path[i], "success": float(success[i]), "distance": float(np.linalg.norm(path[i, -1] - goal32[i])),
             "first_success_step": first_within(path[i], goal32[i])} for i in range(len(path))]


def env_outcome(maze: str, episode: dict, goal) -> dict:
    """One env's outcome of an episode: the last step's success, the final distance to the goal, the first step
    within its radius, the cell the ball ended in and the fewest cells of path to the goal's cell it came to."""
    out = {k: episode[k] for k in ("success", "distance", "first_success_step")}
    out.update(end_cell=list(mp.cell_of(episode["path"][-1], maze)),
               closest_path_cells=mp.closest_path_cells(maze, episode["path"], goal))
    return out


def episode_rows(maze: str, orig: Sequence[dict], ours: Sequence[dict], seed: int) -> List[dict]:
    """failures.json's row of each episode: its reset seed, start, goal, their cells and path length, and each env's
    outcome (`outcome`)."""
    rows = []
    for i, (o, u) in enumerate(zip(orig, ours)):
        outcome = lambda e: env_outcome(maze, e, o["goal"])  # noqa: E731
        rows.append({"episode": i, "reset_seed": seed + i, "start": o["start"].tolist(), "goal": o["goal"].tolist(),
                     "start_cell": list(mp.cell_of(o["start"], maze)), "goal_cell": list(mp.cell_of(o["goal"], maze)),
                     "path_cells": mp.path_cells(maze, o["start"], o["goal"]),
                     "original": outcome(o), "ours": outcome(u)})
    return rows


def env_rows(rows: Sequence[dict], which: str) -> List[dict]:
    """The rows with `which` env's ("original" or "ours") outcome at the top level, as `maze_paths` counts them."""
    return [dict(path_cells=r["path_cells"], goal_cell=r["goal_cell"], **r[which]) for r in rows]


# ------------------------------------------------------------------------------------------ pictures
def draw_maze(ax, maze: str) -> None:
    """The map from above: wall cells as grey squares, x and y in the env's coordinates, equal scales."""
    from matplotlib.patches import Rectangle

    lay = mp.maze_layout(maze)
    h, w = lay.shape
    for x, y in lay.wall_boxes:
        ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1.0, 1.0, facecolor="0.55", edgecolor="0.4", lw=0.5))
    ax.set_xlim(-w / 2, w / 2)
    ax.set_ylim(-h / 2, h / 2)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def draw_path(ax, path: np.ndarray, goal, color, label: Optional[str] = None, style: str = "-",
              lw: float = 1.0) -> None:
    """One episode: its path, start (o), end (x) and goal (*, with the success radius dotted)."""
    from matplotlib.patches import Circle

    ax.plot(path[:, 0], path[:, 1], style, color=color, lw=lw, alpha=0.85 if lw <= 1 else 0.45, label=label)
    ax.plot(*path[0], "o", color=color, ms=4)
    ax.plot(*path[-1], "x", color=color, ms=5 + lw)
    ax.plot(*goal, "*", color=color, ms=9, mec="k", mew=0.4)
    ax.add_patch(Circle(tuple(goal), GOAL_RADIUS, fill=False, ls=":", color=color, lw=0.8))


def draw_goal_cells(ax, maze: str, cells: Sequence[dict]) -> None:
    """Each goal cell coloured by its success rate (red 0 to green 1), with successes / episodes written in it."""
    import matplotlib

    from matplotlib.patches import Rectangle

    cmap = matplotlib.colormaps["RdYlGn"]
    lay = mp.maze_layout(maze)
    for c in cells:
        x, y = lay.cell_xy(*c["goal_cell"])
        ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1.0, 1.0, facecolor=cmap(c["success"]), edgecolor="w", lw=0.5))
        ax.text(x, y, f"{round(c['success'] * c['episodes'])}/{c['episodes']}", ha="center", va="center", fontsize=6)


def figure(ncols: int, size: float):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, ncols, figsize=(size * ncols, size), squeeze=False)
    return fig, list(axes[0])


def write_overview(path: Path, maze: str, env_name: str, orig: Sequence[dict], failed: Sequence[int],
                   cells: Sequence[dict]) -> None:
    """failures.png: every failed path on the map (left), success per goal cell (right)."""
    import matplotlib.pyplot as plt

    fig, (ax, ax_cells) = figure(2, 4.2)
    for ax_ in (ax, ax_cells):
        draw_maze(ax_, maze)
    colors = plt.colormaps["tab20"]
    for k, i in enumerate(failed):
        draw_path(ax, orig[i]["path"], orig[i]["goal"], colors(k % 20))
    draw_goal_cells(ax_cells, maze, cells)
    n = len(orig)
    ax.set_title(f"{len(failed)} of {n} episodes failed in the original (o start, x end, * goal)", fontsize=8)
    ax_cells.set_title("success by goal cell (successes / episodes)", fontsize=8)
    fig.suptitle(f"{env_name}, original env, {n} episodes", fontsize=9)
    fig.tight_layout()
    save_png_atomic(fig, path)
    plt.close(fig)


def write_episode(path: Path, maze: str, env_name: str, row: dict, orig_path, our_path) -> None:
    """failure_<i>.png: one episode's path in the original (wide, solid) and in ours (thin, dashed, on top), from the
    same start."""
    import matplotlib.pyplot as plt

    fig, (ax,) = figure(1, 4.2)
    draw_maze(ax, maze)
    goal = np.asarray(row["goal"])
    for p, name, color, style, lw in ((orig_path, "original", "C3", "-", 3.0), (our_path, "ours", "C0", "--", 1.0)):
        e = row[name]
        draw_path(ax, p, goal, color, f"{name}: {'success' if e['success'] > 0.5 else 'fail'}, "
                                      f"{e['distance']:.2f} from the goal", style, lw)
    ax.legend(fontsize=6, loc="lower left")
    ax.set_title(f"{env_name}, episode {row['episode']} (reset seed {row['reset_seed']}): "
                 f"{row['path_cells']} cells of path", fontsize=8)
    fig.tight_layout()
    save_png_atomic(fig, path)
    plt.close(fig)


def write_success_figure(path: Path, env_name: str, tables: dict) -> None:
    """success_by_path_length.png: success against the shortest path in cells, one line per env, with the
    standard error sqrt(p (1 - p) / n) and each length's episode count."""
    import matplotlib.pyplot as plt

    fig, (ax,) = figure(1, 4.2)
    fig.set_size_inches(6.0, 3.6)
    styles = {"original": dict(color="C3", lw=3.0, alpha=0.5, marker="o", ms=6),
              "ours": dict(color="C0", lw=1.0, ls="--", marker="s", ms=3)}
    for name, table in tables.items():
        n = np.array([t["episodes"] for t in table])
        p = np.array([t["success"] for t in table])
        ax.errorbar([t["path_cells"] for t in table], p, yerr=np.sqrt(p * (1 - p) / n), capsize=2, label=name,
                    **styles[name])
    for t in tables["original"]:
        ax.annotate(str(t["episodes"]), (t["path_cells"], 0.02), ha="center", fontsize=6, color="0.3")
    ax.set_xlabel("shortest path from start to goal (cells); numbers: episodes")
    ax.set_ylabel("success (last step)")
    ax.set_ylim(0, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"{env_name}: success by path length, the same start states in both envs", fontsize=8)
    fig.tight_layout()
    save_png_atomic(fig, path)
    plt.close(fig)


# ------------------------------------------------------------------------------------------ the whole
def paired_episodes(policy, env, env_name: str, episodes: int, seed: int):
    """(original episodes, ours from the same start states, failures.json's rows): steps 1-2 of the module
    docstring."""
    from tqc_jax.run.policy import jax_policy

    maze = maze_task(env_name)
    orig = original_episodes(policy, env_name, episodes, seed)
    start, goal = (np.stack([o[k] for o in orig]) for k in ("start", "goal"))
    ours = our_episodes(env, jax_policy(policy), start, goal, len(orig[0]["path"]) - 1)
    return orig, ours, episode_rows(maze, orig, ours, seed)


def maze_failure_pictures(policy, env_name: str, out_dir: Path, episodes: int = 100, count: int = 4, seed: int = 0,
                          env=None) -> dict:
    """Runs the paired episodes and draws the failures in `out_dir` (module docstring). `env`: our env of
    `env_name` if the caller has built it already. Returns (and writes as failures.json) the summary."""
    import envs
    from tqc_jax.analysis.evaluation import gym_id

    maze = maze_task(env_name)
    env = envs.make(env_name) if env is None else env
    orig, ours, rows = paired_episodes(policy, env, env_name, episodes, seed)
    failed = [r["episode"] for r in rows if r["original"]["success"] < 0.5]
    tables = {name: mp.by_path_length(env_rows(rows, name)) for name in ("original", "ours")}
    cells = mp.by_goal_cell(env_rows(rows, "original"))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figures = {"overview": str(out_dir / "failures.png"),
               "success_by_path_length": str(out_dir / "success_by_path_length.png")}
    write_overview(Path(figures["overview"]), maze, env_name, orig, failed, cells)
    write_success_figure(Path(figures["success_by_path_length"]), env_name, tables)
    drawn = []
    for i in failed[:count]:
        png = out_dir / f"failure_{i}.png"
        write_episode(png, maze, env_name, rows[i], orig[i]["path"], ours[i]["path"])
        drawn.append({"episode": i, "png": str(png)})
    summary = {"env": env_name, "original_env": gym_id(env_name), "episodes": episodes, "seed": seed,
               "policy": str(getattr(policy, "path", "")), "ours": {"env": env_name, "physics": getattr(env, "physics", None)},
               "original_success": float(np.mean([r["original"]["success"] for r in rows])),
               "ours_success": float(np.mean([r["ours"]["success"] for r in rows])),
               "failed_in_original": failed,
               "failed_in_ours": [r["episode"] for r in rows if r["ours"]["success"] < 0.5],
               "figures": figures, "drawn": drawn, "by_path_length": tables, "by_goal_cell": cells, "per_episode": rows}
    atomic_write_text(out_dir / "failures.json", json.dumps(summary, indent=1) + "\n")
    return summary
