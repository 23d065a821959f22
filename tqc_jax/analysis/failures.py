"""Why a trained Fetch policy fails in the original env, in pictures (`scripts/evaluate.py --failures DIR`; the
PointMaze envs' are drawn from the map by `maze_failures`, `failure_family` says which module an env takes).

For `episodes` start states drawn by our MJX env (`sample_reset`: the object's xy and the goal, as the
original's ``_reset_sim`` and ``_sample_goal`` draw them), the policy runs closed-loop from each state twice:

* in the original ``Fetch<Task>[Dense]-v4`` (C MuJoCo, float64, the exported actor in NumPy), the state loaded
  as the fidelity tests load it (`envs.fetch.original.load_state`);
* in our MJX env, from ``reset_to`` of the same state (all episodes in one jitted, vmapped scan).

An episode fails where ``is_success`` is 0 at its last step, as the evaluations count it. For the first `count`
episodes that fail in the original it writes

* ``failure_<i>.png``: a strip of `frames` frames spread over the episode, the original above and MJX below;
* ``failure_<i>.gif``: the whole episode, the original on the left and MJX on the right;

both drawn by MuJoCo's renderer from Gymnasium-Robotics' Fetch camera, the goal as the original draws it (its
``target0`` site), each env in its own model (ours is what MJX simulates: the same XML with our physics edits).
``failures.json`` gives every episode's start state, success and final goal distance in each env, and which
were drawn. Rendering needs an OpenGL context: ``MUJOCO_GL=egl`` (an NVIDIA driver, or Mesa's EGL on a CPU) or
``MUJOCO_GL=osmesa``; without one, `check_renderer` raises before any episode runs.

May import: `tqc_jax.run`, `tqc_jax.core`, `envs`; nothing here is used by training.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, List, Tuple

import numpy as np

from tqc_jax.analysis.maze_paths import maze_of
from tqc_platform.errors import InputError
from tqc_platform.files import atomic_write_text, save_gif_atomic, save_png_atomic

# Gymnasium-Robotics' Fetch camera (gymnasium_robotics/envs/fetch/fetch_env.py, DEFAULT_CAMERA_CONFIG).
CAMERA = {"distance": 2.5, "azimuth": 132.0, "elevation": -14.0, "lookat": (1.3, 0.75, 0.55)}
TARGET_SITE = "target0"


class FailuresError(InputError):
    """Bad input to `--failures`: one line, exit status 2."""


@dataclass(frozen=True)
class Episodes:
    """Paired episodes from the same start states: qpos along each (n, T + 1, nq) and the outcomes (n,)."""

    goal: np.ndarray
    object_xy: np.ndarray
    orig_qpos: np.ndarray
    mjx_qpos: np.ndarray
    orig_success: np.ndarray
    mjx_success: np.ndarray
    orig_distance: np.ndarray
    mjx_distance: np.ndarray


FETCH_NAMES = r"Fetch(Reach|Push|Slide|PickAndPlace)(Dense)?"


def failure_family(env_name: str) -> str:
    """Which module draws `env_name`'s failures: "fetch" (`failure_pictures` here) or "point_maze"
    (`maze_failures.maze_failure_pictures`); `FailuresError` naming both families for any other env."""
    if re.fullmatch(FETCH_NAMES, env_name or ""):
        return "fetch"
    if maze_of(env_name) is not None:
        return "point_maze"
    raise FailuresError(f"--failures: pictures of failed episodes are drawn for the Fetch envs (FetchReach, FetchPush, "
                        f"FetchSlide, FetchPickAndPlace) and the PointMaze envs (PointMaze_UMaze, _Open, _Medium, "
                        f"_Large), sparse or Dense, got {env_name!r}")


def fetch_task(env_name: str) -> Tuple[str, bool]:
    """("Push", False) for "FetchPush", ("Push", True) for "FetchPushDense"; `FailuresError` for other envs."""
    m = re.fullmatch(FETCH_NAMES, env_name or "")
    if m is None:
        raise FailuresError(f"--failures: these pictures (MuJoCo frames) are drawn for the Fetch envs only "
                            f"(FetchReach, FetchPush, FetchSlide, FetchPickAndPlace and their Dense variants), "
                            f"got {env_name!r}")
    return m.group(1), m.group(2) is not None


def check_renderer(width: int, height: int):
    """A MuJoCo renderer of the given size on a throwaway model, or `FailuresError` saying how to get a GL context."""
    import mujoco

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='0.1'/></worldbody></mujoco>")
    try:
        r = mujoco.Renderer(model, height=height, width=width)
    except Exception as e:  # noqa: BLE001 - any GL failure: one line
        first = str(e).splitlines()[0] if str(e) else ""
        raise FailuresError(f"--failures needs an OpenGL context for MuJoCo's renderer ({type(e).__name__}: {first}); "
                            "set MUJOCO_GL=egl (an NVIDIA driver, or Mesa's EGL on a CPU) or MUJOCO_GL=osmesa "
                            "(libOSMesa)") from None
    r.close()


def start_states(env, key, n: int):
    """(object xy (n, 2), goal (n, 3)) drawn by the env's own reset rule, one key per episode."""
    import jax

    xy, goal = jax.jit(jax.vmap(env.sample_reset))(jax.random.split(key, n))
    return np.asarray(xy), np.asarray(goal)


