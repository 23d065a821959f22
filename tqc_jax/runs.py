"""The one run-directory writer: builds the program, trains it with the host driver, writes everything.

`train_run(RunSpec(...))` is what `scripts/train.py` (`tqc_jax.cli`), `--num-seeds K` and the experiment
grid (`tqc_jax.experiments.grid`) call. RUN_DIR holds

* one run: ``config.json``, ``metrics.jsonl/.csv``, ``tb/``, ``checkpoints/``, and at the end ``curve.png``,
  ``summary.json`` and ``policy/`` (the exported actor);
* K seeds: ``seed_<s>/`` per seed (config.json with that seed, metrics, tb/, curve.png, summary.json, policy/),
  plus ``config.json`` (the shared config), ``checkpoints/`` (one checkpoint holds every seed's state),
  ``metrics.csv`` (every seed's rows with a ``seed`` column), ``curves.png`` (mean ± std) and
  ``summary.json`` (per-seed finals, their mean and std, and the AUC of the main metric).

Bad input (a run dir that holds another run, is a file or lies below one, a buffer that does not fit, a
logging sink that is not installed, a corrupt checkpoint, a resume on another device count or to fewer steps
than the run has done) raises `RunError`/`ConfigError`/`CheckpointError`/`LoggerError` (all
`tqc_platform.errors.InputError`) before anything is written; a NaN/Inf loss raises `NonFiniteError` after
the last good checkpoint. Nothing already written is overwritten: a resumed run appends (see
`tqc_jax.logger`), and the final evaluation of a stopped run joins the last chunk's row.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Union

from tqc_jax.config import MAX_SEED, CheckpointConfig, ConfigError, LogConfig, TrainConfig, to_dict
from tqc_jax.stats import auc_summary, final_metrics, mean_std, seed_curves
from tqc_platform import package_versions
from tqc_platform.errors import InputError

ChunkHook = Callable[[Any, int, List[Dict[str, float]]], Any]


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
    """A Gymnasium env id stepped on the host (`tqc_jax.host_loop`) instead of the MJX env `cfg.env`."""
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


# ------------------------------------------------------------------------------------------- helpers
def describe_device() -> str:
    import jax

    d = jax.devices()[0]
    return f"{jax.default_backend()} x{jax.device_count()} ({d.device_kind})"


def default_run_dir(cfg: TrainConfig, num_seeds: int = 1) -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    k = f"-k{num_seeds}" if num_seeds > 1 else ""
    env = cfg.env.replace(":", "_").replace("/", "_")  # e.g. playground:CheetahRun
    return Path("runs") / f"{env}-{cfg.algo}-s{cfg.loop.seed}{k}-{stamp}"


def check_can_create(path: Path, flag: str, is_file: bool = False) -> None:
    """`path` can be written: an existing directory (`is_file`: an existing writable file, not a directory),
    or absent with nothing on the way to it a file and the deepest existing folder on the way writable (the
    folders are created). `flag` names the option in the message."""
    path = Path(path)
    if path.exists():
        if is_file and path.is_dir():
            raise RunError(f"{flag} {path} is a directory; give a file name")
        if not is_file and not path.is_dir():
            raise RunError(f"{flag} {path} is a file, not a directory; choose another {flag}")
        if is_file and not os.access(path, os.W_OK):
            raise RunError(f"{flag} {path} is not writable")
        return
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise RunError(f"{flag} {path}: {parent} is a file, not a directory; choose another {flag}")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise RunError(f"{flag} {path}: cannot create it, {parent} is not writable; choose another {flag}")
            return


def check_run_dir(run_dir: Path, resume: bool) -> None:
    """A new run needs an empty or absent directory it can create; a resumed one an existing directory."""
    check_can_create(run_dir, "--run-dir")
    if resume:
        return
    if run_dir.exists() and any(run_dir.iterdir()):
        what = "a different run" if (run_dir / "config.json").exists() else "other files"
        raise RunError(
            f"--run-dir {run_dir} already holds {what}; pass --resume {run_dir} to continue it or choose another --run-dir"
        )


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


def summary_line(m: dict) -> str:
    parts = []
    if "eval_success" in m:
        parts.append(f"eval success {m['eval_success']:.3f}")
    if "eval_return" in m:
        parts.append(f"eval return {m['eval_return']:.1f}")
    if "train_return" in m:
        parts.append(f"train return {m['train_return']:.1f}")
    return ", ".join(parts)


class Progress:
    """tqdm progress bar over env steps with steps/s, updates, the latest eval metric and the ETA (or one
    line per chunk without a bar)."""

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
            print(f"step {step:,}  {m.get('sps', 0):,.0f} steps/s  {summary_line(m)}", flush=True)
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


def build_program(spec: RunSpec):
    """The program of `spec`: the host-env path, or one of the compile modes (`tqc_jax.programs`)."""
    from tqc_jax.parallel import DataParallelTrainer, check_divisible, parse_devices, resolve_devices
    from tqc_jax.programs import SeedTrainer, Trainer

    cfg = spec.cfg
    try:
        n = parse_devices(spec.devices)
        n_devices = 1 if n == 1 else len(resolve_devices(n))
    except ValueError as e:
        raise RunError(str(e)) from None
    if spec.host_env:
        if spec.num_seeds > 1:
            raise RunError(f"--host-env is not supported with --num-seeds {spec.num_seeds} > 1 (the host env steps one "
                           "run); train one seed per run instead")
        if n_devices > 1:
            raise RunError(f"--host-env is not supported with --devices {spec.devices} (multi-device runs step MJX "
                           "envs only); use --devices 1 for it")
        from tqc_jax.host_loop import HostTrainer

        return HostTrainer(cfg, spec.host_env)
    if n == 1:
        return Trainer(cfg) if spec.num_seeds == 1 else SeedTrainer(cfg, spec.num_seeds)
    try:
        check_divisible(cfg, n_devices)
    except ValueError as e:
        raise RunError(str(e)) from None
    return DataParallelTrainer(cfg, devices=n, num_seeds=spec.num_seeds)


def _her_check(spec: RunSpec, program) -> Optional[str]:
    """None, or the line saying that HER is off because the env has no goals. Explicit --her.* flags on such
    an env are refused."""
    her = spec.cfg.her
    if program.goal_env or her.strategy == "none":
        return None
    if spec.her_flags_given:
        raise ConfigError(f"--her.strategy {her.strategy}: {spec.cfg.env} is not a goal-conditioned env (no achieved/"
                          "desired goals to relabel); leave out --her.* for it")
    return f"HER: off ({spec.cfg.env} has no goals)"


# ---------------------------------------------------------------------------------------------- train
def train_run(spec: RunSpec, hooks: Sequence[ChunkHook] = (), say: Optional[Callable[[str], None]] = None,
              program=None) -> RunResult:
    """Trains `spec` and writes its run directory (see the module docstring). `hooks(carry, step, ms)` run
    after every chunk, before its metrics are logged (`ms`: one dict per seed, which a hook may add metrics
    to); one returning True stops the run. `program`: the one `build_program(spec)` returns, if already built."""
    writer = RunWriter(spec, program=program, say=say)
    try:
        carry = writer.start()
        carry = writer.train(carry, hooks)
        return writer.finish(carry)
    finally:
        writer.close_checkpoints()  # also on an error: no checkpoint manager outlives the run


class RunWriter:
    """The steps of `train_run`: `__init__` checks the directory and builds the program (nothing written yet),
    `start` restores or initialises, compiles and opens the logs, `train` runs the driver with the per-chunk
    bookkeeping (`on_chunk`), `finish` evaluates a stopped run, checkpoints, exports and writes the summaries."""

    def __init__(self, spec: RunSpec, program=None, say: Optional[Callable[[str], None]] = None):
        import jax

        self.say = say or (lambda line: print(line, flush=True))
        self.t_run, self.t_run_perf = time.monotonic(), time.perf_counter()  # the run's clock: compilation counts
        self.spec, self.cfg, self.k = spec, spec.cfg, spec.num_seeds
        if spec.resume and spec.run_dir is None:
            raise RunError("resume needs the run directory")
        if not isinstance(self.k, int) or isinstance(self.k, bool) or self.k < 1:
            raise RunError(f"--num-seeds must be a positive integer, got {self.k!r}")
        if self.cfg.loop.seed + self.k - 1 > MAX_SEED:
            raise RunError(f"--seed {self.cfg.loop.seed} with --num-seeds {self.k}: the seeds run up to "
                           f"{self.cfg.loop.seed + self.k - 1}, past the largest seed {MAX_SEED}")
        self.run_dir = Path(spec.run_dir) if spec.run_dir is not None else default_run_dir(self.cfg, self.k)
        check_run_dir(self.run_dir, spec.resume)
        if spec.max_minutes is not None and not spec.max_minutes > 0:
            raise RunError(f"--max-minutes must be positive, got {spec.max_minutes}")
        from tqc_jax.logger import check_sinks

        check_sinks(spec.log.tensorboard, spec.log.wandb_project)  # before anything compiles
        self.program = build_program(spec) if program is None else program
        if spec.resume:
            self.check_resume_steps()
            from tqc_jax.logger import check_logs

            for d in ([self.run_dir] if self.k == 1 else [self.run_dir / f"seed_{s}" for s in self.program.seeds]):
                check_logs(d)  # a damaged metrics.jsonl is named now, not after the compilation
        self.her_note = _her_check(spec, self.program)
        self.multi_host = self.program.num_devices > 1 and jax.process_count() > 1
        if self.multi_host and (spec.resume or spec.checkpoint.every > 0):  # a checkpoint gathers the carry to one host
            raise RunError("--resume and --checkpoint.every are not supported in multi-host runs (--distributed)")
        if self.multi_host and jax.process_index() > 0:  # every process logs; each to its own dir
            self.run_dir = self.run_dir.with_name(f"{self.run_dir.name}-process{jax.process_index()}")
            check_run_dir(self.run_dir, spec.resume)
        self.histories: List[List[Dict[str, float]]] = [[] for _ in range(self.k)]
        self.versions, self.device = package_versions(), describe_device()  # once per run, for every file
        self.reported: Dict[str, float] = {}
        self.stop_requested = False
        self.ckpt = None

    def close_checkpoints(self) -> None:
        if self.ckpt is not None:
            self.ckpt.close()

    def check_resume_steps(self) -> None:
        """A resumed run must have env steps left to train (or, trained to the end, be missing its summary)."""
        from tqc_jax.checkpoint import list_steps

        steps = list_steps(self.run_dir / "checkpoints")
        if not steps:
            return  # `start` names the missing checkpoint
        done, total = steps[-1], self.program.total_env_steps
        per_seed = " per seed" if self.k > 1 else ""
        if done > total:
            raise RunError(f"--resume {self.run_dir}: the run has trained {done:,} env steps{per_seed}, more than "
                           f"--total-steps {self.cfg.loop.total_steps:,} ({total:,} in whole chunks); pass a larger "
                           "--total-steps to continue it")
        if done == total and finished_steps(self.run_dir) >= total:
            raise RunError(f"--resume {self.run_dir}: the run already finished its {total:,} env steps{per_seed}; "
                           "pass a larger --total-steps to continue it")

    # ------------------------------------------------------------------------------------------- start
    def announce(self) -> None:
        from tqc_jax.programs import describe_buffer

        spec, cfg, k, program = self.spec, self.cfg, self.k, self.program
        what = f", {k} seeds {program.seeds} vmapped" if k > 1 else ""
        self.say(f"tqc-jax {cfg.algo} on {cfg.env}{what} | device: {self.device}")
        if program.num_devices > 1 or spec.host_env:
            self.say(program.describe())
        self.say(json.dumps({"train": to_dict(cfg), "checkpoint": dataclasses.asdict(spec.checkpoint), "num_seeds": k},
                            default=str))
        if self.her_note:
            self.say(self.her_note)
        self.say(describe_buffer(program))
        loop = cfg.loop
        self.say(f"{program.total_env_steps:,} env steps{' per seed' if k > 1 else ''} in chunks of "
                 f"{loop.steps_per_chunk} vector steps x {loop.num_envs} envs; {loop.grad_updates_per_step} updates "
                 f"of batch {loop.batch_size} per vector step")

    def start(self):
        """The carry to train from (restored or new), compiled; the checkpointer and the logs opened."""
        from tqc_jax.checkpoint import Checkpointer

        spec, program = self.spec, self.program
        self.announce()
        program.check_fits()
        self.ckpt = Checkpointer(self.run_dir / "checkpoints", keep=spec.checkpoint.keep,
                                 save_buffer=spec.checkpoint.save_buffer, algo=spec.cfg.algo)
        if spec.resume:
            meta = self.ckpt.read_meta()
            # A checkpoint without its buffer restores into a fresh (empty) buffer: the template must be concrete.
            template = program.restore_template() if meta.get("buffer_saved", True) else program.init()
            carry, meta = self.ckpt.restore(template)
            self.histories = meta.get("histories") or [list(meta.get("history", []))]
            if len(self.histories) != self.k:
                raise RunError(f"--resume {self.run_dir}: the checkpoint holds {len(self.histories)} seed(s), not {self.k}")
            self.say(f"resumed {self.run_dir} at env step {program.env_steps(carry):,}")
        else:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            carry = program.init()
        times = program.compile(carry)
        if "chunk" in times:
            self.say(f"compiled the training chunk in {times['chunk']:.1f} s; the evaluation compiles in the background")
        self.loggers = self.open_loggers(program.env_steps(carry) if spec.resume else None)
        return carry

    def open_loggers(self, resume_step: Optional[int]) -> list:
        from tqc_jax.logger import RunLogger, write_config

        spec, cfg, program = self.spec, self.cfg, self.program
        stored = {"train": to_dict(cfg), "algo": cfg.algo, "host_env": spec.host_env, "num_seeds": self.k,
                  "seeds": program.seeds, "checkpoint": dataclasses.asdict(spec.checkpoint),
                  "log": dataclasses.asdict(spec.log), "versions": self.versions, "device": self.device,
                  "devices": program.num_devices}
        if spec.resume:  # what the interrupted run stored stays in config.json (a changed one goes to config.<n>.json)
            stored = json.loads((self.run_dir / "config.json").read_text())
        sinks = {"tensorboard": spec.log.tensorboard, "wandb_project": spec.log.wandb_project,
                 "resume_step": resume_step}
        if self.k == 1:
            return [RunLogger(self.run_dir, stored, **sinks)]
        write_config(self.run_dir, stored)
        loggers = []
        for s in program.seeds:
            seed_cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, seed=s))
            loggers.append(RunLogger(self.run_dir / f"seed_{s}", dict(stored, train=to_dict(seed_cfg), seed=s), **sinks))
        return loggers

    # ------------------------------------------------------------------------------------------- train
    def meta(self) -> dict:
        m = {"config": to_dict(self.cfg), "versions": self.versions,
             "buffer_saved": self.spec.checkpoint.save_buffer, "seeds": self.program.seeds}
        if self.k == 1:
            m["history"] = self.histories[0]
        else:
            m["histories"] = self.histories
        return m

    def on_sigint(self, signum, frame) -> None:  # first Ctrl-C: finish the chunk, checkpoint, export; second: abort
        if self.stop_requested:
            raise KeyboardInterrupt
        self.stop_requested = True
        print("\nstopping after this chunk (Ctrl-C again to abort without saving)", file=sys.stderr, flush=True)

    def train(self, carry, hooks: Sequence[ChunkHook] = ()):
        from tqc_jax.driver import run

        start = self.program.env_steps(carry)
        self.progress = Progress(self.program.total_env_steps, start, self.spec.log.progress_bar)
        self.totals = [sum(h.get("updates", 0) for h in hist) for hist in self.histories]
        self.offsets = [hist[-1]["wall_time"] if hist else 0.0 for hist in self.histories]
        every = self.spec.checkpoint.every
        self.next_ckpt = ((start // every) + 1) * every if every else None
        self.hooks = list(hooks)
        previous = signal.signal(signal.SIGINT, self.on_sigint) if self.spec.handle_sigint else None
        try:
            carry, _ = run(self.program, carry, on_chunk=self.on_chunk, started_at=self.t_run_perf)
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
            self.progress.close()
        return carry

    def on_chunk(self, carry, step: int, ms: List[Dict[str, float]]) -> bool:
        """The per-chunk bookkeeping: totals, timings, hooks, logs, progress, checkpoints, stop conditions."""
        program, times = self.program, self.program.compile_times
        for i, m in enumerate(ms):
            self.totals[i] += m.get("updates", 0)
            m["total_updates"] = self.totals[i]
            m["wall_time"] = m["wall_time"] + self.offsets[i]
        if "evaluate" in times and "compile_evaluate_s" not in self.reported:
            self.reported["compile_evaluate_s"] = times["evaluate"]
            self.say(f"evaluation program compiled in {times['evaluate']:.1f} s (in the background)")
        if "chunk" in times and "first_chunk_s" not in self.reported:
            self.reported["first_chunk_s"] = time.monotonic() - self.t_run
            self.say(f"first chunk done {self.reported['first_chunk_s']:.1f} s after the run started")
        stop = any([bool(h(carry, step, ms)) for h in self.hooks])
        for i, (m, logger) in enumerate(zip(ms, self.loggers)):
            self.histories[i].append(dict(m))
            logger.log(step, {key: v for key, v in m.items() if key != "seed"})
        shown = ms[0] if self.k == 1 else dict(
            {key: mean_std([m.get(key) for m in ms])["mean"] for key in ("eval_return", "eval_success", "sps")
             if any(key in m for m in ms)}, total_updates=self.totals[0])
        self.progress.update(step, shown)
        if (self.next_ckpt is not None and self.next_ckpt <= step < program.total_env_steps
                and not self.multi_host):
            self.ckpt.save(step, carry, self.meta())
            while self.next_ckpt <= step:
                self.next_ckpt += self.spec.checkpoint.every
        if self.spec.max_minutes is not None and time.monotonic() - self.t_run > 60 * self.spec.max_minutes:
            self.say(f"stopping at env step {step:,}: --max-minutes {self.spec.max_minutes} reached")
            return True
        return stop or self.stop_requested

    # ------------------------------------------------------------------------------------------ finish
    def finish(self, carry) -> RunResult:
        from tqc_jax.driver import has_eval

        program, histories = self.program, self.histories
        final_step = program.env_steps(carry)
        if histories[0] and not has_eval(histories[0][-1]):
            # Stopped early (--max-minutes, Ctrl-C, a hook): evaluate the final policy too, so the summary reports it.
            for hist, logger, ev in zip(histories, self.loggers, program.evaluate(carry, final_step)):
                hist[-1].update(ev)
                logger.amend(final_step, ev)  # joins the last chunk's row (logged at final_step)
        if self.ckpt.latest_step() != final_step and not self.multi_host:
            self.ckpt.save(final_step, carry, self.meta())
        self.ckpt.close()
        finals = final_metrics(histories)
        per_seed = [self.close_seed(i, carry, final_step, finals[i]) for i in range(self.k)]
        if self.k == 1:
            summary = per_seed[0]
            self.say(f"done: {final_step:,} env steps; {summary_line(histories[0][-1] if histories[0] else {})}; "
                     f"run dir {self.run_dir}")
        else:
            summary = write_seed_summary(self.run_dir, self.cfg, program, histories, per_seed, finals, final_step,
                                         time.monotonic() - self.t_run)
            key, over = program.loop.main_metric, summary["final_mean_std"]
            if key in over:
                self.say(f"done: {final_step:,} env steps x {self.k} seeds; {key} {over[key]['mean']:.3f} +- "
                         f"{over[key]['std']:.3f}; run dir {self.run_dir}")
        return RunResult(summary=summary, histories=histories, program=program, carry=carry, run_dir=self.run_dir)

    def close_seed(self, i: int, carry, final_step: int, final: Dict[str, float]) -> Dict[str, Any]:
        """Seed i's summary.json and curve (through its logger) and its exported policy."""
        program, hist, logger = self.program, self.histories[i], self.loggers[i]
        summary = {"env": self.cfg.env, "algo": self.cfg.algo, "seed": program.seeds[i], "env_steps": final_step,
                   "wall_time_s": hist[-1].get("wall_time") if hist else None, "final": final,
                   "best_eval_return": max((h["eval_return"] for h in hist if "eval_return" in h), default=None),
                   "best_eval_success": max((h["eval_success"] for h in hist if "eval_success" in h), default=None),
                   "device": self.device, "devices": program.num_devices, "versions": self.versions,
                   "compile_s": dict(program.compile_times), "first_chunk_s": self.reported.get("first_chunk_s"),
                   "run_dir": str(logger.run_dir)}
        if self.spec.log.export_policy:
            from tqc_jax.policy import export_policy

            export_policy(program, program.agent_state(carry, i), logger.run_dir / "policy", overwrite=True)
            summary["policy"] = str(logger.run_dir / "policy")
        logger.close(summary)
        return summary


