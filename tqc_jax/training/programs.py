"""Ways to compile the loop (`tqc_jax.training.loop.Loop`): one run, K vmapped seeds, N data-parallel devices, or both.

Every mode compiles ONE program (besides the small `init`), `chunk_program = jit(... loop.chunk ...)`: a
training chunk with the evaluation inside it (the env's physics and reset traced and compiled once; see
`Loop.chunk`), called with two flags (train, evaluate) that are never batched. Every program has the same
host-facing interface, which the one host driver (`tqc_jax.training.driver.train_chunks`) and the training run
(`tqc_jax.run.training_run.TrainingRun`) use without knowing the mode:

* `loop`: the run's static parts, read there (`program.loop.cfg`, `.agent`, `.env`, `.plan`,
  `.total_env_steps`, ...);
* `seeds` (the integer seed of each run, K of them) and `num_runs`;
* `init() -> carry`; `chunk(carry, eval_step=None) -> (carry, device metrics)`: one chunk, and with
  `eval_step` (the env step the chunk ends at, `chunk_end`) the evaluation of the agent it leaves, with
  each run's evaluation key at that step, its metrics among the chunk's; `split_metrics(metrics) -> K dicts`;
* `evaluate(carry, step) -> (carry, K dicts of floats)`: the same program with training switched off
  (the carry is donated and comes back unchanged: use the returned one);
* `compile(carry) -> program`: the program compiled ahead of time (a copy; this one stays uncompiled), its
  seconds in `compile_times["chunk"]`;
* `env_steps(carry)`, `agent_state(carry, i)` (run i's un-batched agent, e.g. to export its policy),
  `restore_template()` (the carry's shapes, dtypes and shardings, for `Checkpointer.restore`), `check_fits()`
  and `describe()`.

Modes:

* `Trainer`: `jit(loop.chunk)` with the carry donated; K = 1.
* `SeedTrainer`: `jit(vmap(loop.chunk))` over a leading seed axis K on every leaf of the carry except
  `vec_step`, which all seeds share (they step in lockstep), so the loop's warm-up `lax.cond` (in `learn`)
  stays a real branch; the phase flags are not mapped either, and the vector env's auto-reset reduces its
  predicate over the named seed axis (`SEED_AXIS`), so that `lax.cond` stays a branch too (under vmap a
  `lax.cond` with a batched predicate becomes a `select` computing both branches). Batched matrix products
  may round differently from un-batched ones: seed i matches the single run with that seed to float
  tolerance over a short run, and in distribution over a long one. Seed i of base seed s uses exactly the
  keys of a single run with seed s + i.
* `HParamTrainer`: `SeedTrainer`'s program over G K runs, G settings of the agent's hyperparameter values
  (learning rates, tau, gamma, TQC's d: what changes values, not shapes) x K seeds, the values a mapped
  argument bound to the agent inside the trace (`ActorCritic.with_hparams`).
* `DataParallelTrainer`: `jit(shard_map(loop.chunk))` on a 1-D mesh over N devices (the loop built with
  `axis_name`, see `tqc_jax.training.parallel` for the layout); with `num_seeds=K` it also vmaps K seeds inside each
  device (seeds x devices): each device steps its share of every seed's envs.
"""

from __future__ import annotations

import copy
import functools
import time
import types
from typing import Any, Dict, List, Mapping, Optional

import jax
import jax.numpy as jnp
import numpy as np

from tqc_jax.data import buffer as rb
from tqc_jax.config import TrainConfig
from tqc_jax.training.loop import TrainCarry, Loop, eval_key
from tqc_platform.errors import InputValueError


def seed_list(base_seed: int, num_seeds: int) -> List[int]:
    """The integer seeds of a K-seed run: base_seed, base_seed + 1, ..., base_seed + K - 1."""
    if not isinstance(num_seeds, int) or isinstance(num_seeds, bool) or num_seeds < 1:
        raise InputValueError(f"num_seeds must be a positive integer, got {num_seeds!r}")
    return [int(base_seed) + i for i in range(num_seeds)]


