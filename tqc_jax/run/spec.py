"""What one training run is and where it goes: `RunSpec` (the config, K seeds, devices, the run directory,
checkpoint and log settings), `RunResult`, and the checks on a spec and its directory that come before
anything is written (`check_spec`, `check_run_dir`, `check_can_create`, `check_resume`), the program that
trains it (`build_program`: which compile mode of `tqc_jax.training`), all of it in one call (`prepare`), and
the agreement of every process of a multi-process run on one spec (`shared_spec`).

Bad input raises `RunError`/`ConfigError` (`tqc_platform.errors.InputError`s: one line for the user, exit
status 2) before anything compiles. `tqc_jax.run.training_run.train_spec` trains a spec.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple, Union

from tqc_jax.config import MAX_SEED, CheckpointConfig, ConfigError, LogConfig, TrainConfig, to_dict
from tqc_jax.run.lock import LOCK_NAME, holder, in_use
from tqc_jax.training.arguments import check_train_arguments
from tqc_platform.errors import InputError, InputTypeError, type_name
from tqc_platform import startup
from tqc_platform.preflight import first_unwritable, path_problem


class RunError(InputError):
    """Bad input to a run (its directory, its devices, ...): one line for the user, nothing written."""


@dataclass(frozen=True)
class RunSpec:
    """One training run (K seeds of it) and where it goes."""

    cfg: TrainConfig
    run_dir: Optional[Path] = None
    """Default: runs/ENV-ALGO-sSEED[-kK]-TIMESTAMP."""
    resume: bool = False
    """Continue `run_dir` from its newest checkpoint (its stored config is the caller's to pass as `cfg`)."""
    num_seeds: int = 1
    devices: Union[int, str] = 1
    host_env: Optional[str] = None
    """A Gymnasium env id stepped on the host (`tqc_jax.training.host_loop`) instead of the MJX env `cfg.env`."""
    max_minutes: Optional[float] = None
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    log: LogConfig = field(default_factory=LogConfig)
    her_flags_given: bool = False
    """The caller set --her.* explicitly: refused for an env without goals (instead of silently ignored)."""
    handle_sigint: bool = True
    """First Ctrl-C finishes the chunk, checkpoints and exports; the second aborts."""


@dataclass
class RunResult:
    summary: Dict[str, Any]
    histories: List[List[Dict[str, float]]]
    program: Any
    carry: Any
    run_dir: Path


def spec_settings(spec: RunSpec) -> Dict[str, Any]:
    """The whole spec as JSON-able values (what every process of a multi-process run must agree on)."""
    return {"train": to_dict(spec.cfg), "run_dir": None if spec.run_dir is None else str(spec.run_dir),
            "resume": spec.resume, "num_seeds": spec.num_seeds, "devices": str(spec.devices),
            "host_env": spec.host_env, "max_minutes": spec.max_minutes,
            "checkpoint": dataclasses.asdict(spec.checkpoint), "log": dataclasses.asdict(spec.log),
            "her_flags_given": spec.her_flags_given, "handle_sigint": spec.handle_sigint}


def default_run_dir(cfg: TrainConfig, num_seeds: int = 1) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    k = f"-k{num_seeds}" if num_seeds > 1 else ""
    env = cfg.env.replace(":", "_").replace("/", "_")  # e.g. playground:CheetahRun
    return Path("runs") / f"{env}-{cfg.algo}-s{cfg.loop.seed}{k}-{stamp}"


def shared_spec(spec: RunSpec) -> RunSpec:
    """`spec` once every process has the same (else `DistributedError` on all, naming the first difference),
    with a default run dir of process 0's choosing (its name holds a time stamp)."""
    from tqc_jax.training import processes as distributed

    settings, default = spec_settings(spec), str(default_run_dir(spec.cfg, spec.num_seeds))
    distributed.check_same(settings, "run settings")
    if spec.run_dir is None:
        spec = dataclasses.replace(spec, run_dir=Path(distributed.allgather_json(default)[0]))
    return spec


def check_spec(spec: RunSpec) -> Path:
    """The checks of `spec` alone (seeds, --max-minutes, the run directory); returns the run directory (the
    default one where `spec` names none)."""
    if not isinstance(spec, RunSpec):
        raise InputTypeError(f"train_spec: spec must be a tqc_jax.run.spec.RunSpec, got {type_name(spec)}")
    check_train_arguments("RunSpec", spec.cfg)
    k, seed = spec.num_seeds, spec.cfg.loop.seed
    if spec.resume and spec.run_dir is None:
        raise RunError("resume needs the run directory")
    if not isinstance(k, int) or isinstance(k, bool) or k < 1:
        raise RunError(f"--num-seeds must be a positive integer, got {k!r}")
    if seed + k - 1 > MAX_SEED:
        raise RunError(f"--seed {seed} with --num-seeds {k}: the seeds run up to {seed + k - 1}, past the largest "
                       f"seed {MAX_SEED}")
    run_dir = Path(spec.run_dir) if spec.run_dir is not None else default_run_dir(spec.cfg, k)
    check_run_dir(run_dir, spec.resume)
    if spec.max_minutes is not None and not spec.max_minutes > 0:
        raise RunError(f"--max-minutes must be positive, got {spec.max_minutes}")
    return run_dir


def check_can_create(path: Path, flag: str, is_file: bool = False) -> None:
    """`path` can be written: an existing directory (`is_file`: an existing writable file, not a directory),
    or absent with nothing on the way to it a file and the deepest existing folder on the way writable (the
    folders are created). `flag` names the option in the message."""
    path = Path(path)
    problem = path_problem(path)  # a name too long for the filesystem: OSError from any look at it
    if problem:
        raise RunError(f"{flag} {path}: {problem}; choose a shorter {flag}")
    if path.exists():
        if is_file and path.is_dir():
            raise RunError(f"{flag} {path} is a directory; give a file name")
        if not is_file and not path.is_dir():
            raise RunError(f"{flag} {path} is a file, not a directory; choose another {flag}")
        if not os.access(path, os.W_OK if is_file else os.W_OK | os.X_OK):
            other = "resume a copy of it" if flag == "--resume" else f"choose another {flag}"
            raise RunError(f"{flag} {path} is not writable by this user; make it writable or {other}")
        return
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise RunError(f"{flag} {path}: {parent} is a file, not a directory; choose another {flag}")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise RunError(f"{flag} {path}: cannot create it, {parent} is not writable; choose another {flag}")
            return


def check_run_dir(run_dir: Path, resume: bool, locked: bool = False) -> None:
    """A new run needs an empty or absent directory it can create; a resumed one an existing directory; neither
    one that another run holds (`tqc_jax.run.lock`; `locked`: this run holds it, the checks again under it)."""
    check_can_create(run_dir, "--resume" if resume else "--run-dir")
    held_by = None if locked else holder(run_dir)
    if held_by is not None:
        raise RunError(in_use(run_dir, held_by))
    if resume:
        bad = first_unwritable(run_dir, skip=("checkpoints",))
        if bad is not None:
            raise RunError(f"--resume {run_dir}: {bad} is not writable by this user (the resumed run writes there); "
                           f"make it writable (chmod -R u+w {run_dir}) or resume a copy of the run dir")
        return
    if run_dir.exists() and any(p.name != LOCK_NAME for p in run_dir.iterdir()):
        raise RunError(f"--run-dir {run_dir} already holds {what_it_holds(run_dir)}")


def has_checkpoints(run_dir: Path) -> bool:
    """Whether RUN_DIR/checkpoints holds a step folder (finished or not: `tqc_jax.run.checkpoint` says which)."""
    d = Path(run_dir) / "checkpoints"
    return d.is_dir() and any(p.name.isdigit() for p in d.iterdir())


def what_it_holds(run_dir: Path) -> str:
    """What a non-empty folder that a new run was pointed at holds, and the command that works for it."""
    again = f"; pass --resume {run_dir} to continue it or choose another --run-dir"
    if has_checkpoints(run_dir):
        return ("a different run" if (run_dir / "config.json").exists() else
                "a run's checkpoints (its config.json is gone; a resume takes the settings from the newest checkpoint)") + again
    if (run_dir / "config.json").exists():
        return (f"a run stopped before its first checkpoint; pass --resume {run_dir} to start it again from env step 0 "
                "with its settings (its logged rows move to metrics.discarded.jsonl) or choose another --run-dir")
    return "other files (not a tqc-jax run); choose another --run-dir, or empty that one"


def prepare(spec: RunSpec, program=None) -> Tuple[Path, Any, Optional[str]]:
    """Every check of `spec` that comes before anything is written, and its program: (the run directory, the
    program (`program` where given, else `build_program(spec)`), the HER note)."""
    from tqc_jax.run.logger import check_sinks

    run_dir = check_spec(spec)
    program = build_program(spec) if program is None else program
    if spec.resume:
        check_resume(run_dir, program, spec.cfg.loop.total_steps)
    with startup.timed_span("logging sinks"):  # tensorboardX's import, which the run's logger needs anyway
        check_sinks(spec.log.tensorboard, spec.log.wandb_project)  # the logging packages, before anything compiles
    return run_dir, program, her_note(spec, program)


def build_program(spec: RunSpec):
    """The program of `spec`: which compile mode trains it (`tqc_jax.training.programs`: one run, vmapped seeds;
    `tqc_jax.training.parallel`: devices, seeds x devices; `tqc_jax.training.host_loop`: a Gymnasium env on the
    host), with the checks that choose it (devices, divisibility, what the host-env path supports). Bad input
    raises `RunError` before anything compiles."""
    import jax

    from tqc_jax.training.parallel import DataParallelTrainer, check_divisible, parse_devices, resolve_devices
    from tqc_jax.training.programs import SeedTrainer, Trainer

    cfg = spec.cfg
    try:
        n = parse_devices(spec.devices)
        n_devices = 1 if n == 1 else len(resolve_devices(n))
    except ValueError as e:
        raise RunError(str(e)) from None
    if jax.process_count() > 1 and n_devices != jax.device_count():
        raise RunError(f"--devices {spec.devices} with --distributed: a multi-process run trains on every process's "
                       f"devices; pass --devices all ({jax.device_count()} devices over {jax.process_count()} processes)")
    if spec.host_env:
        if spec.num_seeds > 1:
            raise RunError(f"--host-env is not supported with --num-seeds {spec.num_seeds} > 1 (the host env steps one "
                           "run); train one seed per run instead")
        if n_devices > 1:
            raise RunError(f"--host-env is not supported with --devices {spec.devices} (multi-device runs step MJX "
                           "envs only); use --devices 1 for it")
        if cfg.physics != "default":
            raise RunError(f"--physics {cfg.physics} sets MJX solver options; not with --host-env (Gymnasium's simulator)")
        from tqc_jax.training.host_loop import HostTrainer

        return HostTrainer(cfg, spec.host_env)
    if n == 1:
        return Trainer(cfg) if spec.num_seeds == 1 else SeedTrainer(cfg, spec.num_seeds)
    try:
        check_divisible(cfg, n_devices)
    except ValueError as e:
        raise RunError(str(e)) from None
    return DataParallelTrainer(cfg, devices=n, num_seeds=spec.num_seeds)


def her_note(spec: RunSpec, program) -> Optional[str]:
    """None, or the line saying that HER is off because the env has no goals. Explicit --her.* flags on such
    an env are refused."""
    her = spec.cfg.her
    if program.loop.goal_env or her.strategy == "none":
        return None
    if spec.her_flags_given:
        raise ConfigError(f"--her.strategy {her.strategy}: {spec.cfg.env} is not a goal-conditioned env (no achieved/"
                          "desired goals to relabel); leave out --her.* for it")
    return f"HER: off ({spec.cfg.env} has no goals)"


def finished_steps(run_dir: Path) -> int:
    """The env steps the run's summary.json reports (0 without one): what a finished run trained."""
    try:
        summary = json.loads((Path(run_dir) / "summary.json").read_text())
    except (OSError, ValueError):
        return 0
    summary = summary.get("summary", summary) if isinstance(summary, dict) else {}  # one seed: the logger's wrapper
    try:
        return int(summary.get("env_steps") or 0)
    except (TypeError, ValueError):
        return 0


def seed_dirs(run_dir: Path, seeds) -> List[Path]:
    """Where each seed's logs go: RUN_DIR itself for one seed, RUN_DIR/seed_<s> for K."""
    return [Path(run_dir)] if len(seeds) == 1 else [Path(run_dir) / f"seed_{s}" for s in seeds]


def check_resume(run_dir: Path, program, total_steps: int) -> None:
    """What a resume of `run_dir` by `program` needs before anything compiles: env steps left to train
    (`check_resume_steps`) and metric logs the logger can re-open (a damaged metrics.jsonl is named now)."""
    from tqc_jax.run.logger import check_logs

    check_resume_steps(run_dir, program.loop.total_env_steps, total_steps, len(program.seeds))
    for d in seed_dirs(run_dir, program.seeds):
        check_logs(d)


def check_resume_steps(run_dir: Path, total_env_steps: int, total_steps: int, num_seeds: int) -> None:
    """A resumed run must have env steps left to train (or, trained to the end, be missing its summary):
    `total_env_steps` is what the program trains (whole chunks), `total_steps` the --total-steps asked for."""
    from tqc_jax.run.checkpoint import list_steps

    steps = list_steps(run_dir / "checkpoints")
    if not steps:
        return  # the restore names the missing checkpoint
    done = steps[-1]
    per_seed = " per seed" if num_seeds > 1 else ""
    if done > total_env_steps:
        raise RunError(f"--resume {run_dir}: the run has trained {done:,} env steps{per_seed}, more than "
                       f"--total-steps {total_steps:,} ({total_env_steps:,} in whole chunks); pass a larger "
                       "--total-steps to continue it")
    if done == total_env_steps and finished_steps(run_dir) >= total_env_steps:
        raise RunError(f"--resume {run_dir}: the run already finished its {total_env_steps:,} env steps{per_seed}; "
                       "pass a larger --total-steps to continue it")


__all__ = ["RunSpec", "RunResult", "RunError", "spec_settings", "default_run_dir", "shared_spec", "check_spec",
           "prepare", "build_program", "her_note", "check_can_create", "check_run_dir", "has_checkpoints",
           "what_it_holds", "finished_steps", "seed_dirs", "check_resume", "check_resume_steps"]
