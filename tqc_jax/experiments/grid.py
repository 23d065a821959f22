"""A grid of cells (algorithms x TQC ablations), each trained with K vmapped seeds (`tqc_jax.training.programs`).

    python -m tqc_jax.experiments.grid --env inverted_pendulum --algos tqc sac --drop-per-critic 0 2 5 \\
        --num-seeds 3 --out-dir runs/grid

Every cell starts from the env's preset; a TQC cell changes N (n_quantiles), d (drop_per_critic) and N_c
(n_critics); baselines take the preset's shared fields (`config.agent_config_for`). `--tqc-grid axes` (default)
varies one factor at a time around the preset's values, `product` takes every combination. All cells are
validated before anything runs. Each cell is an ordinary run directory (`tqc_jax.run.training_run`) under
OUT_DIR/cells/<label>/ (per-seed logs, exported policies, checkpoints); OUT_DIR gets results.json /
results.md (rewritten after every cell), curves.png, bias.png and a log line per evaluation on stdout.
A grid continues where it stopped: finished cells are kept (never re-run), a cell stopped by `--max-minutes`
resumes from its checkpoint, and a cell directory without checkpoint or summary is refused, not overwritten.

`--utd 0.008 0.03 0.125 0.5` adds updates per env step as an axis: every cell above at each value's loop settings
(`tqc_jax.experiments.utd`: 128 envs, batch 1024, 1 / 4 / 16 / 64 updates per vector step, the preset's
learning_starts), value by value in the order given; labels, cell directories and results entries name the value
(`tqc N=25 d=2 Nc=3 utd0.125`, cells/tqc_N=25_d=2_Nc=3_utd0.125/, "utd": 0.125).
"""

from __future__ import annotations

import dataclasses
import itertools
import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, List, Literal, Optional, Sequence, Tuple

from tqc_jax.agents import registry
from tqc_jax.config import (CheckpointConfig, ConfigError, LogConfig, Physics, TQCConfig, TrainConfig,
                            agent_config_for)
from tqc_jax.experiments import utd
from tqc_platform.errors import InputError