def select_seed(tree: Any, i: int) -> Any:
    """Seed i of a seed-batched pytree (e.g. `carry.agent`), as a pytree of un-batched arrays."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


SEED_AXIS = "seed"  # the vmap axis of vmapped seeds


def flags(do_train: bool, do_eval: bool):
    """The phase flags `Loop.chunk` takes, as host bool scalars (the same types every call)."""
    return np.asarray(bool(do_train)), np.asarray(bool(do_eval))


def seed_axes() -> TrainCarry:
    """vmap axes of a seed-batched carry: 0 everywhere except the shared `vec_step` (None)."""
    return TrainCarry(agent=0, env=0, buffer=0, key=0, vec_step=None, returns=0)


class Program:
    """The interface shared by every compile mode (see the module docstring). Subclasses set `loop`,
    `seeds`, and the compiled `_init` and `chunk_program` (`Loop.chunk`'s arguments and results)."""

    loop: Loop  # the run's static parts (config, env, agent, buffer plan, sizes): `program.loop.cfg`, ...
    seeds: List[int]
    batched = False  # whether the carry and the metrics have a leading seed axis
    compile_times: Mapping[str, float] = types.MappingProxyType({})  # seconds per program, set by `compile`

    @property
    def num_runs(self) -> int:
        return len(self.seeds)

    @property
    def num_devices(self) -> int:
        return 1

    # --- the interface
    def init(self) -> TrainCarry:
        return self._init(self.keys())

    def keys(self) -> jax.Array:
        """The init keys: PRNGKey(seed) (stacked (K, 2) when batched)."""
        keys = [jax.random.PRNGKey(s) for s in self.seeds]
        return jnp.stack(keys) if self.batched else keys[0]

    def eval_keys(self, step: int) -> jax.Array:
        """Every run's evaluation key at `step`: `eval_key(PRNGKey(seed), step)` (stacked when batched)."""
        keys = [eval_key(jax.random.PRNGKey(s), step) for s in self.seeds]
        return jnp.stack(keys) if self.batched else keys[0]

    def env_steps(self, carry: TrainCarry) -> int:
        return int(carry.vec_step) * self.loop.cfg.loop.num_envs

    def split_metrics(self, metrics) -> List[Dict[str, Any]]:
        """The chunk's device metrics as one dict of host values per run (the evaluation's last, as logged)."""
        m = jax.device_get(metrics)
        m = {k: m[k] for k in sorted(m, key=lambda k: k.startswith("eval_"))}
        if not self.batched:
            return [m]
        return [{k: v[i] for k, v in m.items()} for i in range(self.num_runs)]

    def chunk_end(self, step: int) -> int:
        """The env step a chunk started at `step` ends at (the last chunk cut at `total_env_steps`)."""
        loop = self.loop.cfg.loop
        return min(step + loop.steps_per_chunk * loop.num_envs, self.loop.total_env_steps)

    def chunk(self, carry: TrainCarry, eval_step: Optional[int] = None):
        """One training chunk; with `eval_step` (the env step it ends at) also the evaluation of the agent it
        leaves, with every run's evaluation key at that step: its metrics join the chunk's."""
        due = eval_step is not None
        carry, metrics, ev = self.chunk_program(carry, *flags(True, due), self.eval_keys(eval_step if due else 0))
        return carry, (dict(metrics, **ev) if due else metrics)

    def evaluate(self, carry: TrainCarry, step: int):
        """Deterministic evaluation of every run's agent with its evaluation key at `step`, by the chunk's
        program with training switched off. Returns (carry, one dict of floats per run): the carry is
        donated and given back unchanged."""
        carry, _, ev = self.chunk_program(carry, *flags(False, True), self.eval_keys(step))
        ev = jax.device_get(ev)
        if not self.batched:
            return carry, [{k: float(v) for k, v in ev.items()}]
        return carry, [{k: float(v[i]) for k, v in ev.items()} for i in range(self.num_runs)]

    def agent_state(self, carry: TrainCarry, i: int = 0):
        return select_seed(carry.agent, i) if self.batched else carry.agent

    def restore_template(self):
        """The carry's shapes and dtypes (and shardings, where they matter), allocating nothing."""
        return jax.eval_shape(self.init)

    def buffer_plan(self) -> rb.BufferPlan:
        """What one device holds: its buffer slice of every run."""
        p, k = self.loop.replay.plan, self.num_runs
        return rb.BufferPlan(rows=p.rows * k, num_envs=p.num_envs, bytes_per_transition=p.bytes_per_transition,
                             total_bytes=p.total_bytes * k)

    def check_fits(self) -> None:
        """Raises `BufferTooLargeError` when the buffers do not fit the configured memory fraction."""
        rb.check_fits(self.buffer_plan(), self.loop.cfg.buffer.max_memory_fraction, self.device())

    def device(self):
        return None

    def compile(self, carry: TrainCarry) -> "Program":
        """This program compiled ahead of time for `carry`'s shapes, dtypes and shardings: a copy whose
        `chunk_program` is the compiled chunk (its evaluation inside) and whose `compile_times` is
        {"chunk": seconds}. This program is left as it is (its `chunk_program` a `jax.jit`, compiled at its
        first call), so it can be compiled again. With the persistent compilation cache on
        (`tqc_platform.enable_compile_cache`), a program compiled by an earlier run is loaded instead."""
        t = time.perf_counter()
        executable = self.chunk_program.lower(carry, *flags(True, False), self.eval_keys(0)).compile()
        compiled = copy.copy(self)
        compiled.chunk_program = executable
        compiled.compile_times = {"chunk": time.perf_counter() - t}
        return compiled

    def describe(self) -> str:
        return f"one run (seed {self.seeds[0]})" if self.num_runs == 1 else f"{self.num_runs} seeds {self.seeds} vmapped"

    # --- the driver with per-run callbacks (one run's dict, not a list of one), for scripts and tests
    def train(self, carry: Optional[TrainCarry] = None, progress_fn=None, on_chunk=None):
        """Runs to `total_steps` with `tqc_jax.training.driver.train_chunks`. Returns (carry, history) for one run, (carry,
        histories) for K seeds; the callbacks get the chunk's dict (one run) or its K dicts (seeds)."""
        from tqc_jax.training.driver import train_chunks

        single = not self.batched
        prog = (lambda step, ms: progress_fn(step, ms[0] if single else ms)) if progress_fn else None
        hook = (lambda c, step, ms: on_chunk(c, step, ms[0] if single else ms)) if on_chunk else None
        carry, histories = train_chunks(self, carry, progress_fn=prog, on_chunk=hook)
        return carry, (histories[0] if single else histories)


class Trainer(Program):
    """One run on one device: `jit(loop.chunk)` with the carry donated."""

    def __init__(self, cfg: TrainConfig, env=None, agent_factory=None, seed: Optional[int] = None):
        self.loop = Loop(cfg, env=env, agent_factory=agent_factory)
        self.seeds = [cfg.loop.seed if seed is None else int(seed)]
        self._init = jax.jit(self.loop.init)
        self.chunk_program = jax.jit(self.loop.chunk, donate_argnums=0)

    def init(self, seed: Optional[int] = None) -> TrainCarry:
        return self._init(jax.random.PRNGKey(self.seeds[0] if seed is None else seed))


class SeedTrainer(Program):
    """K runs (seeds base_seed .. base_seed + K - 1) as one vmapped, jitted program. `source` is a
    `TrainConfig`, a `Loop` or a `Trainer` (whose loop is reused)."""

    batched = True

    def __init__(self, source, num_seeds: int, base_seed: Optional[int] = None, env=None):
        self.loop = source if isinstance(source, Loop) else source.loop if isinstance(source, Program) else Loop(source, env=env)
        self.base_seed = self.loop.cfg.loop.seed if base_seed is None else int(base_seed)
        self.seeds = seed_list(self.base_seed, num_seeds)
        self.num_seeds = num_seeds
        axes = seed_axes()
        self._init = jax.jit(jax.vmap(self.loop.init, out_axes=axes))
        chunk = functools.partial(self.loop.chunk, seed_axis=SEED_AXIS)
        self.chunk_program = jax.jit(jax.vmap(chunk, in_axes=(axes, None, None, 0), out_axes=(axes, 0, 0),
                                              axis_name=SEED_AXIS), donate_argnums=0)


class HParamTrainer(Program):
    """G settings of the agent's hyperparameter values (its `HPARAMS`: learning rates, tau, gamma, TQC's d; the
    same shapes) x K seeds, as ONE vmapped, jitted program of G K runs: the seed program of `SeedTrainer` whose
    chunk also maps a pytree of per-run values (`agent.hparam_values(cfg)` of each setting), bound to the agent
    inside the trace (`agent.with_hparams`). Run j is setting j // K with seed base_seed + j % K (each setting
    uses the same K seeds, the keys of that setting's own `SeedTrainer`). The values travel as an argument of
    the chunk program, not in the carry: the carry, and so a checkpoint of any K-run slice of it, is a
    `SeedTrainer`'s. `settings`: the G agent configs (only their `HPARAMS` are read; `loop.agent` gives
    everything else)."""

    batched = True

    def __init__(self, loop: Loop, settings, num_seeds: int, base_seed: Optional[int] = None):
        self.loop = loop
        self.base_seed = loop.cfg.loop.seed if base_seed is None else int(base_seed)
        self.num_settings, self.num_seeds = len(settings), num_seeds
        self.seeds = seed_list(self.base_seed, num_seeds) * self.num_settings
        values = [loop.agent.hparam_values(a) for a in settings]
        check_nstep_gamma(loop.cfg, values)
        check = getattr(loop.agent, "check_hparam_settings", None)  # an agent's own limits (TQC's adaptive d)
        if check is not None:
            check(values)
        self.hparams = {k: jnp.asarray(np.repeat(np.stack([v[k] for v in values]), num_seeds)) for k in values[0]}
        axes = seed_axes()
        self._init = jax.jit(jax.vmap(loop.init, out_axes=axes))

        def chunk(hparams, carry, do_train, do_eval, key):
            bound = copy.copy(loop)
            bound.agent = loop.agent.with_hparams(hparams)
            return bound.chunk(carry, do_train, do_eval, key, seed_axis=SEED_AXIS)

        program = jax.jit(jax.vmap(chunk, in_axes=(0, axes, None, None, 0), out_axes=(axes, 0, 0),
                                   axis_name=SEED_AXIS), donate_argnums=1)
        self.chunk_program = FirstArgBound(program, self.hparams)

    def describe(self) -> str:
        return (f"{self.num_settings} hyperparameter settings x {self.num_seeds} seeds {self.seeds[:self.num_seeds]} "
                f"vmapped ({self.num_runs} runs)")


def check_nstep_gamma(cfg: TrainConfig, values) -> None:
    """n-step returns (`--buffer.n-step` > 1) sum rewards with the config's gamma when sampling, so the settings of
    one program may not vary gamma there: `InputValueError` naming the values."""
    gammas = sorted({float(np.float32(v["gamma"])) for v in values if "gamma" in v})
    if cfg.buffer.n_step > 1 and any(g != float(np.float32(cfg.agent.gamma)) for g in gammas):
        raise InputValueError(f"gamma as a vmapped value ({', '.join(f'{g:.6g}' for g in gammas)}) with --buffer.n-step "
                              f"{cfg.buffer.n_step}: the n-step returns are summed with the config's gamma "
                              f"{cfg.agent.gamma}; vary gamma with n-step 1, or train each gamma as its own program")


class FirstArgBound:
    """`fn` with its first argument bound to `first`, as a jitted function and through `.lower(...).compile()`
    (what `Program.compile` calls), so that a program's chunk keeps `Loop.chunk`'s arguments."""

    def __init__(self, fn, first):
        self.fn, self.first = fn, first

    def __call__(self, *args):
        return self.fn(self.first, *args)

    def lower(self, *args):
        lowered = self.fn.lower(self.first, *args)
        return types.SimpleNamespace(compile=lambda: FirstArgBound(lowered.compile(), self.first))


def concat_runs(carries: List[TrainCarry]) -> TrainCarry:
    """Seed-batched carries (all at the same `vec_step`: the first one's is kept) as one, their runs one after
    another."""
    def join(ax, *parts):
        return parts[0] if ax is None else jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs, ax), *parts)

    return jax.tree_util.tree_map(join, seed_axes(), *carries, is_leaf=lambda x: x is None)


