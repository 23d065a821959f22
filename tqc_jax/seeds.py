"""K independent training runs (seeds) as one vmapped, jitted program.

`SeedTrainer` wraps a `tqc_jax.train.Trainer` and reuses its pure pieces: `_chunk` becomes
`jit(vmap(trainer._chunk), donate_argnums=0)` and `_evaluate` becomes `jit(vmap(trainer._evaluate))`.
Every leaf of the carry gets a leading seed axis K (agent, env, buffer, key) except `vec_step`, which all
seeds share: they step in lockstep, so one counter is enough, and keeping it un-batched keeps the
loop's warm-up `lax.cond` (update or skip) a real branch.

What vmap changes, besides memory (K buffers):

* a `lax.cond` whose predicate depends on a batched value becomes a `select` that computes both branches.
  This is the case for the vector env's auto-reset (`envs.VectorEnv.step` skips the reset when no env is
  done; under vmap the reset is computed every step, about one extra physics step per step). The update
  cond stays a branch (its predicate depends only on the shared `vec_step`).
* results are the same function of the same keys, but batched matrix products may round differently from
  un-batched ones, so a seed of a K-seed run matches the single-seed run with that seed to float
  tolerance over a short run; over a long run RL amplifies the rounding, and the two are equal only in
  distribution (tests/test_seeds.py checks what is exact on this machine).

Seed i of a K-seed run with base seed s uses exactly the keys of a single run with `--seed s + i`
(`Trainer.init(seed=s + i)` and its evaluation key), so K = 1 is the ordinary run.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Dict, List, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from tqc_jax import buffer as rb
from tqc_jax.normalizer import RunningNorm
from tqc_jax.train import ChunkReport, NonFiniteError, TrainCarry, Trainer

EVAL_KEY_OFFSET = 1_000_003  # Trainer.run's evaluation key is PRNGKey(seed + EVAL_KEY_OFFSET)


def seed_list(base_seed: int, num_seeds: int) -> List[int]:
    """The integer seeds of a K-seed run: base_seed, base_seed + 1, ..., base_seed + K - 1."""
    if not isinstance(num_seeds, int) or isinstance(num_seeds, bool) or num_seeds < 1:
        raise ValueError(f"num_seeds must be a positive integer, got {num_seeds!r}")
    return [int(base_seed) + i for i in range(num_seeds)]


def init_from_key(trainer: Trainer, key: jax.Array) -> TrainCarry:
    """`Trainer.init` as a pure function of a PRNG key (no jit, no host work), so it can be vmapped.

    `init_from_key(trainer, PRNGKey(s))` equals `trainer.init(seed=s)` leaf for leaf."""
    key, k_agent, k_env = jax.random.split(key, 3)
    ncfg = trainer.cfg.normalizer
    norm = RunningNorm.create(trainer.obs_size, ncfg.clip, ncfg.eps, ncfg.enabled)
    return TrainCarry(
        agent=trainer.agent.init(k_agent, norm),
        env=trainer.vec_env.reset(k_env),
        buffer=rb.init(trainer.plan, trainer.obs_example, trainer.action_size),
        key=key,
        vec_step=jnp.zeros((), jnp.int32),
    )


def carry_axes() -> TrainCarry:
    """vmap axes of a seed-batched carry: 0 everywhere except the shared `vec_step` (None)."""
    return TrainCarry(agent=0, env=0, buffer=0, key=0, vec_step=None)


def select_seed(tree: Any, i: int) -> Any:
    """Seed i of a seed-batched pytree (e.g. `carry.agent`), as a pytree of un-batched arrays."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


