"""Evaluating an exported policy (`tqc_jax.run.policy`), as `scripts/evaluate.py` (`tqc_jax.cli.evaluate`) and
`benchmarks/gpu/campaign.py` both do:

* `evaluate_mjx`: in our MJX env, the episodes in parallel batches on the device (one compiled function,
  `tqc_jax.training.evaluation.rollout_episodes`, the training loop's evaluation);
* `evaluate_gym`: in the original Gymnasium(-Robotics) env (C MuJoCo, `GYM_IDS`), one episode after another
  through `tqc_jax.run.policy.run_episode`, optionally with a video of the first episodes (`write_video`).

Both return one dict: ``return_mean``, ``return_std``, ``length_mean``, for a goal env ``success_rate`` and its
standard error ``success_stderr`` (`episode_stats`), and ``backend``, ``env``, ``episodes``, ``policy``. A policy
whose spaces do not fit the env, or an env without an original, is an `EvalError` (one line) before any episode.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Optional

import numpy as np

from tqc_platform.errors import InputValueError

# Our env name -> the original Gymnasium(-Robotics) id used by evaluate_gym.
GYM_IDS = {f"Fetch{t}{d}": f"Fetch{t}{d}-v4" for t in ("Reach", "Push", "Slide", "PickAndPlace") for d in ("", "Dense")}
GYM_IDS.update({f"PointMaze_{m}{d}": f"PointMaze_{m}{d}-v3" for m in ("UMaze", "Open", "Medium", "Large") for d in ("", "Dense")})
GYM_IDS.update({"inverted_pendulum": "InvertedPendulum-v5", "inverted_double_pendulum": "InvertedDoublePendulum-v5",
                "halfcheetah": "HalfCheetah-v5", "hopper": "Hopper-v5", "walker2d": "Walker2d-v5", "ant": "Ant-v5",
                "humanoid": "Humanoid-v5", "reacher": "Reacher-v5", "pusher": "Pusher-v5", "swimmer": "Swimmer-v5"})


class EvalError(InputValueError):
    """Bad input to an evaluation (an env without an original, a policy that does not fit the env, a video that
    cannot be written): one line naming it (exit status 2 from `scripts/evaluate.py`)."""


def gym_id(env_name: str) -> str:
    """The original Gymnasium id of our env `env_name`; `EvalError` listing the known ones otherwise."""
    if env_name not in GYM_IDS:
        raise EvalError(f"--backend gym: no original Gymnasium env is known for {env_name!r}; known: "
                        f"{', '.join(sorted(GYM_IDS))}")
    return GYM_IDS[env_name]


def env_name_for(name: Optional[str], backend: str) -> Optional[str]:
    """`name` (an env name, or the env an export names) as `backend` takes it: for "gym", a Gymnasium id of
    `GYM_IDS` (what a policy trained on the host-env path records) mapped back to our name; else unchanged."""
    if backend == "gym" and name in GYM_IDS.values():
        return next(k for k, v in GYM_IDS.items() if v == name)
    return name


# ------------------------------------------------------------------------------------------ mjx
def check_env_spaces(policy, env, env_name: str) -> None:
    """Raises `EvalError` unless `env`'s observations (the keys and sizes the policy reads) and action size are
    the policy's: the MJX counterpart of `tqc_jax.run.policy.check_spaces`."""
    import jax

    obs = jax.eval_shape(env.reset, jax.random.PRNGKey(0)).obs
    trained = policy.config.get("env")
    where = f"--env {env_name}" + (f" (the policy was trained on {trained})" if trained and trained != env_name else "")
    if policy.is_goal:
        if not isinstance(obs, dict):
            raise EvalError(f"{where}: the policy takes goal observations {policy.layout['keys']}, the env's are flat "
                            f"({tuple(obs.shape)})")
        for key, size in zip(policy.layout["keys"], policy.layout["sizes"]):
            if key not in obs:
                raise EvalError(f"{where}: the env's observations lack {key!r} (has {sorted(obs)})")
            if tuple(obs[key].shape) != (size,):
                raise EvalError(f"{where}: observation {key!r} has shape {tuple(obs[key].shape)}, the policy expects ({size},)")
    elif isinstance(obs, dict):
        raise EvalError(f"{where}: the policy takes flat observations of size {policy.obs_size}, the env's are goal "
                        f"observations {sorted(obs)}")
    elif tuple(obs.shape) != (policy.obs_size,):
        raise EvalError(f"{where}: observations have shape {tuple(obs.shape)}, the policy expects ({policy.obs_size},)")
    if int(env.action_size) != policy.action_size:
        raise EvalError(f"{where}: the env takes {int(env.action_size)} action(s), the policy gives {policy.action_size}")