def split_runs(carry: TrainCarry, sizes: List[int]) -> List[TrainCarry]:
    """The inverse of `concat_runs`: consecutive groups of `sizes` runs, each a seed-batched carry."""
    bounds = np.cumsum([0] + list(sizes))
    def part(a, b):
        return jax.tree_util.tree_map(
            lambda ax, sub: sub if ax is None else jax.tree_util.tree_map(lambda x: x[a:b], sub),
            seed_axes(), carry, is_leaf=lambda x: x is None)

    return [part(a, b) for a, b in zip(bounds[:-1], bounds[1:])]


def describe_buffer(program: Program) -> str:
    """The buffer plan line the CLI prints: global sizes, per seed, and what fits."""
    loop, k = program.loop, program.num_runs
    p = loop.global_plan
    line = p.describe() + (f" per seed, x{k} seeds" if k > 1 else "")
    largest, where = rb.largest_capacity(loop.replay.plan, loop.cfg.buffer.max_memory_fraction, program.device())
    if largest is not None:
        per_device_envs = loop.replay.plan.num_envs
        fits = largest // k * (p.num_envs // per_device_envs)
        line += (f" (planned before allocation; limit {loop.cfg.buffer.max_memory_fraction:.0%} of free memory; "
                 f"the largest that fits: {fits:,} transitions{' per seed' if k > 1 else ''} ({where}))")
    return line


__all__ = ["Program", "Trainer", "SeedTrainer", "HParamTrainer", "concat_runs", "split_runs", "SEED_AXIS", "flags", "seed_list", "select_seed", "seed_axes",
           "describe_buffer"]
