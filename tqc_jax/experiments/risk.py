"""Risk-aware TQC on RiskyPointMaze (envs/risky_maze.py): evaluation of exported policies over many episodes
(mean and CVaR of the episode return, the rate of the costly gust, the route taken) and a figure of the routes.

`scripts/risk_experiment.py` trains the cells (`scripts/train.py --num-seeds K --agent.risk-alpha A`) and calls
`evaluate_policy` for every seed's exported policy; docs/EXPERIMENTS.md ("Risk-aware TQC") has the results.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Dict, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

import envs
from envs.risky_maze import ENTRANCE_X, GOAL, GOAL_THRESHOLD, START, WINDY_X, WINDY_Y_MAX, route
from tqc_jax.training import evaluation
from tqc_jax.run.logger import save_png_atomic
from tqc_jax.run.stats import mean_std


def empirical_cvar(x, alpha: float) -> float:
    """Mean of the smallest max(1, round(alpha * n)) values of `x` (the lower alpha tail of a sample)."""
    x = np.sort(np.asarray(x, np.float64).reshape(-1))
    if x.size == 0 or not 0.0 < alpha <= 1.0:
        raise ValueError(f"empirical_cvar wants a non-empty sample and alpha in (0, 1], got {x.size} values and {alpha!r}")
    return float(np.mean(x[: max(1, round(alpha * x.size))]))


def rollout(env: envs.TimeLimit, act: Callable[[jax.Array], jax.Array], key: jax.Array, n: int) -> Dict[str, jax.Array]:
    """`n` episodes of the time-limited RiskyPointMaze `env` with `act(obs) -> action`, in one `lax.scan`.

    Per episode: return, length, and the last step's gust / is_success / visited_* flags; per step: the ball's
    position `xy` (T + 1, n, 2), NaN after the episode's end (row 0 is the reset position)."""
    state = jax.vmap(env.reset)(jax.random.split(key, n))
    zeros = jnp.zeros((n,), jnp.float32)
    flags = ("gust", "visited_windy", "visited_top")

    def record(acc, step):
        sums, last = acc
        last = {k: jnp.where(step.ending, step.next.info[k], last[k]) for k in flags}
        xy = jnp.where(step.alive[:, None] > 0, step.next.obs[:, :2], jnp.nan)
        return (evaluation.episode_sums(sums, step), last), xy

    ((ret, length, success), last), xy, _ = evaluation.rollout(
        jax.vmap(env.step), state, lambda s, t, x: (act(s.obs), None), record,
        ((zeros, zeros, zeros), {k: zeros for k in flags}), env.episode_length)
    out = {"return": ret, "length": length, "is_success": success,
           "xy": jnp.concatenate([state.obs[None, :, :2], xy], axis=0)}
    out.update(last)
    return out


def waypoint_policy(way: str) -> Callable[[jax.Array], jax.Array]:
    """A scripted reference controller for `rollout`: a PD pull towards G (the short way), or for the long way
    towards the top-left cell until the ball is in the top corridor (y >= 0.6), then the top-right cell until
    x >= 1.6, then G. A function of the observation alone."""
    if way not in ("short", "long"):
        raise ValueError(f"waypoint_policy: way must be 'short' or 'long', got {way!r}")
    goal = jnp.asarray(GOAL, jnp.float32)

    def act(obs):
        p, v = obs[..., :2], obs[..., 2:]
        if way == "short":
            target = jnp.broadcast_to(goal, p.shape)
        else:
            top_left, top_right = jnp.array([-2.0, 1.0]), jnp.array([2.0, 1.0])
            x, y = p[..., :1], p[..., 1:]
            target = jnp.where(x >= 1.6, goal, jnp.where(y >= 0.6, top_right, top_left))
        return jnp.clip(3.0 * (target - p) - 0.35 * v, -1.0, 1.0)

    return act