def evaluate_mjx(policy, env_name: str, episodes: int = 100, seed: int = 0, batch: int = 250,
                 physics: str = "default") -> dict:
    """`episodes` deterministic episodes of `policy` in our MJX env `env_name` (with its time limit) under the solver
    options `physics` (`TrainConfig.physics`), in batches of at most `batch` envs; batch i starts from
    `fold_in(PRNGKey(seed), i)`."""
    import jax

    import envs
    from tqc_jax.run.policy import jax_policy
    from tqc_jax.training.evaluation import rollout_episodes

    env = envs.TimeLimit(envs.make(env_name, **({} if physics == "default" else {"physics": physics})))
    check_env_spaces(policy, env, env_name)
    fn = jax_policy(policy)

    size = min(batch, episodes)
    run = jax.jit(lambda key: rollout_episodes(env, fn, key, size))
    parts = [jax.device_get(run(jax.random.fold_in(jax.random.PRNGKey(seed), i)))
             for i in range(math.ceil(episodes / size))]
    ret, length, success = (np.concatenate([p[k] for p in parts])[:episodes] for k in ("return", "length", "success"))
    out = episode_stats(ret, length, success if env.is_goal_env else None)
    out.update(backend="mjx", env=env_name, episodes=episodes, physics=physics, policy=str(policy.path))
    return out


# ------------------------------------------------------------------------------------------ gym
def make_gym(env_name: str, render: bool = False, width: int = 480, height: int = 360):
    """The original Gymnasium env of `env_name` (Gymnasium-Robotics' envs registered), rendering RGB frames of
    `width` x `height` where `render`."""
    from envs.gymrobotics_compat import robotics_gym

    gym = robotics_gym()
    if render:
        return gym.make(gym_id(env_name), render_mode="rgb_array", width=width, height=height)
    return gym.make(gym_id(env_name))


def _gym_env(env_name: str, seed: int, video: Optional[Path], width: int, height: int):
    """(the original env, whether it renders): rendering where a video is asked for and a frame can be drawn
    (reset with `seed` to try); without a GL context a warning, and an env that does not render."""
    if video is None:
        return make_gym(env_name), False
    try:
        env = make_gym(env_name, render=True, width=width, height=height)
        env.reset(seed=seed)
        env.render()
        return env, True
    except EvalError:
        raise
    except Exception as e:  # noqa: BLE001 - no GL: evaluate without the video
        print(f"warning: cannot render ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); set "
              "MUJOCO_GL=egl (GPU) or MUJOCO_GL=osmesa (CPU with libOSMesa). Evaluating without a video.",
              file=sys.stderr)
        return make_gym(env_name), False


def evaluate_gym(policy, env_name: str, episodes: int = 100, seed: int = 0, video: Optional[Path] = None,
                 video_episodes: int = 1, width: int = 480, height: int = 360) -> dict:
    """`episodes` episodes of `policy` in the original env of `env_name`, episode i reset with `seed + i`; with
    `video`, the frames of the first `video_episodes` episodes written there (`write_video`, its path under
    "video" in the result). A goal policy's success is the last step's ``is_success`` (PointMaze: ``success``)."""
    from tqc_jax.run.policy import check_spaces, run_episode

    env, render = _gym_env(env_name, seed, video, width, height)
    frames = []
    try:
        check_spaces(policy, env.observation_space, env.action_space)
        results = [run_episode(env, policy, seed=seed + ep,
                               on_step=(lambda e: frames.append(e.render())) if render and ep < video_episodes else None)
                   for ep in range(episodes)]
    finally:
        env.close()
    success = np.array([r.get("success", 0.0) for r in results]) if policy.is_goal else None
    out = episode_stats(np.array([r["return"] for r in results]), np.array([r["length"] for r in results]), success)
    out.update(backend="gym", env=gym_id(env_name), episodes=episodes, policy=str(policy.path))
    if video is not None and frames:
        out["video"] = str(write_video(frames, video))
    return out


# ------------------------------------------------------------------------------------------ shared
def episode_stats(ret, length, success) -> dict:
    """The mean and standard deviation of the returns, the mean length and, where `success` is given (0/1 per
    episode), the success rate p with its standard error sqrt(p (1 - p) / n)."""
    n = len(ret)
    out = {"return_mean": float(np.mean(ret)), "return_std": float(np.std(ret)), "length_mean": float(np.mean(length))}
    if success is not None:
        p = float(np.mean(success))
        out.update(success_rate=p, success_stderr=math.sqrt(max(p * (1 - p), 0.0) / max(n, 1)))
    return out


def write_video(frames, path: Path, fps: int = 25) -> Path:
    """RGB `frames` as a video at `path`: .gif with Pillow (always there), any other suffix through imageio
    (`pip install imageio imageio-ffmpeg`; without it an `EvalError`). Returns `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames = [np.asarray(f, np.uint8) for f in frames]
    if path.suffix.lower() == ".gif":
        from tqc_platform.files import save_gif_atomic

        return save_gif_atomic(frames, path, fps)
    try:
        import imageio.v2 as imageio
    except ImportError as e:
        raise EvalError(f"writing {path.suffix} needs `pip install imageio imageio-ffmpeg` (or ask for a .gif)") from e
    try:
        imageio.mimwrite(path, frames, fps=fps)
    except Exception as e:  # noqa: BLE001
        raise EvalError(f"could not write {path}: {e}; `pip install imageio imageio-ffmpeg` or ask for a .gif") from e
    return path
