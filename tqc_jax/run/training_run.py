"""One training run, start to end: `train_spec(RunSpec(...))` checks the spec and builds its program
(`tqc_jax.run.spec.prepare`), restores or initialises, compiles, trains it with the host driver
(`tqc_jax.training.driver.train_chunks`) and writes its run directory; the steps are `TrainingRun`'s. It is what
`scripts/train.py` (`tqc_jax.cli.main`), `--num-seeds K` and the experiment grid (`tqc_jax.experiments.grid`)
call. What it uses, one concern each: `tqc_jax.run.spec` (the spec, the checks of it and its directory, and
its program), `tqc_jax.run.console` (what it prints), `tqc_jax.run.outputs` (the loggers and
summaries), `tqc_jax.run.checkpoint`. RUN_DIR holds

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
`tqc_jax.run.logger`) and writes its settings to config.<n>.json with what changed (`tqc_jax.run.outputs`), and
the final evaluation of a stopped run joins the last chunk's row; a resume that passes over a damaged config
file or an unfinished checkpoint, or has no finished checkpoint to go on from, keeps them beside the new files
and says so in one line on stderr (`tqc_jax.run.salvage`). A run dir has one writer: the run locks it
(`tqc_jax.run.lock`) after the checks and checks it again under the lock; another run's lock is one line naming
its pid and host. A run whose directory (or config.json, checkpoints/) is deleted or replaced under it stops
before its next write with one line (`LockError`), not "done".

Multi-process runs (`--distributed`, `tqc_jax.training.processes`): every process runs `train_spec` with the same
spec (compared at the start: one line naming the first difference; a default run dir is process 0's) and
takes every step together: the checks before anything is written (a failure on one process stops all),
the restore, the chunks, the evaluations, the checkpoints (each process writes its shards) and the stop
(Ctrl-C, --max-minutes, a hook or a SIGTERM on any process stops all after the same chunk, with the final
evaluation, checkpoint and export of a stopped run). Only process 0 prints and
writes the run's files (config, logs, curves, summaries, the exported policy); the others write nothing but
their checkpoint shards.
"""

from __future__ import annotations

import dataclasses
import signal
import sys
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

from tqc_jax.config import to_dict
from tqc_jax.run.console import Progress, start_lines, summary_line
from tqc_jax.run.outputs import (describe_device, open_loggers, resume_record, run_settings, seed_summary,
                                  write_seed_summary)
from tqc_jax.run.lock import RunLock
from tqc_jax.run.salvage import set_aside_for_resume
from tqc_jax.run.spec import (RunError, RunResult, RunSpec, check_resume, check_run_dir, prepare, seed_dirs,
                              shared_spec)
from tqc_jax.run.stats import final_metrics, mean_std
from tqc_platform import package_versions, startup

ChunkHook = Callable[[Any, int, List[Dict[str, float]]], Any]


def train_spec(spec: RunSpec, hooks: Sequence[ChunkHook] = (), say: Optional[Callable[[str], None]] = None,
               program=None) -> RunResult:
    """Trains `spec` and writes its run directory (see the module docstring). `hooks(carry, step, ms)` run
    after every chunk, before its metrics are logged (`ms`: one dict per seed, which a hook may add metrics
    to); one returning True stops the run. `program`: the one `build_program(spec)` returns, if already built."""
    run = TrainingRun(spec, program=program, say=say)  # checked, built and locked (or raised, unlocked)
    try:
        carry = run.start()
        carry = run.train(carry, hooks)
        return run.finish(carry)
    except Exception:
        if run.lock is not None:  # a write that failed because the run dir went away under it (between two
            run.lock.check()  # checks) ends as that: one line, not the write's traceback
        raise
    finally:
        run.close()  # also on an error: no checkpoint manager outlives the run, and the lock is given back