def write_seed_summary(run_dir: Path, cfg: TrainConfig, program, histories, per_seed, finals, final_step: int,
                       wall_time: float) -> dict:
    """The K-seed files at the top of RUN_DIR: metrics.csv (seed column), curves.png, summary.json."""
    from tqc_jax import plots
    from tqc_jax.logger import RESERVED, atomic_write_text, columns, csv_text

    k = len(histories)
    rows = [dict(m, step=m["env_steps"]) for hist in histories for m in hist]
    cols = ["seed", "step"] + [c for c in columns(rows) if c not in ("seed", "step") + RESERVED]
    atomic_write_text(run_dir / "metrics.csv", csv_text(rows, cols))
    key = program.loop.main_metric
    curve = seed_curves(histories, key)
    plots.plot_learning_curves({f"{cfg.algo} ({k} seeds)": curve}, run_dir / "curves.png", ylabel=key, title=cfg.env)
    over = {m: mean_std([f.get(m) for f in finals]) for m in sorted({m for f in finals for m in f})}
    summary = {"env": cfg.env, "algo": cfg.algo, "num_seeds": k, "seeds": program.seeds, "env_steps": final_step,
               "wall_time_s": wall_time, "final_mean_std": over, "per_seed": per_seed,
               "auc_" + key: auc_summary(curve), "device": describe_device(), "versions": package_versions(),
               "compile_s": dict(program.compile_times), "run_dir": str(run_dir)}
    atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2, sort_keys=True, default=str))
    return summary


__all__ = ["RunSpec", "RunResult", "RunError", "RunWriter", "train_run", "build_program", "check_run_dir", "check_can_create",
           "default_run_dir", "describe_device", "finished_steps", "Progress", "summary_line"]