class SeedTrainer:
    """Trains `num_seeds` agents of one `Trainer` at once. Holds no mutable state."""

    def __init__(self, trainer: Trainer, num_seeds: int, base_seed: Optional[int] = None):
        self.trainer = trainer
        self.cfg = trainer.cfg
        self.base_seed = trainer.cfg.loop.seed if base_seed is None else int(base_seed)
        self.seeds = seed_list(self.base_seed, num_seeds)
        self.num_seeds = num_seeds
        axes = carry_axes()
        self._init = jax.jit(jax.vmap(lambda k: init_from_key(trainer, k), out_axes=axes))
        self.chunk = jax.jit(jax.vmap(trainer._chunk, in_axes=(axes,), out_axes=(axes, 0)), donate_argnums=0)
        self.evaluate = jax.jit(jax.vmap(trainer._evaluate))
        self.total_env_steps = trainer.total_env_steps

    def keys(self) -> jax.Array:
        """(K, 2) init keys: PRNGKey(seed) for each seed."""
        return jnp.stack([jax.random.PRNGKey(s) for s in self.seeds])

    def eval_keys(self, step: int) -> jax.Array:
        """(K, 2) evaluation keys at `step`, those `Trainer.run` uses for each seed."""
        return jnp.stack([jax.random.fold_in(jax.random.PRNGKey(s + EVAL_KEY_OFFSET), step) for s in self.seeds])

    def check_fits(self) -> None:
        """Raises `BufferTooLargeError` when K buffers do not fit the configured memory fraction."""
        p = self.trainer.plan
        k = self.num_seeds
        rb.check_fits(rb.BufferPlan(rows=p.rows * k, num_envs=p.num_envs, bytes_per_transition=p.bytes_per_transition,
                                    total_bytes=p.total_bytes * k), self.cfg.buffer.max_memory_fraction)

    def init(self) -> TrainCarry:
        return self._init(self.keys())

    def env_steps(self, carry: TrainCarry) -> int:
        return self.trainer.env_steps(carry)

    def run(
        self,
        carry: Optional[TrainCarry] = None,
        progress_fn: Optional[Callable[[int, List[Dict[str, float]]], None]] = None,
        on_chunk: Optional[Callable[[TrainCarry, int, List[Dict[str, float]]], Any]] = None,
    ) -> tuple[TrainCarry, List[List[Dict[str, float]]]]:
        """Like `Trainer.run`, for K seeds: returns the batched carry and one history per seed (K lists of
        per-chunk dicts, the same keys as `Trainer.run`'s plus `seed`). Callbacks get the K dicts of the
        chunk. A NaN/Inf loss in any seed raises `NonFiniteError` naming the seed."""
        loop = self.cfg.loop
        carry = self.init() if carry is None else carry
        start = self.env_steps(carry)
        reports = [ChunkReport(self.trainer.agent.metric_shapes(), loop.eval_every, start, self.total_env_steps)
                   for _ in self.seeds]
        histories: List[List[Dict[str, float]]] = [[] for _ in self.seeds]
        while self.env_steps(carry) < self.total_env_steps:
            carry, metrics = self.chunk(carry)
            step = self.env_steps(carry)
            metrics = jax.device_get(metrics)
            ms = []
            for i, (seed, report) in enumerate(zip(self.seeds, reports)):
                try:
                    ms.append(report.metrics({k: v[i] for k, v in metrics.items()}, step))
                except NonFiniteError as e:
                    raise NonFiniteError(f"seed {seed}: {e}") from None
            due = reports[0].eval_due(step)  # every seed has the same schedule
            if due:
                ev = jax.device_get(self.evaluate(carry.agent, self.eval_keys(step)))
                for i, m in enumerate(ms):
                    m.update({k: float(v[i]) for k, v in ev.items()})
            for seed, m, report, hist in zip(self.seeds, ms, reports, histories):
                report.finish(m, step)
                m["seed"] = seed
                hist.append(m)
            if progress_fn is not None:
                progress_fn(step, ms)
            if on_chunk is not None and on_chunk(carry, step, ms):
                break
        return carry, histories