class TrainingRun:
    """The steps of `train_spec`: `__init__` checks the spec and its directory, builds the program
    (`tqc_jax.run.spec.prepare`) and locks the directory (`lock_run_dir`; nothing else written yet), `start`
    restores or initialises, compiles and opens the logs, `train` runs the driver with the per-chunk
    bookkeeping (`on_chunk`), `finish` evaluates a stopped run, checkpoints, exports and writes the summaries;
    `close` closes the checkpointer and gives the lock back."""

    def __init__(self, spec: RunSpec, program=None, say: Optional[Callable[[str], None]] = None):
        from tqc_jax.training import processes as distributed

        self.t_run, self.t_run_perf = time.monotonic(), time.perf_counter()  # the run's clock: compilation counts
        self.primary = distributed.is_primary()  # process 0 (or the only one): prints and writes the run's files
        self.multi_process = distributed.process_count() > 1
        self.say = (say or (lambda line: print(line, flush=True))) if self.primary else (lambda line: None)
        if self.multi_process:
            spec = shared_spec(spec)
        # A failure on one process (a path its host sees differently, ...) stops every process here. The spec's
        # types are checked first (`check_spec` inside `prepare`), before anything here reads its fields.
        self.run_dir, self.program, self.her_note = distributed.agree(lambda: prepare(spec, program), "checking the run")
        startup.CLOCK.mark("env and program")  # one of the startup phases the start lines list
        self.spec, self.cfg, self.k = spec, spec.cfg, spec.num_seeds
        self.histories: List[List[Dict[str, float]]] = [[] for _ in range(self.k)]
        self.versions, self.device = package_versions(), describe_device()  # once per run, for every file
        self.reported: Dict[str, float] = {}
        self.stop_requested = False
        self.sigterm_received = False  # a multi-process run's SIGTERM (a preemption notice): stop after the chunk
        self.ckpt, self.lock = None, None
        self.lock = distributed.agree(self.lock_run_dir, "locking its run directory")  # the last step: nothing after
        # it can fail and leave the lock taken

    def lock_run_dir(self) -> Optional[RunLock]:
        """Process 0's lock of the run directory (`tqc_jax.run.lock`; the other processes of a multi-process run
        take none), and the directory's checks again under it: what another writer may have changed between
        the first checks and the lock (a run that finished, a new run's files) is seen now. A resume then moves
        its damaged config files and unfinished checkpoints aside (`tqc_jax.run.salvage`), one line on stderr
        for each finding."""
        if not self.primary:
            return None
        lock = RunLock.take(self.run_dir)
        try:
            check_run_dir(self.run_dir, self.spec.resume, locked=True)
            if self.spec.resume:
                check_resume(self.run_dir, self.program, self.cfg.loop.total_steps)
                for line in set_aside_for_resume(self.run_dir, seed_dirs(self.run_dir, self.program.seeds)):
                    print(f"warning: {line}", file=sys.stderr, flush=True)  # one line per finding
        except BaseException:
            lock.release()
            raise
        line = lock.describe_takeover()
        if line:
            self.say(line)
        return lock

    def close(self) -> None:
        """Closes the checkpointer and gives the run directory's lock back (every way out of `train_spec`)."""
        try:
            if self.ckpt is not None:
                self.ckpt.close()
        finally:
            if self.lock is not None:
                self.lock.release()

    # ------------------------------------------------------------------------------------------- start
    def start(self):
        """The carry to train from (restored or new), compiled; the checkpointer and the logs opened."""
        from tqc_jax.training import processes as distributed
        from tqc_jax.run.checkpoint import Checkpointer

        spec, program = self.spec, self.program
        for line in start_lines(spec, program, self.device, distributed.process_count(), self.her_note):
            self.say(line)
        distributed.agree(program.check_fits, "checking that the replay buffer fits")  # memory is per process
        self.ckpt = Checkpointer(self.run_dir / "checkpoints", keep=spec.checkpoint.keep,
                                 save_buffer=spec.checkpoint.save_buffer, algo=spec.cfg.algo)
        resume_from = spec.resume and distributed.agree(self.ckpt.latest_step, "listing its checkpoints") is not None
        if resume_from:
            carry = distributed.agree(self.restore, "restoring the checkpoint")  # each process checks its shards
            self.say(f"resumed {self.run_dir} at env step {program.env_steps(carry):,}")
        else:  # a resume without a finished checkpoint starts again from env step 0 (said on stderr by `lock_run_dir`)
            carry = program.init()  # the run dir exists: `lock_run_dir` made it
        self.program = program = program.compile(carry)  # the compiled copy: what trains and evaluates
        times = program.compile_times
        if "chunk" in times:
            self.say(f"compiled the training chunk (its evaluation inside) in {times['chunk']:.1f} s")
        self.check_still_there()  # the compilation may have taken minutes
        self.loggers = open_loggers(spec, program, self.run_dir, self.settings(program.env_steps(carry)),
                                    program.env_steps(carry) if spec.resume else None, writes=self.primary)
        if self.lock is not None:
            for name in ("config.json", "checkpoints"):
                self.lock.watch(self.run_dir / name)
        return carry

    def settings(self, step: int) -> dict:
        """What the loggers write as the run's config file: a new run's settings (config.json), or a resume's
        with what changed since the run's previous settings (config.<n>.json, and one line saying what)."""
        settings = run_settings(self.spec, self.program, self.versions, self.device)
        if self.spec.resume and self.primary:
            settings, line = resume_record(self.run_dir, settings, step)
            self.say(line)
        return settings

    def restore(self):
        """The carry of the newest checkpoint (and the histories it holds)."""
        program = self.program
        meta = self.ckpt.read_meta()
        # A checkpoint without its buffer restores into a fresh (empty) buffer: the template must be concrete.
        template = program.restore_template() if meta.get("buffer_saved", True) else program.init()
        carry, meta = self.ckpt.restore(template)
        self.histories = meta.get("histories") or [list(meta.get("history", []))]
        if len(self.histories) != self.k:
            raise RunError(f"--resume {self.run_dir}: the checkpoint holds {len(self.histories)} seed(s), not {self.k}")
        return carry

    # ------------------------------------------------------------------------------------------- train
    def meta(self) -> dict:
        spec = self.spec
        m = {"config": to_dict(self.cfg), "versions": self.versions,
             "buffer_saved": spec.checkpoint.save_buffer, "seeds": self.program.seeds,
             "settings": {"algo": self.cfg.algo, "host_env": spec.host_env, "num_seeds": self.k,  # a resume whose
                          "devices": self.program.num_devices, "checkpoint": dataclasses.asdict(spec.checkpoint),
                          "log": dataclasses.asdict(spec.log)}}  # config files are gone takes them from here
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

    def on_sigterm(self, signum, frame) -> None:
        """SIGTERM in a multi-process run (a preemption notice, `scancel`, a launcher stopping the job): every
        process stops after the chunk in which any process got it (`on_chunk` reduces the flag over processes),
        with the final evaluation, checkpoint and export. In place of JAX's preemption notifier, which
        `jax.distributed.initialize` installs: its notice reaches the other processes asynchronously, so the
        chunk a run stopped after depended on timing."""
        self.sigterm_received = True

    def train(self, carry, hooks: Sequence[ChunkHook] = ()):
        from tqc_jax.training.driver import train_chunks

        start = self.program.env_steps(carry)
        self.progress = Progress(self.program.loop.total_env_steps, start, self.spec.log.progress_bar,
                                 quiet=not self.primary)
        self.totals = [sum(h.get("updates", 0) for h in hist) for hist in self.histories]
        self.offsets = [hist[-1]["wall_time"] if hist else 0.0 for hist in self.histories]
        every = self.spec.checkpoint.every
        self.next_ckpt = ((start // every) + 1) * every if every else None
        self.hooks = list(hooks)
        previous = signal.signal(signal.SIGINT, self.on_sigint) if self.spec.handle_sigint else None
        previous_term = signal.signal(signal.SIGTERM, self.on_sigterm) if self.multi_process else None
        try:
            carry, _ = train_chunks(self.program, carry, on_chunk=self.on_chunk, started_at=self.t_run_perf)
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
            if previous_term is not None:
                signal.signal(signal.SIGTERM, previous_term)
            self.progress.close()
        return carry

    def on_chunk(self, carry, step: int, ms: List[Dict[str, float]]) -> bool:
        """The per-chunk bookkeeping: totals, timings, hooks, logs, progress, checkpoints, stop conditions."""
        program, times = self.program, self.program.compile_times
        for i, m in enumerate(ms):
            self.totals[i] += m.get("updates", 0)
            m["total_updates"] = self.totals[i]
            m["wall_time"] = m["wall_time"] + self.offsets[i]
        if "chunk" in times and "first_chunk_s" not in self.reported:
            self.reported["first_chunk_s"] = time.monotonic() - self.t_run
            self.say(f"first chunk done {self.reported['first_chunk_s']:.1f} s after the run started")
        stop = any([bool(h(carry, step, ms)) for h in self.hooks])
        self.check_still_there()  # before this chunk's writes
        for i, (m, logger) in enumerate(zip(ms, self.loggers)):
            self.histories[i].append(dict(m))
            logger.log(step, {key: v for key, v in m.items() if key != "seed"})
        shown = ms[0] if self.k == 1 else dict(
            {key: mean_std([m.get(key) for m in ms])["mean"] for key in ("eval_return", "eval_success", "sps")
             if any(key in m for m in ms)}, total_updates=self.totals[0])
        self.progress.update(step, shown)
        if self.next_ckpt is not None and self.next_ckpt <= step < program.loop.total_env_steps:
            self.save(step, carry)
            while self.next_ckpt <= step:
                self.next_ckpt += self.spec.checkpoint.every
        time_up = self.spec.max_minutes is not None and time.monotonic() - self.t_run > 60 * self.spec.max_minutes
        if time_up:
            self.say(f"stopping at env step {step:,}: --max-minutes {self.spec.max_minutes} reached")
        return self.agreed_stop(step, stop or self.stop_requested or time_up)

    def agreed_stop(self, step: int, stop: bool) -> bool:
        """Whether the run stops after this chunk: in a multi-process run, when any process stops (clocks, signals
        and hooks may differ between processes: all stop, or none) or got a SIGTERM."""
        if not self.multi_process:
            return stop
        from tqc_jax.training import processes as distributed

        here = stop
        if distributed.any_process(self.sigterm_received):  # a SIGTERM to any process: all stop here
            self.say(f"stopping at env step {step:,}: a process got SIGTERM (a preemption?)")
            here = stop = True
        stop = distributed.any_process(stop)
        if stop and not here:
            self.say(f"stopping at env step {step:,}: another process stopped the run (Ctrl-C, --max-minutes "
                     "or a hook there)")
        return stop

    def save(self, step: int, carry) -> None:
        """A checkpoint of `carry` at `step` (every process writes its shards in a multi-process run), once the
        run dir is seen to be still there; its checkpoints/ folder is then watched too."""
        self.check_still_there()
        self.ckpt.save(step, carry, self.meta())
        if self.lock is not None:
            self.lock.watch(self.run_dir / "checkpoints")

    def check_still_there(self) -> None:
        """Before each write: the run stops with one line (`tqc_jax.run.lock.LockError`, exit status 2 at the
        CLI) when its directory was deleted or replaced since it was locked, or its config.json or checkpoints/
        were (`RunLock.check`), instead of re-creating them and calling the run done. Process 0 looks; in a
        multi-process run its finding stops every process."""
        from tqc_jax.training import processes as distributed

        distributed.agree(lambda: self.lock.check() if self.lock is not None else None, "checking its run directory")

    # ------------------------------------------------------------------------------------------ finish
    def finish(self, carry) -> RunResult:
        from tqc_jax.training.driver import has_eval

        program, histories = self.program, self.histories
        final_step = program.env_steps(carry)
        self.check_still_there()
        if histories[0] and not has_eval(histories[0][-1]):
            # Stopped early (--max-minutes, Ctrl-C, a hook): evaluate the final policy too, so the summary reports it.
            carry, evs = program.evaluate(carry, final_step)  # the carry is donated: use the returned one
            for hist, logger, ev in zip(histories, self.loggers, evs):
                hist[-1].update(ev)
                logger.amend(final_step, ev)  # joins the last chunk's row (logged at final_step)
        if self.ckpt.latest_step() != final_step:
            self.save(final_step, carry)
        self.ckpt.close()
        self.check_still_there()  # before the summaries and the export
        finals = final_metrics(histories)
        per_seed = [self.close_seed(i, carry, final_step, finals[i]) for i in range(self.k)]
        if self.k == 1:
            summary = per_seed[0]
            self.say(f"done: {final_step:,} env steps; {summary_line(histories[0][-1] if histories[0] else {})}; "
                     f"run dir {self.run_dir}")
        elif not self.primary:
            summary = {"num_seeds": self.k, "seeds": program.seeds, "env_steps": final_step, "per_seed": per_seed}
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
        logger = self.loggers[i]
        summary = seed_summary(self.cfg, self.program, i, self.histories[i], final_step, final, self.device,
                               self.versions, self.reported.get("first_chunk_s"), logger.run_dir)
        if self.spec.log.export_policy:
            from tqc_jax.run.policy import export_policy

            if self.primary:
                export_policy(self.program.loop, self.program.agent_state(carry, i), logger.run_dir / "policy",
                              overwrite=True, seed=self.program.seeds[i])
            summary["policy"] = str(logger.run_dir / "policy")
        logger.close(summary)
        return summary


__all__ = ["TrainingRun", "train_spec", "ChunkHook"]
