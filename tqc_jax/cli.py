"""Command-line entry points: `tqc-train` / `scripts/train.py` and `tqc-evaluate` / `scripts/evaluate.py`.

`--env NAME` picks the env's preset (tqc_jax/presets.py); every field can be overridden
(`--agent.n-quantiles 50`, `--loop.batch-size 4096`, ...). Bad input ends with one line on stderr and
a non-zero exit status, and nothing already written is overwritten.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Generic, Literal, Optional, Sequence, TypeVar

from tqc_jax.config import (
    ALGO_CONFIGS,
    BufferConfig,
    HerConfig,
    LoopConfig,
    NormalizerConfig,
    TQCConfig,
    TrainConfig,
    agent_config_for,
)

EXIT_BAD_INPUT = 2
EXIT_NON_FINITE = 3


@dataclass(frozen=True)
class CheckpointConfig:
    """Checkpoints of the full training state."""

    every: int = 0
    """Environment steps between checkpoints (0: only at the end). Rounded up to whole chunks."""
    keep: int = 3
    """How many of the newest checkpoints to keep."""
    save_buffer: bool = True
    """Include the replay buffer, so that a resumed run continues exactly as an uninterrupted one."""

    def __post_init__(self):
        from tqc_jax.config import _nonneg_int, _positive_int

        _nonneg_int(self, "every")
        _positive_int(self, "keep")


@dataclass(frozen=True)
class LogConfig:
    """Where metrics go."""

    tensorboard: bool = True
    wandb_project: Optional[str] = None
    """Also log to this Weights & Biases project (needs `pip install wandb`)."""
    progress_bar: bool = True
    export_policy: bool = True
    """Write the final actor to RUN_DIR/policy (see `tqc_jax.load_policy`)."""


A = TypeVar("A")


@dataclass(frozen=True)
class TrainArgs(Generic[A]):
    """Train TQC (or a SAC/TD3/DDPG baseline) on an MJX env. Presets per env fill in every field not given."""

    env: str = "inverted_pendulum"
    """Env name (see `python -c "import envs; print(envs.list_envs())"`)."""
    algo: Literal["tqc", "sac", "td3", "ddpg"] = "tqc"
    """tqc, or a baseline on the same machinery; --agent.* then holds that algorithm's settings."""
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
    num_seeds: int = 1
    """Train this many seeds (--seed, --seed + 1, ...) at once, vmapped in one jitted program
    (tqc_jax/seeds.py); RUN_DIR then holds seed_<s>/ per seed plus metrics.csv (with a seed column),
    curves.png and summary.json over seeds. Not with --resume, --host-env or --checkpoint.every."""
    devices: str = "1"
    """Data-parallel training over N devices (the first N of jax.devices()) or 'all' (tqc_jax/parallel.py):
    envs and replay buffer sharded along the env axis, params replicated, gradients averaged. 1 is the
    single-device path. --loop.num-envs and --loop.batch-size must be multiples of N. A run resumes on as
    many devices as it was trained on. Not with --host-env or --num-seeds > 1."""
    distributed: bool = False
    """Multi-host: call jax.distributed.initialize() before anything else (every process runs the same
    command); --devices all then spans every host's devices. Unset options come from the cluster env."""
    coordinator_address: Optional[str] = None
    """With --distributed: host:port of process 0's coordinator."""
    num_processes: Optional[int] = None
    """With --distributed: the number of processes (hosts)."""
    process_id: Optional[int] = None
    """With --distributed: this process's index in [0, --num-processes)."""
    agent: A = field(default_factory=TQCConfig)
    """The algorithm's settings: TQCConfig, SACConfig, TD3Config or DDPGConfig, chosen by --algo."""
    buffer: BufferConfig = field(default_factory=BufferConfig)
    her: HerConfig = field(default_factory=HerConfig)
    normalizer: NormalizerConfig = field(default_factory=NormalizerConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    log: LogConfig = field(default_factory=LogConfig)

    @classmethod
    def from_config(cls, cfg: TrainConfig, **kw) -> "TrainArgs":
        return cls(env=cfg.env, algo=cfg.algo, episode_length=cfg.episode_length, agent=cfg.agent, buffer=cfg.buffer, her=cfg.her,
                   normalizer=cfg.normalizer, loop=cfg.loop, **kw)

    @property
    def config(self) -> TrainConfig:
        """The resolved TrainConfig, shortcuts (--num-envs, --total-steps, --seed) applied."""
        changes = {k: v for k, v in (("num_envs", self.num_envs), ("total_steps", self.total_steps), ("seed", self.seed))
                   if v is not None}
        loop = dataclasses.replace(self.loop, **changes) if changes else self.loop
        return TrainConfig(env=self.env, algo=self.algo, agent=self.agent, buffer=self.buffer, her=self.her, normalizer=self.normalizer,
                           loop=loop, episode_length=self.episode_length)


class CLIError(Exception):
    """Bad input: printed as one line, exit status 2."""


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
    --process-id given (the rest from the cluster env), before anything else uses JAX. Returns whether it ran."""
    peek = _peek(argv)
    given = [f for f, v in (("--coordinator-address", peek.coordinator_address), ("--num-processes", peek.num_processes),
                            ("--process-id", peek.process_id)) if v is not None]
    if not peek.distributed:
        if given:
            raise CLIError(f"{given[0]} needs --distributed")
        return False
    from tqc_jax.parallel import initialize_distributed

    num_processes = _int_option("--num-processes", peek.num_processes)
    process_id = _int_option("--process-id", peek.process_id)
    try:
        initialize_distributed(peek.coordinator_address, num_processes, process_id)
    except ValueError as e:
        raise CLIError(str(e)) from None
    except Exception as e:  # noqa: BLE001 - no cluster found, coordinator unreachable, ...
        raise CLIError(f"--distributed: jax.distributed.initialize failed ({type(e).__name__}: {e})") from None
    return True


def resolve_num_devices(devices: str) -> int:
    """--devices N|all as a number of devices (checked against those visible)."""
    from tqc_jax.parallel import parse_devices, resolve_devices

    try:
        if parse_devices(devices) == 1:
            return 1  # the single-device path: nothing to look up
        return len(resolve_devices(devices))
    except ValueError as e:
        raise CLIError(str(e)) from None


def _stored_config(run_dir: Path):
    from tqc_jax.config import from_dict

    path = run_dir / "config.json"
    if not path.is_file():
        raise CLIError(f"--resume {run_dir}: no config.json there, so it is not a tqc-jax run directory")
    try:
        stored = json.loads(path.read_text())
        return from_dict(stored["train"]), stored
    except Exception as e:  # noqa: BLE001 - any parse problem is the same user-facing error
        raise CLIError(f"--resume {run_dir}: config.json is unreadable ({type(e).__name__}: {e})") from e


def parse_train_args(argv: Sequence[str]) -> TrainArgs:
    import tyro

    from tqc_jax import presets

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
        if peek.algo not in ALGO_CONFIGS:
            raise CLIError(f"--algo {peek.algo!r} is not one of {', '.join(ALGO_CONFIGS)}")
        # A baseline takes the preset's loop/buffer/HER/normaliser and the agent fields it shares with TQC.
        cfg = dataclasses.replace(cfg, algo=peek.algo, agent=agent_config_for(peek.algo, cfg.agent))
    elif peek.resume and peek.algo and peek.algo != cfg.algo:
        raise CLIError(f"--algo {peek.algo} does not match the resumed run's algo {cfg.algo!r}")
    agent_type = ALGO_CONFIGS[cfg.algo]
    args = tyro.cli(TrainArgs[agent_type], default=TrainArgs.from_config(cfg), args=list(argv), prog="tqc-train")
    import envs

    if args.host_env:
        args = dataclasses.replace(args, env=args.host_env)
    elif args.env not in envs.list_envs() and not (peek.resume and "-v" in args.env):
        envs.make(args.env)  # raises the registry's error, which lists the valid names
    args.config  # noqa: B018 - validates the shortcuts now
    if args.max_minutes is not None and not args.max_minutes > 0:
        raise CLIError(f"--max-minutes must be positive, got {args.max_minutes}")
    if not isinstance(args.num_seeds, int) or args.num_seeds < 1:
        raise CLIError(f"--num-seeds must be a positive integer, got {args.num_seeds}")
    if args.num_seeds > 1:
        for flag, bad in (("--resume", args.resume is not None), ("--host-env", bool(args.host_env)),
                          ("--checkpoint.every", args.checkpoint.every > 0)):
            if bad:
                raise CLIError(f"{flag} is not supported with --num-seeds {args.num_seeds} > 1 (multi-seed runs "
                               "write no checkpoints); train one seed per run instead")
    if resolve_num_devices(args.devices) > 1:
        for flag, bad in (("--host-env", bool(args.host_env)), ("--num-seeds", args.num_seeds > 1)):
            if bad:
                raise CLIError(f"{flag} is not supported with --devices {args.devices} (multi-device runs step MJX "
                               "envs only, one seed per run); use --devices 1 for it")
    if peek.resume:
        _, stored = _stored_config(Path(peek.resume))
        trained_on, asked = int(stored.get("devices", 1)), resolve_num_devices(args.devices)
        if trained_on != asked:
            raise CLIError(f"--resume {peek.resume}: the run was trained on {trained_on} device(s), not {asked}; "
                           f"pass --devices {trained_on}")
    return args


def _default_run_dir(cfg, algo: str) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{cfg.env}-{algo}-s{cfg.loop.seed}-{stamp}"


def _versions() -> dict:
    import importlib.metadata as md

    out = {"python": sys.version.split()[0]}
    for d in ("jax", "jaxlib", "flax", "optax", "mujoco", "mujoco-mjx", "brax", "tqc-jax"):
        try:
            out[d] = md.version(d)
        except md.PackageNotFoundError:
            pass
    return out


def _describe_device() -> str:
    import jax

    d = jax.devices()[0]
    return f"{jax.default_backend()} x{jax.device_count()} ({d.device_kind})"


def _check_run_dir(run_dir: Path, resume: bool) -> None:
    if resume:
        return
    if run_dir.exists() and any(run_dir.iterdir()):
        what = "a different run" if (run_dir / "config.json").exists() else "other files"
        raise CLIError(
            f"--run-dir {run_dir} already holds {what}; pass --resume {run_dir} to continue it or choose another --run-dir"
        )


def _summary_line(m: dict, goal: bool) -> str:
    parts = []
    if "eval_success" in m:
        parts.append(f"eval success {m['eval_success']:.3f}")
    if "eval_return" in m:
        parts.append(f"eval return {m['eval_return']:.1f}")
    if "train_return" in m:
        parts.append(f"train return {m['train_return']:.1f}")
    return ", ".join(parts)


class _Progress:
    """tqdm progress bar over env steps with steps/s, updates, the latest eval metric and the ETA."""

    def __init__(self, total: int, start: int, enabled: bool):
        self.bar = None
        self.last_eval = ""
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=start, unit="step", unit_scale=True, dynamic_ncols=True,
                            file=sys.stdout, smoothing=0.3)
        self.pos = start

    def update(self, step: int, m: dict) -> None:
        if "eval_success" in m:
            self.last_eval = f"succ={m['eval_success']:.2f}"
        elif "eval_return" in m:
            self.last_eval = f"ret={m['eval_return']:.1f}"
        if self.bar is None:
            print(f"step {step:,}  {m.get('sps', 0):,.0f} steps/s  {_summary_line(m, False)}", flush=True)
        else:
            self.bar.update(step - self.pos)
            post = {"sps": f"{m.get('sps', 0):,.0f}", "updates": f"{int(m.get('total_updates', 0)):,}"}
            if self.last_eval:
                post["eval"] = self.last_eval
            self.bar.set_postfix(post, refresh=True)
        self.pos = step

    def close(self):
        if self.bar is not None:
            self.bar.close()


def run_training(args: TrainArgs) -> dict:
    """Runs a parsed `TrainArgs`; returns the summary. Raises CLIError & co. for bad input."""
    from tqc_jax import buffer as rb
    from tqc_jax.checkpoint import Checkpointer
    from tqc_jax.config import to_dict
    from tqc_jax.logger import RunLogger
    from tqc_jax.train import Trainer

    if args.num_seeds > 1:
        from tqc_jax.seeds import run_seed_training

        return run_seed_training(args)
    cfg = args.config
    resume = args.resume is not None
    run_dir = Path(args.resume if resume else (args.run_dir or _default_run_dir(cfg, args.algo)))
    if resume and args.run_dir is not None and Path(args.run_dir) != run_dir:
        raise CLIError(f"--run-dir {args.run_dir} and --resume {args.resume} name different directories")
    _check_run_dir(run_dir, resume)

    if args.host_env or (resume and "-v" in cfg.env):  # a Gymnasium id: the host-env path
        from tqc_jax.host_loop import HostTrainer

        runner = HostTrainer(cfg, args.host_env or cfg.env)
        trainer = runner.trainer
    else:
        n_devices = resolve_num_devices(args.devices)
        if n_devices > 1:
            from tqc_jax.parallel import DataParallelTrainer

            runner = trainer = DataParallelTrainer(cfg, devices=args.devices)
        else:
            runner = trainer = Trainer(cfg)
    n_devices = getattr(trainer, "n_devices", 1)
    multi_host = False
    if n_devices > 1:
        import jax

        multi_host = jax.process_count() > 1
        if multi_host and (resume or args.checkpoint.every > 0):  # a checkpoint gathers the carry to one host
            raise CLIError("--resume and --checkpoint.every are not supported in multi-host runs (--distributed)")
        if multi_host and jax.process_index() > 0:  # every process logs; each to its own dir
            run_dir = run_dir.with_name(f"{run_dir.name}-process{jax.process_index()}")
            _check_run_dir(run_dir, resume)
    print(f"tqc-jax {args.algo} on {cfg.env} | device: {_describe_device()}", flush=True)
    if n_devices > 1:
        print(trainer.describe(), flush=True)
    print(json.dumps({"train": to_dict(cfg), "checkpoint": dataclasses.asdict(args.checkpoint)}, default=str), flush=True)
    global_plan = getattr(trainer, "global_plan", trainer.plan)
    largest, where = rb.largest_capacity(trainer.plan, cfg.buffer.max_memory_fraction)
    fits = "" if largest is None else (
        f"; the largest that fits: {largest * (global_plan.num_envs // trainer.plan.num_envs):,} transitions ({where})")
    print(global_plan.describe() + f" (planned before allocation; limit {cfg.buffer.max_memory_fraction:.0%} of free memory{fits})")
    print(
        f"{runner.total_env_steps:,} env steps in chunks of {cfg.loop.steps_per_chunk} vector steps "
        f"x {cfg.loop.num_envs} envs; {cfg.loop.grad_updates_per_step} updates of batch {cfg.loop.batch_size} per vector step",
        flush=True,
    )
    rb.check_fits(trainer.plan, cfg.buffer.max_memory_fraction)

    ckpt = Checkpointer(run_dir / "checkpoints", keep=args.checkpoint.keep, save_buffer=args.checkpoint.save_buffer)
    history: list = []
    if resume:
        import jax

        template = runner.restore_template() if hasattr(runner, "restore_template") else jax.eval_shape(runner.init)
        carry, meta = ckpt.restore(template)  # abstract template: no second buffer
        history = list(meta.get("history", []))
        stored = json.loads((run_dir / "config.json").read_text())
        print(f"resumed {run_dir} at env step {trainer.env_steps(carry):,}", flush=True)
    else:
        run_dir.mkdir(parents=True, exist_ok=True)
        stored = {"train": to_dict(cfg), "algo": args.algo, "host_env": args.host_env,
                  "checkpoint": dataclasses.asdict(args.checkpoint), "log": dataclasses.asdict(args.log),
                  "versions": _versions(), "device": _describe_device(), "devices": n_devices}
        carry = runner.init()

    # The logger writes config.json (once; a resumed run with changed settings adds config.<n>.json).
    logger = RunLogger(run_dir, stored, tensorboard=args.log.tensorboard, wandb_project=args.log.wandb_project,
                       resume_step=trainer.env_steps(carry) if resume else None)
    start = trainer.env_steps(carry)
    progress = _Progress(runner.total_env_steps, start, args.log.progress_bar)
    total_updates = [sum(h.get("updates", 0) for h in history)]
    every = args.checkpoint.every
    next_ckpt = [((start // every) + 1) * every if every else None]
    wall_offset = history[-1]["wall_time"] if history else 0.0

    def meta() -> dict:
        return {"history": history, "config": to_dict(cfg), "versions": _versions()}

    t_start = time.monotonic()
    stop_requested = [False]

    def on_sigint(signum, frame):  # first Ctrl-C: finish the chunk, checkpoint, export; second: abort
        if stop_requested[0]:
            raise KeyboardInterrupt
        stop_requested[0] = True
        print("\nstopping after this chunk (Ctrl-C again to abort without saving)", file=sys.stderr, flush=True)

    def on_chunk(c, step, m):
        total_updates[0] += m.get("updates", 0)
        m["total_updates"] = total_updates[0]
        m["wall_time"] = m["wall_time"] + wall_offset
        history.append(dict(m))
        logger.log(step, m)
        progress.update(step, m)
        if next_ckpt[0] is not None and step >= next_ckpt[0] and step < runner.total_env_steps:
            ckpt.save(step, c, meta())
            while next_ckpt[0] <= step:
                next_ckpt[0] += every
        if args.max_minutes is not None and time.monotonic() - t_start > 60 * args.max_minutes:
            print(f"stopping at env step {step:,}: --max-minutes {args.max_minutes} reached", flush=True)
            return True
        return stop_requested[0]

    import signal

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        carry, _ = runner.run(carry, on_chunk=on_chunk)
    finally:
        signal.signal(signal.SIGINT, previous)
        progress.close()
    final_step = trainer.env_steps(carry)
    if history and not any(k in history[-1] for k in ("eval_return", "eval_success")):
        # Stopped early (--max-minutes): evaluate the final policy too, so the summary reports it.
        import jax

        if runner is trainer:
            ev = jax.device_get(trainer.evaluate(carry.agent, jax.random.fold_in(jax.random.PRNGKey(cfg.loop.seed + 1_000_003), final_step)))
        else:
            ev = runner.evaluate(carry, seed=cfg.loop.seed + 1_000_003 + final_step)
        history[-1].update({k: float(v) for k, v in ev.items()})
        logger.log(final_step, {k: float(v) for k, v in ev.items()})
    if ckpt.latest_step() != final_step and not multi_host:
        ckpt.save(final_step, carry, meta())
    last = history[-1] if history else {}
    summary = {
        "env": cfg.env,
        "algo": args.algo,
        "seed": cfg.loop.seed,
        "env_steps": final_step,
        "wall_time_s": last.get("wall_time"),
        "final": {k: v for k, v in last.items() if k.startswith(("eval_", "train_"))},
        "best_eval_return": max((h["eval_return"] for h in history if "eval_return" in h), default=None),
        "best_eval_success": max((h["eval_success"] for h in history if "eval_success" in h), default=None),
        "device": _describe_device(),
        "devices": n_devices,
        "versions": _versions(),
        "run_dir": str(run_dir),
    }
    if args.log.export_policy:
        from tqc_jax.policy import export_policy

        export_policy(trainer, carry.agent, run_dir / "policy", overwrite=True)  # the newest policy of this run
        summary["policy"] = str(run_dir / "policy")
    logger.close(summary)
    print(f"done: {final_step:,} env steps; {_summary_line(last, trainer.goal_env)}; run dir {run_dir}", flush=True)
    return summary


def train_main(argv: Optional[Sequence[str]] = None) -> int:
    from tqc_jax.buffer import BufferTooLargeError
    from tqc_jax.config import ConfigError
    from tqc_jax.train import NonFiniteError

    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        from tqc_jax.checkpoint import CheckpointError
    except ImportError:  # pragma: no cover
        CheckpointError = CLIError  # type: ignore
    try:
        maybe_initialize_distributed(argv)  # before anything else touches a JAX backend
        args = parse_train_args(argv)
        run_training(args)
    except NonFiniteError as e:
        print(f"error: {e}; training stopped, the last good checkpoint is kept", file=sys.stderr)
        return EXIT_NON_FINITE
    except (CLIError, ConfigError, BufferTooLargeError, CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return 0


def evaluate_main(argv: Optional[Sequence[str]] = None) -> int:
    from tqc_jax.evaluate_cli import main

    return main(sys.argv[1:] if argv is None else list(argv))