# ------------------------------------------------------------------------------------ summaries
def mean_std(values: Sequence[float]) -> Dict[str, float]:
    """Mean and (population) standard deviation over seeds of the finite values; NaN when none."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], np.float64)
    if v.size == 0:
        return {"mean": float("nan"), "std": float("nan"), "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "n": int(v.size)}


def final_metrics(histories: List[List[Dict[str, float]]]) -> List[Dict[str, float]]:
    """Per seed: the eval_*/train_* metrics of the last chunk that has them."""
    out = []
    for hist in histories:
        last: Dict[str, float] = {}
        for m in hist:
            last.update({k: v for k, v in m.items() if k.startswith(("eval_", "train_"))})
        out.append(last)
    return out


# ------------------------------------------------------------------------- the CLI's run directory
def run_seed_training(args) -> dict:
    """`scripts/train.py --num-seeds K` (K > 1): trains the K seeds vmapped and writes RUN_DIR/

    * ``seed_<s>/``: one ordinary run directory per seed (config.json with that seed, metrics.csv/.jsonl,
      tb/, curve.png, summary.json, policy/), the same files as a single-seed run except checkpoints;
    * ``metrics.csv``: every seed's rows with a ``seed`` column; ``curves.png``: mean +- std over seeds;
    * ``summary.json``: per-seed final metrics and their mean and std; ``config.json``: the shared config.

    Checkpoints and --resume are not supported with K > 1 (the CLI rejects them before anything is written)."""
    import dataclasses
    import json
    import time
    from pathlib import Path

    from tqc_jax import cli
    from tqc_jax.config import to_dict
    from tqc_jax.experiments import plots, table
    from tqc_jax.logger import RunLogger, _atomic_write_text, _columns, _csv_text

    cfg = args.config
    k = args.num_seeds
    stamp = time.strftime("%Y%m%d-%H%M%S")
    run_dir = Path(args.run_dir or Path("runs") / f"{cfg.env}-{args.algo}-s{cfg.loop.seed}-k{k}-{stamp}")
    cli._check_run_dir(run_dir, False)
    trainer = Trainer(cfg)
    st = SeedTrainer(trainer, k)
    print(f"tqc-jax {args.algo} on {cfg.env}, {k} seeds {st.seeds} vmapped | device: {cli._describe_device()}", flush=True)
    print(json.dumps({"train": to_dict(cfg), "num_seeds": k}, default=str), flush=True)
    print(trainer.plan.describe() + f" per seed, x{k} seeds", flush=True)
    st.check_fits()

    run_dir.mkdir(parents=True, exist_ok=True)
    shared = {"train": to_dict(cfg), "algo": args.algo, "num_seeds": k, "seeds": st.seeds,
              "log": dataclasses.asdict(args.log), "versions": cli._versions(), "device": cli._describe_device()}
    _atomic_write_text(run_dir / "config.json", json.dumps(shared, indent=2, sort_keys=True, default=str))
    loggers = []
    for s in st.seeds:
        seed_cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, seed=s))
        stored = dict(shared, train=to_dict(seed_cfg), seed=s)
        loggers.append(RunLogger(run_dir / f"seed_{s}", stored, tensorboard=args.log.tensorboard,
                                 wandb_project=args.log.wandb_project))
    progress = cli._Progress(st.total_env_steps, 0, args.log.progress_bar)
    t_start = time.monotonic()
    totals = [0.0] * k

    def on_chunk(carry, step, ms):
        for i, (m, logger) in enumerate(zip(ms, loggers)):
            totals[i] += m.get("updates", 0)
            m["total_updates"] = totals[i]
            logger.log(step, {key: v for key, v in m.items() if key != "seed"})
        shown = {key: mean_std([m.get(key) for m in ms])["mean"] for key in ("eval_return", "eval_success", "sps")
                 if any(key in m for m in ms)}
        progress.update(step, dict(shown, total_updates=totals[0]))
        if args.max_minutes is not None and time.monotonic() - t_start > 60 * args.max_minutes:
            print(f"stopping at env step {step:,}: --max-minutes {args.max_minutes} reached", flush=True)
            return True
        return False

    try:
        carry, histories = st.run(on_chunk=on_chunk)
    finally:
        progress.close()
    final_step = st.env_steps(carry)
    if histories[0] and not any(key in histories[0][-1] for key in ("eval_return", "eval_success")):
        ev = jax.device_get(st.evaluate(carry.agent, st.eval_keys(final_step)))
        for i, (hist, logger) in enumerate(zip(histories, loggers)):
            hist[-1].update({key: float(v[i]) for key, v in ev.items()})
            logger.log(final_step, {key: float(v[i]) for key, v in ev.items()})

    finals = final_metrics(histories)
    per_seed = []
    for i, (s, hist, logger) in enumerate(zip(st.seeds, histories, loggers)):
        summary = {"env": cfg.env, "algo": args.algo, "seed": s, "env_steps": final_step,
                   "wall_time_s": hist[-1].get("wall_time") if hist else None, "final": finals[i],
                   "run_dir": str(logger.run_dir)}
        if args.log.export_policy:
            from tqc_jax.policy import export_policy

            export_policy(trainer, select_seed(carry.agent, i), logger.run_dir / "policy", overwrite=True)
            summary["policy"] = str(logger.run_dir / "policy")
        logger.close(summary)
        per_seed.append(summary)
    rows = [dict(m, step=m["env_steps"]) for hist in histories for m in hist]
    cols = ["seed", "step"] + [c for c in _columns(rows) if c not in ("seed", "step", "time", "run_time")]
    _atomic_write_text(run_dir / "metrics.csv", _csv_text(rows, cols))
    key = "eval_success" if trainer.goal_env else "eval_return"
    curve = table.seed_curves(histories, key)
    plots.plot_learning_curves({f"{args.algo} ({k} seeds)": curve}, run_dir / "curves.png", ylabel=key, title=cfg.env)
    over = {m: mean_std([f.get(m) for f in finals]) for m in sorted({m for f in finals for m in f})}
    summary = {"env": cfg.env, "algo": args.algo, "num_seeds": k, "seeds": st.seeds, "env_steps": final_step,
               "wall_time_s": time.monotonic() - t_start, "final_mean_std": over, "per_seed": per_seed,
               "auc_" + key: table.auc_summary(curve), "device": cli._describe_device(), "versions": cli._versions(),
               "run_dir": str(run_dir)}
    _atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2, sort_keys=True, default=str))
    if key in over:
        print(f"done: {final_step:,} env steps x {k} seeds; {key} {over[key]['mean']:.3f} +- {over[key]['std']:.3f}; "
              f"run dir {run_dir}", flush=True)
    return summary