def mjx_episodes(env, act: Callable, xy: np.ndarray, goal: np.ndarray, steps: int, batch: int = 50):
    """Closed-loop MJX episodes from ``reset_to(xy, goal)``: qpos (n, steps + 1, nq), success and final goal
    distance (n,), and the start states' qvel (n, nv). One compiled program runs them `batch` at a time (the
    last batch padded with its last row)."""
    import jax
    import jax.numpy as jnp

    from tqc_jax.core.obs import flat_obs

    def one(xy1, goal1):
        s0 = env.reset_to(xy1, goal1)

        def body(s, _):
            s = env.step(s, act(flat_obs(s.obs)))
            return s, s.data.qpos

        s, qpos = jax.lax.scan(body, s0, None, length=steps)
        dist = jnp.linalg.norm(s.obs["achieved_goal"] - s.obs["desired_goal"])
        return jnp.concatenate([s0.data.qpos[None], qpos]), s.info["is_success"], dist, s0.data.qvel

    run = jax.jit(jax.vmap(one))
    n = len(xy)
    size = min(batch, n)
    pad = -n % size
    xy, goal = (np.concatenate([a, np.repeat(a[-1:], pad, 0)]) for a in (xy, goal))
    parts = [jax.device_get(run(jnp.asarray(xy[i:i + size]), jnp.asarray(goal[i:i + size])))
             for i in range(0, n + pad, size)]
    return tuple(np.concatenate([p[k] for p in parts])[:n].astype(np.float64) for k in range(4))


def orig_episode(orig, policy, qpos0, qvel0, goal, steps: int):
    """One closed-loop episode of the original from a given state: qpos (steps + 1, nq), success, distance."""
    from envs.fetch.original import load_state
    from tqc_jax.run.policy import rescale_action

    obs = load_state(orig, qpos0, qvel0, goal)
    low, high = orig.action_space.low, orig.action_space.high
    qpos, info = [orig.data.qpos.copy()], {}
    for _ in range(steps):
        obs, _, _, _, info = orig.step(rescale_action(policy(obs), low, high).astype(np.float32))
        qpos.append(orig.data.qpos.copy())
    dist = float(np.linalg.norm(obs["achieved_goal"] - obs["desired_goal"]))
    return np.array(qpos), float(info.get("is_success", 0.0)), dist


def paired_episodes(policy, env, env_name: str, episodes: int, seed: int) -> Episodes:
    """`episodes` start states of `env` (our MJX `env_name`), each run in the original and in MJX (see the module
    docstring)."""
    import jax

    import envs
    from envs.fetch.original import original_env
    from tqc_jax.run.policy import jax_policy

    task, dense = fetch_task(env_name)
    steps = int(envs.TimeLimit(env).episode_length)
    xy, goal = start_states(env, jax.random.PRNGKey(seed), episodes)
    mjx_qpos, mjx_success, mjx_dist, qvel0 = mjx_episodes(env, jax_policy(policy), xy, goal, steps)
    orig = original_env(task, dense)
    runs = [orig_episode(orig, policy, mjx_qpos[i, 0], qvel0[i], goal[i], steps) for i in range(episodes)]
    orig.close()
    return Episodes(goal=goal.astype(np.float64), object_xy=xy.astype(np.float64),
                    orig_qpos=np.stack([r[0] for r in runs]), mjx_qpos=mjx_qpos,
                    orig_success=np.array([r[1] for r in runs]), mjx_success=mjx_success,
                    orig_distance=np.array([r[2] for r in runs]), mjx_distance=mjx_dist)


class SceneRenderer:
    """Frames of one model at given qpos, from the Fetch camera, with the goal site where the original puts it."""

    def __init__(self, model, width: int, height: int):
        import mujoco

        self._mj = mujoco
        self.model = model
        self.data = mujoco.MjData(model)
        self.renderer = mujoco.Renderer(model, height=height, width=width)
        self.camera = mujoco.MjvCamera()
        self.camera.distance, self.camera.azimuth, self.camera.elevation = (
            CAMERA["distance"], CAMERA["azimuth"], CAMERA["elevation"])
        self.camera.lookat[:] = CAMERA["lookat"]
        self.target = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, TARGET_SITE)

    def frame(self, qpos, goal) -> np.ndarray:
        mj, m, d = self._mj, self.model, self.data
        d.qpos[:] = qpos
        mj.mj_forward(m, d)
        if self.target >= 0:  # the original's _render_callback: the goal, less the first site's offset
            m.site_pos[self.target] = goal - (d.site_xpos[0] - m.site_pos[0])
            mj.mj_forward(m, d)
        self.renderer.update_scene(d, camera=self.camera)
        return self.renderer.render().copy()

    def close(self) -> None:
        self.renderer.close()