@dataclass(frozen=True)
class GridConfig:
    """Which cells, how many seeds, how long."""

    env: str = "inverted_pendulum"
    algos: Tuple[str, ...] = ("tqc", "sac")
    n_quantiles: Tuple[int, ...] = ()
    """TQC N values (empty: the preset's)."""
    drop_per_critic: Tuple[int, ...] = ()
    """TQC d values (empty: the preset's)."""
    n_critics: Tuple[int, ...] = ()
    """TQC N_c values (empty: the preset's)."""
    adaptive_drop: bool = False
    """Every TQC cell with the adaptive d (`TQCConfig.adaptive_drop`, its other fields the defaults), starting from
    the cell's d; labels end in "adaptive"."""
    tqc_grid: Literal["axes", "product"] = "axes"
    """axes: vary one TQC factor at a time around the preset; product: every combination."""
    order: Literal["main-first", "given"] = "main-first"
    """main-first: the preset's TQC cell and the baselines, then the TQC ablations; given: as listed."""
    num_seeds: int = 3
    """K seeds per cell, trained as one vmapped program."""
    seed: int = 0
    """Base seed: a cell's seeds are seed, seed + 1, ..., seed + K - 1 (the same in every cell)."""
    total_steps: Optional[int] = None
    """Env steps per run (default: the preset's)."""
    num_envs: Optional[int] = None
    """Envs per seed (default: the preset's); not with `utd`, whose values set it."""
    utd: Tuple[float, ...] = ()
    """Updates per env step as an axis (empty: the preset's loop): each value one combination of num_envs, batch_size,
    grad_updates_per_step and learning_starts from the table of `tqc_jax.experiments.utd` (0.008, 0.03, 0.125, 0.5);
    every cell at every value, each value its own program."""
    eval_every: Optional[int] = None
    num_eval_envs: Optional[int] = None
    physics: Physics = "default"
    """Every cell's MJX solver options (`TrainConfig.physics`): default, playground or cheap, the last two for hopper,
    walker2d and halfcheetah only (envs/locomotion.py)."""
    overestimation: bool = True
    """Measure the critic's bias (Q - MC return) at every evaluation (`overestimation.BiasProbe`)."""
    bias_episodes: int = 8
    """Deterministic episodes per seed for the bias measurement."""
    tail_tol: float = 0.01
    """Truncated episodes: only steps with gamma^(steps left) <= tail_tol count (see overestimation)."""
    out_dir: Path = Path("runs/grid")
    """Results, figures and one run directory per cell (cells/<label>/)."""
    max_minutes: Optional[float] = None
    """Stop after this much wall-clock: the running cell is checkpointed, and the next call with the same
    arguments keeps the finished cells and resumes that one."""
    checkpoint_every: int = 0
    """Env steps between a cell's checkpoints (0: when it stops, and at its end)."""
    checkpoint_buffer: bool = True
    """Keep the replay buffers in the cells' checkpoints (an exact resume; off: resume with empty buffers)."""
    vmap_values: bool = False
    """Train cells that differ only in hyperparameter values (learning rates, tau, gamma, TQC's d; not N or N_c,
    which change shapes) as ONE vmapped program of cells x seeds (`programs.HParamTrainer`); each cell keeps its own
    run directory. Off: each cell is its own program of K vmapped seeds."""
    dry_run: bool = False
    """Only validate and list the cells (with their env steps and seeds, their programs and the GPU time estimate),
    then exit."""

    def __post_init__(self):
        if not self.algos:
            raise ConfigError("GridConfig.algos must name at least one algorithm")
        for a in self.algos:
            if a not in registry.names():
                raise ConfigError(f"GridConfig.algos: {a!r} is not one of {', '.join(registry.names())}")
        for name in ("n_quantiles", "n_critics"):
            for v in getattr(self, name):
                if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                    raise ConfigError(f"GridConfig.{name} values must be positive integers, got {v!r}")
        for v in self.drop_per_critic:
            if not isinstance(v, int) or isinstance(v, bool) or v < 0:
                raise ConfigError(f"GridConfig.drop_per_critic values must be non-negative integers, got {v!r}")
        for name in ("num_seeds", "bias_episodes"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ConfigError(f"GridConfig.{name} must be a positive integer, got {v!r}")
        if self.max_minutes is not None and not self.max_minutes > 0:
            raise ConfigError(f"GridConfig.max_minutes must be positive, got {self.max_minutes!r}")
        if not isinstance(self.checkpoint_every, int) or self.checkpoint_every < 0:
            raise ConfigError(f"GridConfig.checkpoint_every must be a non-negative integer, got {self.checkpoint_every!r}")
        if not 0.0 < self.tail_tol < 1.0:
            raise ConfigError(f"GridConfig.tail_tol must be in (0, 1), got {self.tail_tol!r}")
        if self.order not in ("main-first", "given"):
            raise ConfigError(f"GridConfig.order must be main-first or given, got {self.order!r}")
        if self.tqc_grid not in ("axes", "product"):
            raise ConfigError(f"GridConfig.tqc_grid must be axes or product, got {self.tqc_grid!r}")
        utd.check(self.utd)
        if self.utd and self.num_envs is not None:
            raise ConfigError(f"--num-envs {self.num_envs} and --utd: each --utd value sets the envs per seed "
                              "(tqc_jax/experiments/utd.py); leave out --num-envs")


@dataclass(frozen=True)
class Cell:
    label: str
    cfg: TrainConfig
    utd: Optional[float] = None
    """The cell's --utd value (None: the preset's loop)."""


def _tqc_label(a: TQCConfig) -> str:
    return f"tqc N={a.n_quantiles} d={a.drop_per_critic} Nc={a.n_critics}" + (" adaptive" if a.adaptive_drop else "")


def base_config(grid: GridConfig, base: Optional[TrainConfig] = None) -> TrainConfig:
    """The preset of `grid.env` (or `base`) with the grid's loop overrides and base seed."""
    from tqc_jax.config.presets import preset

    cfg = base if base is not None else preset(grid.env)
    changes = {k: v for k, v in (("total_steps", grid.total_steps), ("num_envs", grid.num_envs),
                                 ("eval_every", grid.eval_every), ("num_eval_envs", grid.num_eval_envs)) if v is not None}
    loop = dataclasses.replace(cfg.loop, seed=grid.seed, **changes)
    return dataclasses.replace(cfg, loop=loop, physics=grid.physics)


def cells(grid: GridConfig, base: Optional[TrainConfig] = None) -> List[Cell]:
    """Every cell's TrainConfig, validated (an invalid combination raises ConfigError naming it): the algorithm and
    TQC cells (`algo_cells`), at each `utd` value in turn when there are any."""
    cfg = base_config(grid, base)
    if not grid.utd:
        return algo_cells(grid, cfg)
    out: List[Cell] = []
    for value in grid.utd:
        at = dataclasses.replace(cfg, loop=utd.apply(cfg.loop, value))
        out += [Cell(f"{c.label} {utd.label(value)}", c.cfg, value) for c in algo_cells(grid, at)]
    return out


def algo_cells(grid: GridConfig, cfg: TrainConfig) -> List[Cell]:
    """The cells of `grid.algos` and the TQC factors around `cfg`, in the grid's order."""
    tqc0 = cfg.agent if isinstance(cfg.agent, TQCConfig) else agent_config_for("tqc", cfg.agent)
    if grid.adaptive_drop:
        tqc0 = dataclasses.replace(tqc0, adaptive_drop=True)
    out: List[Cell] = []
    for algo in grid.algos:
        if algo != "tqc":
            out.append(Cell(algo, dataclasses.replace(cfg, algo=algo, agent=agent_config_for(algo, cfg.agent))))
            continue
        ns = grid.n_quantiles or (tqc0.n_quantiles,)
        ds = grid.drop_per_critic or (tqc0.drop_per_critic,)
        cs = grid.n_critics or (tqc0.n_critics,)
        if grid.tqc_grid == "product":
            combos = list(itertools.product(ns, ds, cs))
        else:
            n0, d0, c0 = tqc0.n_quantiles, tqc0.drop_per_critic, tqc0.n_critics
            combos = [(n0, d0, c0)] * (not (grid.n_quantiles or grid.drop_per_critic or grid.n_critics))
            combos += [(n, d0, c0) for n in grid.n_quantiles] + [(n0, d, c0) for d in grid.drop_per_critic]
            combos += [(n0, d0, c) for c in grid.n_critics]
        for n, d, c in dict.fromkeys(combos):
            try:
                agent = dataclasses.replace(tqc0, n_quantiles=n, drop_per_critic=d, n_critics=c)
            except ConfigError as e:
                raise ConfigError(f"grid cell N={n} d={d} Nc={c}: {e}") from None
            out.append(Cell(_tqc_label(agent), dataclasses.replace(cfg, algo="tqc", agent=agent)))
    if grid.order == "main-first":
        # The preset's TQC cell and the baselines answer the main question (TQC vs the rest): they run first,
        # then the TQC ablations, each group in the order given.
        main = _tqc_label(tqc0)
        out = ([c for c in out if c.label == main] + [c for c in out if c.cfg.algo != "tqc"]
               + [c for c in out if c.cfg.algo == "tqc" and c.label != main])
    return out


def cell_dir(grid: GridConfig, cell: Cell) -> Path:
    """OUT_DIR/cells/<label as a file name>: the cell's run directory (`tqc_jax.run.training_run`)."""
    slug = re.sub(r"[^A-Za-z0-9_.=-]+", "_", cell.label).strip("_")
    return Path(grid.out_dir) / "cells" / slug


LOOP_SETTINGS = ("num_envs", "batch_size", "grad_updates_per_step", "learning_starts")
"""The loop settings a results entry records (those a --utd value sets)."""

PROBE = "probe_"  # prefix of the bias probe's statistics in the cells' metric logs


def cell_state(grid: GridConfig, cell: Cell) -> str:
    """'new' (no directory, or an empty one), 'done' (trained to the end: its summary says so), 'partial' (checkpointed, to be
    resumed) or 'broken' (neither: stopped before its first checkpoint)."""
    from tqc_jax.training.loop import planned_env_steps
    from tqc_jax.run.spec import finished_steps

    d = cell_dir(grid, cell)
    if not d.exists() or (d.is_dir() and not any(d.iterdir())):  # empty: a cell interrupted while it compiled
        return "new"
    if finished_steps(d) >= planned_env_steps(cell.cfg):  # its summary.json says so (an unreadable one does not)
        return "done"
    ckpt = d / "checkpoints"
    if ckpt.is_dir() and any(p.name.isdigit() for p in ckpt.iterdir()):
        return "partial"
    return "broken"


def cell_spec(cell: Cell, grid: GridConfig, state: str):
    """The `RunSpec` of a cell in its state ('new' or 'partial', from `cell_state`)."""
    from tqc_jax.run.spec import RunSpec

    if state == "broken":
        raise ConfigError(f"grid cell {cell.label!r}: {cell_dir(grid, cell)} holds a run without a checkpoint or "
                          "summary (stopped before its first checkpoint); delete that directory to run the cell again")
    return RunSpec(cfg=cell.cfg, run_dir=cell_dir(grid, cell), resume=state == "partial", num_seeds=grid.num_seeds,
                   checkpoint=CheckpointConfig(every=grid.checkpoint_every, save_buffer=grid.checkpoint_buffer),
                   log=LogConfig(tensorboard=False, progress_bar=False, export_policy=True), handle_sigint=False)


def bias_probe(grid: GridConfig, program):
    """The grid's critic-bias probe of `program`'s runs, or None without `overestimation`."""
    from tqc_jax.analysis.overestimation import BiasProbe

    return BiasProbe(program, grid.bias_episodes, grid.tail_tol) if grid.overestimation else None


def cell_hook(cell: Cell, grid: GridConfig, program, log, stop: Callable[[int], bool], t0: float, stopped: dict,
              probe=None):
    """The per-chunk hook of a cell's run: its evaluation line (and the bias statistics of `probe`, default
    `bias_probe(grid, program)`, added to the metrics), and the grid's time budget: `stop(step)` True stops the run
    there (`stopped["by_budget"]` set)."""
    probe = bias_probe(grid, program) if probe is None else probe
    metric = program.loop.main_metric

    def hook(carry, step, ms):
        from tqc_jax.training.driver import has_eval

        if has_eval(ms[0]):
            line = f"[{cell.label}] step {step:,} {metric} " + " ".join(f"{m[metric]:.3g}" for m in ms)
            if probe is not None:
                stats = probe(carry, step)
                for m, st in zip(ms, stats):
                    m.update({PROBE + k: v for k, v in st.items()})
                line += " | bias(Q-MC) " + " ".join(f"{st['bias_mean']:.2f}" for st in stats)
                if "soft_bias_mean" in stats[0]:
                    line += " | soft " + " ".join(f"{st['soft_bias_mean']:.2f}" for st in stats)
            log(line + f" | {time.monotonic() - t0:.0f} s")
        if stop(step):
            stopped["by_budget"] = True
            return True
        return False

    return hook


def run_cell(cell: Cell, grid: GridConfig, log=print, deadline: Optional[float] = None,
             clock: Callable[[], float] = time.monotonic) -> Optional[Dict[str, Any]]:
    """Trains (or resumes) one cell's K seeds in its run directory; returns its results entry, or None when the
    grid's time budget stopped it first (its checkpoint is kept; the next call resumes it). The budget is checked
    after every chunk: `clock() > deadline` stops the cell there."""
    from tqc_jax.run.spec import build_program
    from tqc_jax.run.training_run import train_spec

    t0 = time.monotonic()
    state = cell_state(grid, cell)
    spec = cell_spec(cell, grid, state)
    if state == "partial":
        log(f"[{cell.label}] resuming from its checkpoint in {spec.run_dir}")
    program = build_program(spec)  # built here: the probe needs its loop and seeds
    stopped = {"by_budget": False}
    hook = cell_hook(cell, grid, program, log, lambda step: deadline is not None and clock() > deadline, t0, stopped)
    result = train_spec(spec, hooks=[hook], say=lambda line: None, program=program)
    if stopped["by_budget"] and result.summary.get("env_steps", 0) < program.loop.total_env_steps:
        log(f"[{cell.label}] stopped by the grid's time budget at env step {result.summary['env_steps']:,}; "
            "the next call resumes it")
        return None
    return cell_entry(cell, grid, result.histories, result.program, time.monotonic() - t0)


def run_group(group: List[Cell], grid: GridConfig, log=print, deadline: Optional[float] = None,
              clock: Callable[[], float] = time.monotonic) -> Optional[List[Dict[str, Any]]]:
    """Trains (or resumes) cells that differ only in hyperparameter values (`value_groups`) as ONE vmapped program
    of G x K runs (`tqc_jax.training.programs.HParamTrainer`), each cell in its own run directory, as `run_cell`
    would write it (`tqc_jax.experiments.lockstep`). Returns their entries, or None when the budget stopped them
    (all after the same chunk; each keeps its checkpoint, the next call resumes them together)."""
    import copy

    from tqc_jax.experiments.lockstep import CellView, Lockstep, SharedDecision, run_in_lockstep
    from tqc_jax.run.training_run import train_spec
    from tqc_jax.training.loop import Loop, make_agent
    from tqc_jax.training.programs import HParamTrainer

    t0 = time.monotonic()
    states = [cell_state(grid, c) for c in group]
    specs = [cell_spec(c, grid, st) for c, st in zip(group, states)]
    base = Loop(group[0].cfg)
    lockstep = Lockstep(HParamTrainer(base, [c.cfg.agent for c in group], grid.num_seeds))
    log(f"[{' | '.join(c.label for c in group)}] one program: {lockstep.group.describe()}"
        + (", resuming from their checkpoints" if states[0] == "partial" else ""))
    decide = SharedDecision(lockstep, lambda step: deadline is not None and clock() > deadline)
    stopped = {"by_budget": False}
    jobs, probes = [], {}
    for g, (cell, spec) in enumerate(zip(group, specs)):
        loop = copy.copy(base)  # the cell's config and agent, for the files its run writes
        loop.cfg, loop.agent = cell.cfg, make_agent(cell.cfg, base.obs_size, base.action_size)
        view = CellView(lockstep, g, loop)
        if cell.cfg.agent.gamma not in probes:  # one probe (one compile) per gamma: it reads nothing else that varies
            probes[cell.cfg.agent.gamma] = bias_probe(grid, view)
        hook = cell_hook(cell, grid, view, log, decide, t0, stopped, probes[cell.cfg.agent.gamma])
        jobs.append(lambda spec=spec, hook=hook, view=view: train_spec(spec, hooks=[hook], say=lambda line: None,
                                                                        program=view))
    results = run_in_lockstep(lockstep, jobs)
    steps = results[0].summary.get("env_steps", 0)
    if stopped["by_budget"] and steps < base.total_env_steps:
        log(f"[{' | '.join(c.label for c in group)}] stopped by the grid's time budget at env step {steps:,}; "
            "the next call resumes them")
        return None
    wall = time.monotonic() - t0
    return [cell_entry(c, grid, r.histories, r.program, wall) for c, r in zip(group, results)]


def train_cells(group: List[Cell], grid: GridConfig, log, deadline: Optional[float],
                clock: Callable[[], float]) -> Optional[List[Dict[str, Any]]]:
    """The entries of a group of cells trained (`run_group`, or `run_cell` for one), or None if stopped by the budget."""
    if len(group) > 1:
        return run_group(group, grid, log, deadline, clock)
    entry = run_cell(group[0], grid, log, deadline, clock)
    return None if entry is None else [entry]


def value_key(cfg: TrainConfig) -> str:
    """What a cell's program depends on besides its hyperparameter values: its config without the agent's
    `HPARAMS` (learning rates, tau, gamma, TQC's d), as a string. Cells of equal keys differ only in values, not
    shapes, and can train as one vmapped program; an agent without `HPARAMS` has no values to vary."""
    import json

    from tqc_jax.agents import registry

    d = dataclasses.asdict(cfg)
    for name in getattr(registry.agent_class(cfg.algo), "HPARAMS", ()):
        d["agent"].pop(name)
    return json.dumps(d, sort_keys=True, default=str)


def value_groups(grid: GridConfig, todo: List[Cell]) -> List[List[Cell]]:
    """The cells to train, in order, as groups: with `grid.vmap_values`, cells of equal `value_key` in the same
    state (all new, or all checkpointed at the same step) form one group (its place: its first cell's), each
    other cell a group of one. Finished cells are groups of one (kept, not trained)."""
    if not grid.vmap_values:
        return [[c] for c in todo]
    groups: Dict[Any, List[Cell]] = {}
    for i, cell in enumerate(todo):
        state = cell_state(grid, cell)
        if state not in ("new", "partial"):
            groups[("alone", i)] = [cell]
            continue
        step = latest_checkpoint(cell_dir(grid, cell)) if state == "partial" else 0
        groups.setdefault((value_key(cell.cfg), state, step), []).append(cell)
    return list(groups.values())


def gpu_estimate(grid: GridConfig, todo: List[Cell]) -> List[str]:
    """The grid's GPU time estimate, per program (a cell of K seeds, or a group of cells with `vmap_values`) and in
    total, from the env steps each still has to run (`tqc_jax.experiments.rates`)."""
    from tqc_jax.experiments import rates
    from tqc_jax.training.loop import planned_env_steps

    out = []
    for group in value_groups(grid, todo):
        cell = group[0]
        state = cell_state(grid, cell)
        if state == "done":
            continue
        done = latest_checkpoint(cell_dir(grid, cell)) if state == "partial" else 0
        out.append(rates.estimate(" | ".join(c.label for c in group), cell.cfg.env, cell.cfg.algo,
                                  len(group) * grid.num_seeds, planned_env_steps(cell.cfg) - done,
                                  utd.sizes_of(cell.cfg.loop), physics=cell.cfg.physics))
    return rates.describe(out)


def latest_checkpoint(run_dir: Path) -> int:
    """The env step of the newest checkpoint in `run_dir/checkpoints` (its step-named folders)."""
    return max(int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit())


def cell_entry(cell: Cell, grid: GridConfig, histories, program, wall_time_s: float) -> Dict[str, Any]:
    """A cell's results entry from its per-seed histories (curves, finals, AUC, bias curves, wall-clock)."""
    from tqc_jax.run import stats
    from tqc_jax.experiments import table

    metric = program.loop.main_metric
    curve = stats.seed_curves(histories, metric)
    entry: Dict[str, Any] = {
        "label": cell.label, "metric": metric, "algo": cell.cfg.algo, "agent": dataclasses.asdict(cell.cfg.agent),
        "utd": cell.utd, "loop": {k: getattr(cell.cfg.loop, k) for k in LOOP_SETTINGS},
        "seeds": program.seeds, "env_steps": int(histories[0][-1]["env_steps"]) if histories[0] else 0,
        "wall_time_s": (histories[0][-1].get("wall_time") if histories[0] else None) or wall_time_s,
        "run_dir": str(cell_dir(grid, cell)),
        "curve": curve, "final": stats.final_summary(curve), "auc": stats.auc_summary(curve),
        "final_metrics": stats.final_metrics(histories),
        "train_curves": {k: stats.seed_curves(histories, k)["values"] for k in ("alpha", "entropy", "q_mean", "critic_loss")
                         if any(k in m for m in histories[0])},
        "train_steps": stats.seed_curves(histories, "updates")["steps"],
    }
    bias_history = []
    for rows in zip(*histories):  # the seeds log in lockstep
        if any(k.startswith(PROBE) for k in rows[0]):
            bias_history.append({"step": int(rows[0]["env_steps"]),
                                 "per_seed": [{k[len(PROBE):]: v for k, v in m.items() if k.startswith(PROBE)}
                                              for m in rows]})
    if bias_history:
        entry["bias"] = table.bias_curves(bias_history)
        last = bias_history[-1]["per_seed"]
        # bias_mean -> "mean", soft_bias_min -> "soft_min", ... (relative biases stay in entry["bias"])
        entry["final_bias"] = {k.replace("bias_", ""): stats.mean_std([st[k] for st in last])
                               for k in last[0] if k.startswith(("bias_", "soft_bias_"))}
    return entry


def previous_cells(results_path: Path) -> Dict[str, Any]:
    """The cells an earlier call of `run_grid` wrote to `results_path`, by label (none without the file)."""
    if not results_path.exists():
        return {}
    import json

    return {c["label"]: c for c in json.loads(results_path.read_text()).get("cells", [])}


def run_grid(grid: GridConfig, base: Optional[TrainConfig] = None, log=print,
             clock: Callable[[], float] = time.monotonic) -> Dict[str, Any]:
    """Runs every cell in order (finished cells are kept, a checkpointed one resumes), rewriting OUT_DIR's
    results and figures after each; returns the results. With `max_minutes`, the cell running when the
    budget ends is checkpointed and the grid stops; the next call continues it. `clock` (seconds) is what the
    budget is measured with: the budget starts at the first `clock()` and is checked before each cell and after
    each chunk (tests pass a clock they advance themselves). OUT_DIR has one writer: the grid holds its lock
    (`tqc_jax.run.lock`; a second grid there is refused with one line naming the holder) and each cell's run
    its cell directory's."""
    from tqc_jax.run.lock import RunLock

    with RunLock.take(Path(grid.out_dir), "--out-dir"):
        return grid_under_lock(grid, base, log, clock)


def grid_under_lock(grid: GridConfig, base: Optional[TrainConfig], log, clock: Callable[[], float]) -> Dict[str, Any]:
    """`run_grid`'s work, under OUT_DIR's lock."""
    todo = cells(grid, base)  # validates every cell first
    cfg0 = todo[0].cfg
    out = Path(grid.out_dir)
    results_path = out / "results.json"
    previous = previous_cells(results_path)
    results = new_results(grid, base, todo)
    log(f"grid on {cfg0.env}: {len(todo)} cells x {grid.num_seeds} seeds: " + "; ".join(c.label for c in todo))
    for line in gpu_estimate(grid, todo):
        log(line)
    t0 = time.monotonic()
    deadline = clock() + 60 * grid.max_minutes if grid.max_minutes is not None else None
    for group in value_groups(grid, todo):
        states = [cell_state(grid, c) for c in group]
        if states[0] == "done":
            entries = [kept_entry(group[0], grid, previous, results_path, log)]
        elif deadline is not None and clock() > deadline:
            for cell in group:
                log(f"[{cell.label}] not started: the grid's time budget is spent")
            break
        else:
            entries = train_cells(group, grid, log, deadline, clock)
            if entries is None:
                break
            for entry in entries:
                log(f"[{entry['label']}] done in {entry['wall_time_s']:.0f} s: final {entry['metric']} "
                    f"{entry['final']['mean']:.3g} ± {entry['final']['std']:.3g}")
        for cell, entry in zip(group, entries):
            results["metric"] = entry["metric"]
            results["cells"].append(entry)
            results["remaining"].remove(cell.label)
        results["wall_time_s"] = time.monotonic() - t0
        write_outputs(results, out)
    if results["remaining"]:
        log(f"grid stopped with {len(results['remaining'])} cell(s) remaining: " + "; ".join(results["remaining"]))
    return results


def new_results(grid: GridConfig, base: Optional[TrainConfig], todo: List[Cell]) -> Dict[str, Any]:
    """The grid's results before any cell: its settings, base config, device and every cell remaining."""
    import jax

    from tqc_jax.config import to_dict

    return {
        "env": todo[0].cfg.env, "num_seeds": grid.num_seeds, "grid": {k: (str(v) if isinstance(v, Path) else v)
                                                                    for k, v in dataclasses.asdict(grid).items()},
        "base_config": to_dict(base_config(grid, base)), "device": f"{jax.default_backend()} ({jax.devices()[0].device_kind})",
        "jax": jax.__version__, "cells": [], "remaining": [c.label for c in todo],
    }


def kept_entry(cell: Cell, grid: GridConfig, previous: Dict[str, Any], results_path: Path, log) -> Dict[str, Any]:
    """The results entry of a finished cell, from the grid's earlier results."""
    if cell.label not in previous:
        raise ConfigError(f"grid cell {cell.label!r}: {cell_dir(grid, cell)} is finished but {results_path} has no "
                          "entry for it (another grid's output?); use another --out-dir")
    log(f"[{cell.label}] already finished in {cell_dir(grid, cell)}: kept")
    return previous[cell.label]


def write_outputs(results: Dict[str, Any], out_dir: Path) -> None:
    from tqc_jax.run import plots
    from tqc_jax.experiments import table

    table.write_results(results, out_dir)
    metric = results["metric"]
    plots.plot_learning_curves({c["label"]: c["curve"] for c in results["cells"]}, out_dir / "curves.png",
                               ylabel=metric, title=f"{results['env']}, {results['num_seeds']} seeds")
    biases = {c["label"]: c["bias"] for c in results["cells"] if "bias" in c}
    if biases:
        plots.plot_bias(biases, out_dir / "bias.png", title=f"{results['env']}: critic estimate − MC return")


def check_results(out_dir: Path) -> None:
    """OUT_DIR/results.json, if there, is a grid's results (the finished cells a rerun keeps)."""
    import json

    path = out_dir / "results.json"
    if not path.exists():
        return
    try:
        results = json.loads(path.read_text())
        ok = isinstance(results, dict) and isinstance(results.get("cells", []), list)
    except (OSError, ValueError) as e:
        raise ConfigError(f"--out-dir {out_dir}: {path.name} is unreadable ({type(e).__name__}: {e}); move it away or "
                          "choose another --out-dir") from None
    if not ok:
        raise ConfigError(f"--out-dir {out_dir}: {path.name} is not a grid's results; choose another --out-dir")


def check_cells(grid: GridConfig, todo: List[Cell]) -> None:
    """Refuses, before any cell runs, what `run_grid` would refuse when it reaches a cell: a cell directory
    without checkpoint or summary, or a finished cell that OUT_DIR/results.json does not list."""
    import json

    results_path = Path(grid.out_dir) / "results.json"
    listed = set()
    if results_path.exists():
        listed = {c.get("label") for c in json.loads(results_path.read_text()).get("cells", []) if isinstance(c, dict)}
    for cell in todo:
        state = cell_state(grid, cell)
        if state == "broken":
            raise ConfigError(f"grid cell {cell.label!r}: {cell_dir(grid, cell)} holds a run without a checkpoint or "
                              "summary (stopped before its first checkpoint); delete that directory to run the cell again")
        if state == "done" and cell.label not in listed:
            raise ConfigError(f"grid cell {cell.label!r}: {cell_dir(grid, cell)} is finished but {results_path} has no "
                              "entry for it (another grid's output?); use another --out-dir")


def interrupted_line(grid: GridConfig) -> str:
    """What a grid that Ctrl-C stopped leaves in its cells, and what to do next, as one line."""
    try:
        states = [(c, cell_state(grid, c)) for c in cells(grid)]
    except InputError:  # interrupted before the cells were checked
        return "interrupted: nothing was written"
    done = sum(s == "done" for _, s in states)
    line = f"interrupted: {done} of {len(states)} cells finished (kept in {grid.out_dir})"
    partial = [c.label for c, s in states if s == "partial"]
    broken = [str(cell_dir(grid, c)) for c, s in states if s == "broken"]
    if partial:
        line += f"; {', '.join(partial)}: resumed from the checkpoint"
    if broken:
        line += f"; {', '.join(broken)}: stopped before a checkpoint, delete to run again"
    return line + "; the same command continues the grid"


def print_dry_run(grid: GridConfig) -> None:
    """`--dry-run`'s listing: the cells (a vmapped group on one line; a --utd cell with its loop sizes) and the GPU
    time estimate."""
    from tqc_jax.experiments.rates import sizes_text

    todo = cells(grid)
    loop = todo[0].cfg.loop
    envs_per_seed = "the --utd values' envs" if grid.utd else f"{loop.num_envs} envs"
    print(f"{len(todo)} cells x {grid.num_seeds} seeds (seeds {grid.seed}..{grid.seed + grid.num_seeds - 1}), "
          f"{loop.total_steps:,} env steps each, {envs_per_seed} per seed:")
    for group in value_groups(grid, todo):
        line = " | ".join(c.label for c in group) + ("  (one vmapped program)" if len(group) > 1 else "")
        if group[0].utd is not None:
            at = group[0].cfg.loop
            line += (f"  ({sizes_text(utd.sizes_of(at))}: {at.grad_updates_per_step}/{at.num_envs} updates per "
                     f"env step, learning_starts {at.learning_starts:,})")
        print("  " + line)
    for line in gpu_estimate(grid, todo):
        print(line)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """The grid's command line. Bad input (`tqc_platform.errors.InputError`) is one line and exit status 2, before
    anything is written; Ctrl-C is one line saying what the cells hold, exit status 130; anything else keeps its
    traceback."""
    from tqc_jax.cli.common import EXIT_INTERRUPTED, report_input_error, start_platform, tyro_cli
    from tqc_jax.run.spec import check_can_create

    argv = sys.argv[1:] if argv is None else list(argv)
    grid = None
    try:
        start_platform(argv)  # XLA_FLAGS and the backend, before anything uses JAX
        grid = tyro_cli(GridConfig, argv, "tqc-grid")
        import envs
        from envs.locomotion import check_physics

        if grid.env not in envs.list_envs():
            envs.override_names(grid.env)  # resolves the name without building the env: the registry's error
        check_physics(grid.env, grid.physics)
        check_can_create(Path(grid.out_dir), "--out-dir")
        check_results(Path(grid.out_dir))
        check_cells(grid, cells(grid))  # every cell's config, validated, and its directory usable
        if grid.dry_run:
            print_dry_run(grid)
            return 0
        run_grid(grid)
    except InputError as e:  # anything else is a bug: its traceback stays
        return report_input_error(e)
    except KeyboardInterrupt:
        print(interrupted_line(grid) if grid is not None else "interrupted: nothing was written", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


if __name__ == "__main__":
    sys.exit(main())
