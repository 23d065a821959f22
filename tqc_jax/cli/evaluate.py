"""`scripts/evaluate.py` / `tqc-evaluate`: evaluate an exported policy (or a run's) and render a video.

    python scripts/evaluate.py --policy policies/FetchPush --episodes 1000            # MJX, batched on device
    python scripts/evaluate.py --run runs/FetchPush-... --backend gym --episodes 100   # original Gymnasium env
    python scripts/evaluate.py --policy policies/FetchReach --backend gym --video reach.mp4
    python scripts/evaluate.py --run runs/maze --plot-distribution dist.png --episodes 1000  # TQC's atoms vs MC
    MUJOCO_GL=egl python scripts/evaluate.py --policy policies/FetchSlide --failures slide_failures/ --episodes 200
    python scripts/evaluate.py --policy policies/PointMaze_Medium --failures medium_failures/ --episodes 300 --seed 123

Videos are rendered headless with MuJoCo's renderer: set MUJOCO_GL=egl on a GPU machine or MUJOCO_GL=osmesa
on a CPU one (needs libOSMesa). Without a working GL context the evaluation still runs and the video is
skipped with a message saying why.

`--failures DIR` (Fetch envs): the same start states run in the original env and in MJX; for the first
`--failure-count` episodes that fail in the original, a strip of frames (original above, MJX below) and a
side-by-side GIF go to DIR, with every episode's outcome in both envs in DIR/failures.json
(`tqc_jax/analysis/failures.py`). It needs an OpenGL context as the videos do (Mesa's EGL works on a CPU).
PointMaze envs: --episodes episodes in the original env (reset with --seed + i, as --backend gym resets them) and
the same start states in our (analytic) env, drawn from the map with matplotlib (no OpenGL): every failed path on
the maze, the first --failure-count failures one by one, success against the shortest path in cells, and
DIR/failures.json (`tqc_jax/analysis/maze_failures.py`).

The evaluations are the library's (`tqc_jax.analysis.evaluation`: `evaluate_mjx`, `evaluate_gym`); this module
parses, checks and reports. Every argument is checked before anything is evaluated (the policy against the env's
spaces, in either backend; --out, --video and --plot-distribution paths; the video's writer): bad input is one
line on stderr and exit status 2 (`tqc_platform.errors.InputError`), anything else keeps its traceback.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Optional

from tqc_jax.analysis.evaluation import EvalError, check_env_spaces, env_name_for, evaluate_gym, evaluate_mjx, gym_id
from tqc_jax.config import Physics
from tqc_platform.errors import InputError

@dataclass(frozen=True)
class EvalArgs:
    """Evaluate a trained policy."""

    policy: Optional[Path] = None
    """An exported policy folder (from `export_policy`, e.g. policies/FetchPush or RUN_DIR/policy)."""
    run: Optional[Path] = None
    """A run directory; its exported policy (RUN_DIR/policy) is used."""
    env: Optional[str] = None
    """Env to evaluate in (default: the one the policy was trained on)."""
    backend: Literal["mjx", "gym"] = "mjx"
    """mjx: our env, all episodes in parallel on the device; gym: the original Gymnasium env (C MuJoCo)."""
    episodes: int = 100
    batch: int = 250
    """--backend mjx: episodes run in parallel batches of at most this many envs (one compiled function)."""
    physics: Physics = "default"
    """--backend mjx: the MJX solver options to evaluate under (`TrainConfig.physics`, docs/ENV_LOCOMOTION.md):
    default (the task's own, whatever the policy was trained with), playground or cheap (hopper, walker2d and
    halfcheetah only)."""
    seed: int = 0
    video: Optional[Path] = None
    """Write a video of the first episode(s) here (.mp4 needs imageio-ffmpeg; .gif always works)."""
    video_episodes: int = 1
    width: Optional[int] = None
    """Frame width in pixels (default 480; 240 with --failures in a Fetch env, where a PointMaze env refuses it)."""
    height: Optional[int] = None
    """Frame height in pixels (default 360; 180 with --failures in a Fetch env, where a PointMaze env refuses it)."""
    out: Optional[Path] = None
    """Also write the results as JSON here."""
    plot_distribution: Optional[Path] = None
    """With --run (a TQC run with a checkpoint): draw the critics' return distribution as this PNG instead of
    evaluating (pooled atoms along one episode; at its start state, against --episodes Monte-Carlo returns),
    its numbers as JSON next to it. See tqc_jax/analysis/return_distribution.py."""
    failures: Optional[Path] = None
    """Run --episodes start states in the original env and in ours, and draw up to --failure-count episodes that
    fail in the original in this folder, with failures.json, instead of evaluating. Fetch envs: original above,
    MJX below (PNG strips and GIFs; --width / --height are per frame, default 240 x 180). PointMaze envs: the
    paths on the maze from above, and success by path length in cells (PNGs drawn from the map)."""
    failure_count: int = 4
    """With --failures: how many failed episodes to draw."""
    failure_frames: Optional[int] = None
    """With --failures, Fetch envs: frames per strip, spread over the episode (default 8)."""


def _resolve_policy(args: EvalArgs):
    from tqc_jax.run.policy import load_policy

    if (args.policy is None) == (args.run is None):
        raise EvalError("give exactly one of --policy PATH or --run RUN_DIR")
    path = args.policy if args.policy is not None else Path(args.run) / "policy"
    if args.run is not None and not path.is_dir():
        raise EvalError(f"--run {args.run}: no exported policy at {path} (the run has not finished, or was trained with "
                        "--log.no-export-policy)")
    return load_policy(path)


def _plot_distribution(args: EvalArgs) -> int:
    from tqc_jax.analysis.return_distribution import plot_run_distribution, summary

    if args.run is None or args.policy is not None:
        raise EvalError("--plot-distribution needs --run RUN_DIR (the critics come from its checkpoint), not --policy")
    s = summary(plot_run_distribution(args.run, args.plot_distribution, episodes=args.episodes, seed=args.seed))
    print(f"wrote {args.plot_distribution}: start-state atoms mean {s['atoms_mean']:.3f} (without the truncated "
          f"{s['kept_atoms_mean']:.3f}); MC return mean {s['mc_mean']:.3f}, soft {s['mc_soft_mean']:.3f} over "
          f"{args.episodes} episodes")
    return 0


def check_args(args: EvalArgs) -> None:
    """Everything about the arguments that can be checked before a policy is loaded or an env built."""
    from tqc_jax.run.spec import check_can_create

    for flag, value in (("--episodes", args.episodes), ("--batch", args.batch), ("--width", args.width),
                        ("--height", args.height), ("--failure-count", args.failure_count),
                        ("--failure-frames", args.failure_frames)):
        if value is not None and value <= 0:
            raise EvalError(f"{flag} must be positive, got {value}")
    if args.video_episodes < 0:
        raise EvalError(f"--video-episodes must be non-negative, got {args.video_episodes}")
    for flag, path in (("--out", args.out), ("--plot-distribution", args.plot_distribution)):
        if path is not None:
            check_can_create(Path(path), flag, is_file=True)
    if args.plot_distribution is not None:
        check_can_create(Path(args.plot_distribution).with_suffix(".json"), "--plot-distribution", is_file=True)
    if args.failures is not None:
        if args.plot_distribution is not None:
            raise EvalError("give --failures DIR or --plot-distribution PATH, not both")
        if Path(args.failures).exists() and not Path(args.failures).is_dir():
            raise EvalError(f"--failures {args.failures}: exists and is not a folder")
        check_can_create(Path(args.failures) / "failures.json", "--failures", is_file=True)
    if args.physics != "default" and (args.backend != "mjx" or args.failures or args.plot_distribution):
        raise EvalError(f"--physics {args.physics} sets our MJX env's solver options: only for an evaluation with "
                        "--backend mjx (not --backend gym, --failures or --plot-distribution)")
    if args.video is not None and args.backend == "gym":
        check_can_create(Path(args.video), "--video", is_file=True)
        if Path(args.video).suffix.lower() != ".gif" and importlib.util.find_spec("imageio") is None:
            raise EvalError(f"--video {args.video}: writing {Path(args.video).suffix or 'a file without suffix'} needs "
                            "`pip install imageio imageio-ffmpeg` (or ask for a .gif)")


def check_env_name(env_name: str, backend: str, physics: str = "default") -> None:
    """The env exists for `backend` (the registry's error lists the valid names; `gym_id` those of gym) and offers
    `physics` (`envs.locomotion.check_physics`)."""
    import envs
    from envs.locomotion import check_physics

    check_physics(env_name, physics)

    if backend == "gym":
        gym_id(env_name)
    elif env_name not in envs.list_envs():
        envs.override_names(env_name)  # resolves the name without building the env: the registry's error if unknown


def _maze_failures(args: EvalArgs, policy, env_name: str) -> int:
    import envs
    from tqc_jax.analysis.maze_failures import maze_failure_pictures

    for flag, value in (("--width", args.width), ("--height", args.height), ("--failure-frames", args.failure_frames)):
        if value is not None:
            raise EvalError(f"{flag} {value}: {env_name}'s failure pictures are drawn from the map, not from rendered "
                            f"frames; {flag} applies to the Fetch envs' strips only")
    env = envs.make(env_name)
    check_env_spaces(policy, env, env_name)
    s = maze_failure_pictures(policy, env_name, Path(args.failures), episodes=args.episodes, count=args.failure_count,
                              seed=args.seed, env=env)
    last = args.seed + args.episodes - 1
    print(f"{env_name}, {args.episodes} episodes (original env reset with seeds {args.seed}..{last}, "
          f"the same start states in ours, {s['ours']['physics']}): success {s['original_success']:.3f} in the "
          f"original, {s['ours_success']:.3f} in ours; {len(s['failed_in_original'])} failed in the original, "
          f"{len(s['drawn'])} drawn one by one in {args.failures} (failures.json lists every episode)")
    return 0


def _failures(args: EvalArgs, policy, env_name: str) -> int:
    import envs
    from tqc_jax.analysis.failures import failure_family, failure_pictures

    if failure_family(env_name) == "point_maze":  # a Fetch or PointMaze env, before anything is built
        return _maze_failures(args, policy, env_name)
    env = envs.make(env_name)
    check_env_spaces(policy, env, env_name)
    s = failure_pictures(policy, env_name, Path(args.failures), episodes=args.episodes, count=args.failure_count,
                         seed=args.seed, frames=args.failure_frames or 8, width=args.width or 240,
                         height=args.height or 180, env=env)
    print(f"{env_name}, {args.episodes} episodes from the same start states: success {s['original_success']:.3f} in "
          f"the original, {s['mjx_success']:.3f} in MJX; {len(s['failed_in_original'])} failed in the original, "
          f"{len(s['drawn'])} drawn in {args.failures} (failures.json lists every episode)")
    return 0


def evaluate(args: EvalArgs) -> int:
    check_args(args)
    if args.plot_distribution is not None:
        return _plot_distribution(args)
    policy = _resolve_policy(args)
    env_name = env_name_for(args.env or policy.config.get("env"), args.backend)
    if not env_name:
        raise EvalError("the policy does not name its env; pass --env")
    check_env_name(env_name, args.backend, args.physics)
    if args.failures is not None:
        return _failures(args, policy, env_name)
    if args.backend == "mjx":
        if args.video is not None:
            print("note: videos are rendered with the original env (--backend gym); evaluating in MJX without one",
                  file=sys.stderr)
        trained = (policy.config.get("train_config") or {}).get("physics", "default")
        if trained != args.physics:
            print(f"note: the policy was trained with --physics {trained}; evaluating with --physics {args.physics}",
                  file=sys.stderr)
        res = evaluate_mjx(policy, env_name, args.episodes, args.seed, args.batch, args.physics)
    else:
        res = evaluate_gym(policy, env_name, args.episodes, args.seed, args.video, args.video_episodes,
                           args.width or 480, args.height or 360)
    physics = f", physics {res['physics']}" if res.get("physics", "default") != "default" else ""
    line = f"{res['env']} ({res['backend']}{physics}), {res['episodes']} episodes: return {res['return_mean']:.2f} ± {res['return_std']:.2f}"
    if "success_rate" in res:
        line += f", success {res['success_rate']:.3f} ± {res['success_stderr']:.3f}"
    print(line)
    if args.out:
        out = Path(args.out)
        if not out.exists():
            out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(res, indent=2))
    return 0


def default_headless_gl() -> None:
    """MUJOCO_GL=egl where the user set none and there is no display (MuJoCo would try GLFW and fail), if
    MuJoCo's GL is not chosen yet (it reads the variable when `mujoco` is first imported)."""
    import os

    if "MUJOCO_GL" not in os.environ and not os.environ.get("DISPLAY") and "mujoco" not in sys.modules:
        os.environ["MUJOCO_GL"] = "egl"


def main(argv) -> int:
    from tqc_jax.cli.common import EXIT_INTERRUPTED, report_input_error, start_platform, tyro_cli
    from tqc_jax.run.policy import PolicyError  # an InputError here; a ValueError where numpy_policy.py runs alone

    try:
        args = tyro_cli(EvalArgs, argv, "tqc-evaluate")
        if args.failures is not None or args.video is not None:
            default_headless_gl()
        if args.backend == "mjx" or args.plot_distribution is not None or args.failures is not None:
            start_platform(argv)  # XLA_FLAGS and the backend, before anything uses JAX (gym evaluations use none)
        return evaluate(args)
    except (InputError, PolicyError) as e:  # anything else is a bug: its traceback stays
        return report_input_error(e)
    except KeyboardInterrupt:
        print("interrupted: the evaluation stopped before writing its results (--out, --video)", file=sys.stderr,
              flush=True)
        return EXIT_INTERRUPTED
