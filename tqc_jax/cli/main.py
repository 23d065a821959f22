"""Command-line entry points: `tqc-train` / `scripts/train.py` and `tqc-evaluate` / `scripts/evaluate.py`.

`--env NAME` picks the env's preset (tqc_jax/config/presets.py); every field can be overridden
(`--agent.n-quantiles 50`, `--loop.batch-size 4096`, ...). Bad input ends with one line on stderr and
a non-zero exit status, and nothing already written is overwritten: every `InputError` (the project's
bad-input errors, `tqc_platform.errors`) is printed as one line with exit status 2, a NaN/Inf loss exits with 3,
and anything else is a bug that keeps its traceback (`tqc_jax.cli.common`, which every entry point shares).
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Generic, Literal, Optional, Sequence, TypeVar

from tqc_jax.agents import registry
from tqc_jax.config import (
    BufferConfig,
    CheckpointConfig,
    HerConfig,
    LogConfig,
    LoopConfig,
    NormalizerConfig,
    Physics,
    TQCConfig,
    TrainConfig,
    agent_config_for,
    algo_config_class,
)
from tqc_jax.cli.common import EXIT_BAD_INPUT, EXIT_NON_FINITE, CLIError, report_input_error, tyro_cli  # noqa: F401 (the exit statuses are part of this module's interface)
from tqc_jax.cli.common import EXIT_INTERRUPTED, check_coordinator_port, report_interrupt, start_platform  # noqa: F401
from tqc_platform import startup
from tqc_platform.errors import InputError



A = TypeVar("A")


@dataclass(frozen=True)
class TrainArgs(Generic[A]):
    """Train TQC (or a SAC/TD3/DDPG baseline) on an MJX env. Presets per env fill in every field not given."""

    env: str = "inverted_pendulum"
    """Env name (see `python -c "import envs; print(envs.list_envs())"`)."""
    algo: str = "tqc"
    """A registered algorithm (`tqc_jax.agents.registry`): tqc, or a baseline on the same machinery;
    --agent.* then holds that algorithm's settings. The parser's choices are the registry's names."""
    num_envs: Optional[int] = None
    """Shortcut for --loop.num-envs."""
    total_steps: Optional[int] = None
    """Shortcut for --loop.total-steps."""
    seed: Optional[int] = None
    """Shortcut for --loop.seed."""
    run_dir: Optional[Path] = None
    """Where logs, checkpoints and the exported policy go (default runs/ENV-ALGO-sSEED-TIMESTAMP)."""
    resume: Optional[Path] = None
    """Continue the run in this directory from its newest checkpoint (its stored config is used)."""
    max_minutes: Optional[float] = None
    """Stop (with a final checkpoint, summary and exported policy) after this much wall-clock time."""
    host_env: Optional[str] = None
    """Train on this Gymnasium env id instead (e.g. FetchReach-v4, HalfCheetah-v5), stepped on the host
    (CPU simulator) with the same device-side update, buffer and HER. --env is then ignored."""
    episode_length: Optional[int] = None
    """Time limit override; None uses the env's own."""
    physics: Physics = "default"
    """MJX solver options of hopper, walker2d and halfcheetah (docs/ENV_LOCOMOTION.md; the timestep and frames per
    env step never change): default (Brax's: Newton, 4 iterations, 50 line-search iterations, Euler damping on),
    playground (MuJoCo Playground's per-task values, Euler damping off: hopper 4 iterations / 10 line-search,
    walker2d 2 / 5, halfcheetah 4 / 8) or cheap (Brax's ant choice: 1 iteration, 4 line-search, Euler damping off).
    Other envs: default only."""
    num_seeds: int = 1
    """Train this many seeds (--seed, --seed + 1, ...) at once, vmapped in one jitted program
    (tqc_jax/training/programs.py); RUN_DIR then holds seed_<s>/ per seed plus metrics.csv (with a seed column),
    curves.png and summary.json over seeds, and checkpoints/ holds every seed's state. Not with --host-env.
    A resumed run keeps the number of seeds it was started with."""
    devices: str = "1"
    """Data-parallel training over N devices (the first N of jax.devices()) or 'all' (tqc_jax/training/parallel.py):
    envs and replay buffer sharded along the env axis, params replicated, gradients averaged. 1 is the
    single-device path. --loop.num-envs and --loop.batch-size must be multiples of N. A run resumes on as
    many devices as it was trained on. With --num-seeds K each device runs its share of every seed's envs
    (seeds x devices). Not with --host-env."""
    compile_cache: str = "auto"
    """JAX's persistent compilation cache, so that a second run of the same program on this machine loads its
    executables instead of compiling them: a directory, "off", or "auto" ($TQC_JAX_COMPILE_CACHE if set, where
    "off" disables it; else ~/.cache/tqc-jax/xla)."""
    distributed: bool = False
    """Multi-process (multi-host): call jax.distributed.initialize() before anything else; every process runs
    the same command and --devices all then spans every process's devices. Unset options come from the
    cluster env (SLURM, Open MPI, ...). Process 0 writes the run's files; checkpoints are written by every
    process (its shards), so RUN_DIR must be on a filesystem every host sees (docs/MULTIHOST.md)."""
    coordinator_address: Optional[str] = None
    """With --distributed: host:port of process 0's coordinator."""
    num_processes: Optional[int] = None
    """With --distributed: the number of processes (hosts)."""
    process_id: Optional[int] = None
    """With --distributed: this process's index in [0, --num-processes)."""
    distributed_timeout: int = 300
    """With --distributed: seconds to wait for the coordinator and every other process to connect before
    giving up with an error."""
    agent: A = field(default_factory=TQCConfig)
    """The algorithm's settings: the config class of --algo's registry entry (TQCConfig for tqc, ...)."""
    buffer: BufferConfig = field(default_factory=BufferConfig)
    her: HerConfig = field(default_factory=HerConfig)
    normalizer: NormalizerConfig = field(default_factory=NormalizerConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    log: LogConfig = field(default_factory=LogConfig)

    @classmethod
    def from_config(cls, cfg: TrainConfig, **kw) -> "TrainArgs":
        return cls(env=cfg.env, algo=cfg.algo, episode_length=cfg.episode_length, physics=cfg.physics, agent=cfg.agent,
                   buffer=cfg.buffer, her=cfg.her, normalizer=cfg.normalizer, loop=cfg.loop, **kw)

    @property
    def config(self) -> TrainConfig:
        """The resolved TrainConfig, shortcuts (--num-envs, --total-steps, --seed) applied."""
        changes = {k: v for k, v in (("num_envs", self.num_envs), ("total_steps", self.total_steps), ("seed", self.seed))
                   if v is not None}
        loop = dataclasses.replace(self.loop, **changes) if changes else self.loop
        return TrainConfig(env=self.env, algo=self.algo, agent=self.agent, buffer=self.buffer, her=self.her, normalizer=self.normalizer,
                           loop=loop, episode_length=self.episode_length, physics=self.physics)


def train_args_type(agent_type: type) -> type:
    """`TrainArgs[agent_type]` with `--algo` restricted to the algorithms registered now (tyro reads the
    choices, for parsing and for --help, from this class)."""
    import tyro

    names = registry.names()
    algo = Annotated[Literal[names], tyro.conf.arg(  # type: ignore[valid-type]
        help=f"The algorithm: one of {', '.join(names)} (tqc_jax.agents.registry); --agent.* then holds its settings.")]
    cls = dataclasses.make_dataclass("TrainArgs", [("algo", algo, field(default="tqc"))],
                                     bases=(TrainArgs[agent_type],), frozen=True)
    cls.__doc__ = TrainArgs.__doc__
    return cls


def check_agent_flags(argv: Sequence[str], algo: str) -> None:
    """--agent.X flags that the agent config of `algo` does not have, as one line naming them (tyro would say
    "Unrecognized options" in a box)."""
    cls = algo_config_class(algo)
    fields = {f.name for f in dataclasses.fields(cls)}
    for a in argv:
        if not a.startswith("--agent."):
            continue
        name = a[len("--agent."):].split("=", 1)[0]
        if name.startswith("no-") or name.startswith("no_"):
            name = name[3:]
        if name.replace("-", "_") not in fields:
            close = difflib.get_close_matches(name.replace("-", "_"), sorted(fields), n=1)
            hint = f"did you mean --agent.{close[0].replace('_', '-')}? " if close else ""
            raise CLIError(f"--agent.{name} is not a setting of --algo {algo} ({cls.__name__}); {hint}"
                           f"`--algo {algo} --help` lists its --agent.* options")


def _peek(argv: Sequence[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--env", default=None)
    p.add_argument("--resume", default=None)
    p.add_argument("--host-env", default=None)
    p.add_argument("--algo", default=None)
    p.add_argument("--distributed", action="store_true")
    p.add_argument("--coordinator-address", "--coordinator_address", default=None)
    p.add_argument("--num-processes", "--num_processes", default=None)
    p.add_argument("--process-id", "--process_id", default=None)
    p.add_argument("--distributed-timeout", "--distributed_timeout", default=None)
    ns, _ = p.parse_known_args(list(argv))
    return ns


def _int_option(flag: str, value) -> Optional[int]:
    if value is None:
        return None
    try:
        return int(value)
    except ValueError:
        raise CLIError(f"{flag} must be an integer, got {value!r}") from None


def maybe_initialize_distributed(argv: Sequence[str]) -> bool:
    """`--distributed`: `jax.distributed.initialize` with the --coordinator-address / --num-processes /
    --process-id given (the rest from the cluster env), waiting at most --distributed-timeout seconds for the
    other processes, before anything else uses JAX (`tqc_jax.training.processes.initialize`). Returns whether it ran."""
    peek = _peek(argv)
    given = [f for f, v in (("--coordinator-address", peek.coordinator_address), ("--num-processes", peek.num_processes),
                            ("--process-id", peek.process_id), ("--distributed-timeout", peek.distributed_timeout))
             if v is not None]
    if not peek.distributed:
        if given:
            raise CLIError(f"{given[0]} needs --distributed")
        return False
    from tqc_jax.training import processes as distributed

    num_processes = _int_option("--num-processes", peek.num_processes)
    process_id = _int_option("--process-id", peek.process_id)
    timeout = _int_option("--distributed-timeout", peek.distributed_timeout)
    check_coordinator_port(peek.coordinator_address, process_id)
    distributed.initialize(peek.coordinator_address, num_processes, process_id,
                           distributed.DEFAULT_TIMEOUT_S if timeout is None else timeout)
    return True


def resolve_num_devices(devices: str) -> int:
    """--devices N|all as a number of devices (checked against those visible)."""
    from tqc_jax.training.parallel import parse_devices, resolve_devices

    try:
        if parse_devices(devices) == 1:
            return 1  # the single-device path: nothing to look up
        return len(resolve_devices(devices))
    except ValueError as e:
        raise CLIError(str(e)) from None


def _stored_config(run_dir: Path):
    """(the config, the stored settings) a resume of `run_dir` continues from (`tqc_jax.run.outputs.stored_settings`:
    the newest config file, or the newest checkpoint's where the config files are gone)."""
    from tqc_jax.config import from_dict
    from tqc_jax.run.outputs import stored_settings

    from tqc_platform.preflight import path_problem

    if path_problem(run_dir):  # a name too long for the filesystem: OSError from any look at it
        raise CLIError(f"--resume {run_dir}: {path_problem(run_dir)}")
    stored = stored_settings(run_dir)
    try:
        return from_dict(stored["train"]), stored
    except Exception as e:  # noqa: BLE001 - any parse problem is the same user-facing error
        raise CLIError(f"--resume {run_dir}: its stored config is unreadable ({type(e).__name__}: {e})") from e


def with_checked_env(args: TrainArgs, resume: bool) -> TrainArgs:
    """`args` with --host-env as its env; an unknown --env is the registry's one line (it lists the valid names), a
    --physics the env does not offer one line too (`envs.locomotion.check_physics`)."""
    import envs
    from envs.locomotion import check_physics

    if args.host_env:
        args = dataclasses.replace(args, env=args.host_env)
    elif args.env not in envs.list_envs() and not (resume and "-v" in args.env):
        envs.make(args.env)  # raises the registry's error, which lists the valid names
    if args.physics != "default":
        if args.host_env:
            raise CLIError(f"--physics {args.physics} sets MJX solver options; not with --host-env (Gymnasium's simulator)")
        check_physics(args.env, args.physics)
    return args


def parse_train_args(argv: Sequence[str]) -> TrainArgs:
    from tqc_jax.config import presets

    peek = _peek(argv)
    if peek.resume:
        cfg, _ = _stored_config(Path(peek.resume))
        if peek.env and peek.env != cfg.env:
            raise CLIError(f"--env {peek.env} does not match the resumed run's env {cfg.env!r}")
    elif peek.host_env:
        cfg = presets.host_preset(peek.host_env)
    else:
        cfg = presets.preset(peek.env or TrainArgs.env)
    if peek.algo and not peek.resume:
        if peek.algo not in registry.names():
            raise CLIError(f"--algo {peek.algo!r} is not one of {', '.join(registry.names())}")
        # A baseline takes the preset's loop/buffer/HER/normaliser and the agent fields it shares with TQC.
        cfg = dataclasses.replace(cfg, algo=peek.algo, agent=agent_config_for(peek.algo, cfg.agent))
    elif peek.resume and peek.algo and peek.algo != cfg.algo:
        raise CLIError(f"--algo {peek.algo} does not match the resumed run's algo {cfg.algo!r}")
    check_agent_flags(argv, cfg.algo)
    arg_type = train_args_type(algo_config_class(cfg.algo))
    args = with_checked_env(tyro_cli(arg_type, argv, "tqc-train", default=arg_type.from_config(cfg)), bool(peek.resume))
    args.config  # noqa: B018 - validates the shortcuts now
    if args.max_minutes is not None and not args.max_minutes > 0:
        raise CLIError(f"--max-minutes must be positive, got {args.max_minutes}")
    if not isinstance(args.num_seeds, int) or args.num_seeds < 1:
        raise CLIError(f"--num-seeds must be a positive integer, got {args.num_seeds}")
    asked = resolve_num_devices(args.devices)  # checked against the visible devices now, not when the run starts
    if peek.resume:
        _, stored = _stored_config(Path(peek.resume))
        trained_on = int(stored.get("devices") or asked)  # None: a checkpoint's settings that do not say
        if trained_on != asked:
            raise CLIError(f"--resume {peek.resume}: the run was trained on {trained_on} device(s), not {asked}; "
                           f"pass --devices {trained_on}")
        seeds = int(stored.get("num_seeds", 1))
        if any(a == "--num-seeds" or a.startswith("--num-seeds=") for a in argv) and args.num_seeds != seeds:
            raise CLIError(f"--resume {peek.resume}: the run trains {seeds} seed(s), not {args.num_seeds}; "
                           f"leave out --num-seeds")
        args = dataclasses.replace(args, num_seeds=seeds)
    return args


def setup_compile_cache(value: str) -> Optional[str]:
    """Turns on the persistent compilation cache `--compile-cache` asks for (before anything compiles)."""
    from tqc_platform import enable_compile_cache, resolve_compile_cache

    path = resolve_compile_cache(value)
    if path is None:
        return None
    try:
        path = enable_compile_cache(path)
    except ValueError as e:
        raise CLIError(str(e)) from None
    from tqc_jax.training import processes as distributed

    if distributed.is_primary():  # in a multi-process run only process 0 prints
        print(f"compilation cache: {path}", flush=True)
    return path


def spec_from_args(args: TrainArgs, argv: Sequence[str] = ()) -> "RunSpec":
    """The `tqc_jax.run.spec.RunSpec` of parsed arguments (`argv`: the raw ones, to see which flags were given)."""
    from tqc_jax.run.spec import RunSpec

    cfg = args.config
    resume = args.resume is not None
    run_dir = Path(args.resume) if resume else (Path(args.run_dir) if args.run_dir is not None else None)
    if resume and args.run_dir is not None and Path(args.run_dir) != run_dir:
        raise CLIError(f"--run-dir {args.run_dir} and --resume {args.resume} name different directories")
    host_env = args.host_env or (cfg.env if resume and "-v" in cfg.env else None)  # a Gymnasium id: the host path
    return RunSpec(cfg=cfg, run_dir=run_dir, resume=resume, num_seeds=args.num_seeds, devices=args.devices,
                   host_env=host_env, max_minutes=args.max_minutes, checkpoint=args.checkpoint, log=args.log,
                   her_flags_given=any(a.startswith("--her.") for a in argv))


def start(argv: Sequence[str]) -> "RunSpec":
    """The CLI's start, everything before the run: $XLA_FLAGS checked, `--distributed`'s initialisation (before
    anything else touches a JAX backend) and the backend started (`cli.common.start_platform`), the command line
    parsed (`parse_train_args`; in a multi-process run on every process, a
    failure on one stopping all), the compile cache turned on (before anything compiles) and the run's
    `RunSpec` (`spec_from_args`)."""
    multi = start_platform(argv, lambda: maybe_initialize_distributed(argv))  # before anything else uses JAX
    startup.CLOCK.mark("backend")  # $XLA_FLAGS checked, --distributed initialised, the backend started
    if multi:
        from tqc_jax.training import processes as distributed

        # A command line one process cannot parse (a path only its host lacks, ...) stops every process.
        args = distributed.agree(lambda: parse_train_args(argv), "parsing its command line")
    else:
        args = parse_train_args(argv)
    setup_compile_cache(args.compile_cache)
    startup.CLOCK.mark("arguments")
    return spec_from_args(args, argv)


def train_main(argv: Optional[Sequence[str]] = None) -> int:
    """`scripts/train.py` / `tqc-train`: `train_spec(start(argv))` (`tqc_jax.run.training_run`), with the exit
    statuses of the module docstring."""
    from tqc_jax.run.training_run import train_spec
    from tqc_jax.training.driver import NonFiniteError

    startup.CLOCK.mark("imports")  # the run's start lines list the startup phases (tqc_platform.startup)
    startup.watch_compiles()  # each XLA compile before the start lines: a span of the startup line
    argv = sys.argv[1:] if argv is None else list(argv)
    spec = None
    try:
        spec = start(argv)
        train_spec(spec)
    except NonFiniteError as e:
        print(f"error: {e}; training stopped, the last good checkpoint is kept", file=sys.stderr)
        return EXIT_NON_FINITE
    except (InputError, KeyboardInterrupt) as e:  # anything else is a bug: its traceback stays
        # Ctrl-C while compiling, or the second one: one line saying what the run dir holds.
        status = report_interrupt(spec) if isinstance(e, KeyboardInterrupt) else report_input_error(e)
        from tqc_jax.training import processes as distributed

        if distributed.process_count() > 1:
            leave_alone_if_others_go_on(e, status)
        return status
    return 0


def leave_alone_if_others_go_on(e: BaseException, status: int) -> None:
    """After a bad-input error of a multi-process run that only this process raised: exit now, without
    `jax.distributed`'s shutdown barrier (which would keep this process waiting for the others for up to
    `shutdown_timeout` while they wait for it in their next collective). With this process gone, the
    others' collectives fail or the coordinator reports the missing process within its heartbeat timeout
    (100 s). An error every process raised (`tqc_jax.training.processes.agree`) exits normally."""
    from tqc_jax.training import processes as distributed

    if not distributed.raised_everywhere(e):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)


def evaluate_main(argv: Optional[Sequence[str]] = None) -> int:
    from tqc_jax.cli.evaluate import main

    return main(sys.argv[1:] if argv is None else list(argv))