def frame_steps(steps: int, frames: int) -> List[int]:
    """`frames` env steps spread evenly over 0..steps, both ends included (fewer when the episode is shorter)."""
    return sorted({int(round(x)) for x in np.linspace(0, steps, max(min(frames, steps + 1), 1))})


def write_strip(path: Path, orig_frames, mjx_frames, ts, labels: Tuple[str, str], title: str) -> None:
    """Two rows of frames at env steps `ts`: the original above, MJX below; `labels` (one per row) and `title`
    above them."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(ts)
    fig, axes = plt.subplots(2, n, figsize=(1.9 * n, 3.9), squeeze=False)
    for row, (frames, name) in enumerate(((orig_frames, "original"), (mjx_frames, "MJX"))):
        for j, (t, img) in enumerate(zip(ts, frames)):
            ax = axes[row][j]
            ax.imshow(img)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_title(f"{name}, t = {t}", fontsize=7)
    fig.suptitle(f"{title}\n{labels[0]}\n{labels[1]}", fontsize=8)
    fig.tight_layout()
    save_png_atomic(fig, path)
    plt.close(fig)


def _outcome(success: float, dist: float) -> str:
    return f"{'success' if success > 0.5 else 'fail'}, {100 * dist:.1f} cm from the goal"


def draw(ep: Episodes, i: int, env_name: str, out_dir: Path, renderers, frames: int) -> dict:
    """failure_<i>.png and .gif of episode `i`; returns their paths."""
    orig_r, mjx_r = renderers
    goal = ep.goal[i]
    orig_all = [orig_r.frame(q, goal) for q in ep.orig_qpos[i]]
    mjx_all = [mjx_r.frame(q, goal) for q in ep.mjx_qpos[i]]
    ts = frame_steps(len(orig_all) - 1, frames)
    labels = (f"original: {_outcome(ep.orig_success[i], ep.orig_distance[i])}",
              f"MJX: {_outcome(ep.mjx_success[i], ep.mjx_distance[i])}")
    png, gif = out_dir / f"failure_{i}.png", out_dir / f"failure_{i}.gif"
    write_strip(png, [orig_all[t] for t in ts], [mjx_all[t] for t in ts], ts, labels,
                f"{env_name}, episode {i}: goal {np.round(goal, 3).tolist()}")
    save_gif_atomic([np.concatenate([a, b], axis=1) for a, b in zip(orig_all, mjx_all)], gif)
    return {"episode": i, "png": str(png), "gif": str(gif)}


def failure_pictures(policy, env_name: str, out_dir: Path, episodes: int = 100, count: int = 4, seed: int = 0,
                     frames: int = 8, width: int = 240, height: int = 180, env=None) -> dict:
    """Runs the paired episodes and draws up to `count` original-env failures in `out_dir` (module docstring).
    `env`: our MJX env of `env_name` if the caller has built it already. Returns (and writes as failures.json)
    the summary."""
    import envs
    from envs.fetch import model as fm

    task, _ = fetch_task(env_name)
    check_renderer(width, height)
    env = envs.make(env_name) if env is None else env
    ep = paired_episodes(policy, env, env_name, episodes, seed)
    failed = [int(i) for i in np.nonzero(ep.orig_success < 0.5)[0]]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    drawn = []
    if failed[:count]:
        renderers = (SceneRenderer(fm.original_model(task), width, height),
                     SceneRenderer(env.mj_model, width, height))
        try:
            drawn = [draw(ep, i, env_name, out_dir, renderers, frames) for i in failed[:count]]
        finally:
            for r in renderers:
                r.close()
    summary = {
        "env": env_name, "episodes": episodes, "seed": seed, "policy": str(getattr(policy, "path", "")),
        "original_success": float(ep.orig_success.mean()), "mjx_success": float(ep.mjx_success.mean()),
        "failed_in_original": failed, "failed_in_mjx": [int(i) for i in np.nonzero(ep.mjx_success < 0.5)[0]],
        "drawn": drawn,
        "per_episode": [{"object_xy": ep.object_xy[i].tolist(), "goal": ep.goal[i].tolist(),
                         "original": {"success": float(ep.orig_success[i]), "distance": float(ep.orig_distance[i])},
                         "mjx": {"success": float(ep.mjx_success[i]), "distance": float(ep.mjx_distance[i])}}
                        for i in range(episodes)],
    }
    atomic_write_text(out_dir / "failures.json", json.dumps(summary, indent=1) + "\n")
    return summary