def evaluate_act(act: Callable[[jax.Array], jax.Array], env_name: str = "RiskyPointMaze", episodes: int = 1000,
                 seed: int = 0, batch: int = 1000, cvar_alpha: float = 0.1) -> Dict[str, object]:
    """`evaluate_policy` for any jax `act(obs) -> action` (e.g. `waypoint_policy`)."""
    env = envs.TimeLimit(envs.make(env_name, random_start_prob=0.0))  # every episode from S
    size = min(batch, episodes)
    run = jax.jit(lambda k: rollout(env, act, k, size))
    parts = [jax.device_get(run(jax.random.fold_in(jax.random.PRNGKey(seed), i))) for i in range(-(-episodes // size))]
    cat = {k: np.concatenate([p[k] for p in parts])[:episodes] for k in parts[0] if k != "xy"}
    routes = route(cat["visited_windy"], cat["visited_top"])
    ret = cat["return"]
    stats = {
        "env": env_name,
        "episodes": int(episodes),
        "return_mean": float(np.mean(ret)),
        "return_std": float(np.std(ret)),
        f"return_cvar{round(100 * cvar_alpha)}": empirical_cvar(ret, cvar_alpha),
        "gust_rate": float(np.mean(cat["gust"])),
        "success_rate": float(np.mean(cat["is_success"])),
        "length_mean": float(np.mean(cat["length"])),
        "route_fractions": {r: float(np.mean(routes == r)) for r in ("short", "long", "both", "none")},
    }
    return {"stats": stats, "xy": parts[0]["xy"], "gust": parts[0]["gust"]}


def evaluate_policy(policy_dir: Path, episodes: int = 1000, seed: int = 0, batch: int = 1000,
                    cvar_alpha: float = 0.1) -> Dict[str, object]:
    """Deterministic evaluation of an exported policy on RiskyPointMaze, every episode from the start S (env
    randomness: the start noise and the gusts).

    Returns the summary statistics and, under "xy", the trajectories of the first batch (for the figure)."""
    from tqc_jax.run.policy import jax_policy
    from tqc_jax.run.policy import load_policy

    policy = load_policy(policy_dir)
    out = evaluate_act(jax_policy(policy), policy.config.get("env"), episodes, seed, batch, cvar_alpha)
    out["stats"] = dict(policy=str(policy_dir), **out["stats"])
    return out


def summarize(per_seed: Sequence[Mapping[str, object]]) -> Dict[str, Dict[str, float]]:
    """Mean ± (population) std over seeds of every scalar statistic (route fractions as route_<name>)."""
    rows = []
    for s in per_seed:
        row = {k: v for k, v in s.items() if isinstance(v, (int, float)) and k != "episodes"}
        row.update({f"route_{r}": f for r, f in s["route_fractions"].items()})
        rows.append(row)
    return {k: mean_std([r[k] for r in rows]) for k in rows[0]}


# ------------------------------------------------------------------------------------------------ figure
def draw_maze(ax, env) -> None:
    """Walls, the windy zone (dashed: its entrance, where gusts are drawn), start and goal of RiskyPointMaze on a
    matplotlib axis (x right, y up)."""
    from matplotlib.patches import Circle, Rectangle

    lay = env.unwrapped.layout
    for x, y in lay.wall_boxes:
        ax.add_patch(Rectangle((x - 0.5, y - 0.5), 1.0, 1.0, color="0.35", linewidth=0))
    ax.add_patch(Rectangle((WINDY_X[0], WINDY_Y_MAX - 1.0), WINDY_X[1] - WINDY_X[0], 1.0, color="tab:cyan", alpha=0.25,
                           linewidth=0, label="windy zone"))
    ax.plot([ENTRANCE_X, ENTRANCE_X], [WINDY_Y_MAX - 1.0, WINDY_Y_MAX], color="tab:cyan", linestyle="--", linewidth=1.5)
    ax.add_patch(Circle(GOAL, GOAL_THRESHOLD, color="tab:green", alpha=0.3, linewidth=0))
    ax.plot(*START, marker="s", color="k", markersize=5)
    ax.text(START[0] - 0.3, START[1] - 0.35, "S", fontsize=9)
    ax.text(GOAL[0] + 0.15, GOAL[1] - 0.35, "G", fontsize=9)
    h, w = lay.shape
    ax.set_xlim(-w / 2, w / 2)
    ax.set_ylim(-h / 2, h / 2)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def plot_routes(panels: Mapping[str, Sequence[Mapping[str, np.ndarray]]], env, path: Path, per_seed: int = 8) -> Path:
    """One panel per label (risk level); in each, `per_seed` trajectories of every seed (one colour per seed),
    a red x where a gust ended the episode. `panels`: label -> list over seeds of {"xy" (T+1, n, 2), "gust" (n,)}
    and optionally "seed" (the legend's label; default the position in the list)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.2 * len(panels), 3.4), dpi=110)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    colours = ("tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:pink")
    for ax, (label, seeds) in zip(axes, panels.items()):
        draw_maze(ax, env)
        for i, s in enumerate(seeds):
            xy, gust = np.asarray(s["xy"]), np.asarray(s["gust"])
            for e in range(min(per_seed, xy.shape[1])):
                path_e = xy[:, e][np.isfinite(xy[:, e, 0])]
                ax.plot(path_e[:, 0], path_e[:, 1], color=colours[i % len(colours)], linewidth=0.9, alpha=0.8,
                        label=f"seed {s.get('seed', i)}" if e == 0 else None)
                if gust[e] > 0:
                    ax.plot(path_e[-1, 0], path_e[-1, 1], marker="x", color="red", markersize=7, mew=2)
        ax.set_title(label, fontsize=9)
    axes[0].legend(fontsize=7, loc="center", ncol=2, framealpha=0.8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_png_atomic(fig, path)
