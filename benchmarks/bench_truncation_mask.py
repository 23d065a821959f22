"""What TQC's d as a mask costs against d as a slice: updates/s of the TQC update both ways, in one run.

    python benchmarks/bench_truncation_mask.py --batches 256 1024 --repeats 5 --out /tmp/mask.json     # CPU
    python benchmarks/bench_truncation_mask.py --batches 4096 --out $OUT/mask.json                     # GPU

The agent is TQC at the paper's defaults (3 critics x 25 atoms, d = 2, 256 x 256; `--obs-size` 27 and
`--action-size` 8 are ant's), `agent.update_many` of `--updates` G updates per jitted call on synthetic batches:

* ``slice``: the default agent, d a Python number: the pooled atoms sorted and sliced to C (N - d), the quantile
  loss over (B, C, N, C (N - d)) pairs;
* ``mask``: the same agent bound to its hyperparameters as values (`ActorCritic.with_hparams`, what a vmapped
  hyperparameter axis runs): all C N sorted atoms, the dropped ones masked out of the loss, over (B, C, N, C N);
* ``mask_vmap5``: five such runs (d = 0, 1, 2, 3, 5) vmapped in one program, timed per run (its time / 5).

Each is compiled ahead of time and called once; then the variants are timed in `--repeats` interleaved rounds
(median per variant), so that a change in the machine's load affects them alike. The ratios are per batch
size, against ``slice``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from typing import List, Optional

import common  # sets up XLA flags before jax
import jax
import jax.numpy as jnp
import numpy as np

from tqc_jax.agents.common import Batch
from tqc_jax.agents.tqc import TQC
from tqc_jax.config import TQCConfig

DS = (0, 1, 2, 3, 5)


def batches(rng, g: int, b: int, obs: int, act: int) -> Batch:
    return Batch(obs=jnp.asarray(rng.normal(size=(g, b, obs)), jnp.float32),
                 action=jnp.asarray(rng.uniform(-1, 1, (g, b, act)), jnp.float32),
                 reward=jnp.asarray(rng.normal(size=(g, b)), jnp.float32),
                 terminated=jnp.zeros((g, b), jnp.float32),
                 next_obs=jnp.asarray(rng.normal(size=(g, b, obs)), jnp.float32))


def programs(agent: TQC, cfg: TQCConfig, data: Batch, key):
    """name -> (compiled function, its argument, runs it trains)."""
    state = agent.init(jax.random.PRNGKey(0))
    values = {k: jnp.asarray(v) for k, v in agent.hparam_values(cfg).items()}
    stacked = {k: jnp.stack([v] * len(DS)) for k, v in values.items()}
    stacked["drop_per_critic"] = jnp.asarray(DS, jnp.int32)  # the five runs differ in d only
    states = jax.tree_util.tree_map(lambda x: jnp.stack([x] * len(DS)), state)

    def slice_fn(s):
        return agent.update_many(s, data, key)

    def mask_fn(s, v):
        return agent.with_hparams(v).update_many(s, data, key)

    vmapped = jax.vmap(mask_fn, in_axes=(0, 0))
    return {
        "slice": (jax.jit(slice_fn).lower(state).compile(), (state,), 1),
        "mask": (jax.jit(mask_fn).lower(state, values).compile(), (state, values), 1),
        "mask_vmap5": (jax.jit(vmapped).lower(states, stacked).compile(), (states, stacked), len(DS)),
    }


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batches", type=int, nargs="+", default=[256, 1024])
    p.add_argument("--updates", type=int, default=8, help="G updates per jitted call")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--obs-size", type=int, default=27)
    p.add_argument("--action-size", type=int, default=8)
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256], help="actor and critic layer widths")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    cfg = TQCConfig(actor_hidden=tuple(args.hidden), critic_hidden=tuple(args.hidden))
    agent = TQC(cfg, args.obs_size, args.action_size)
    rows = []
    for b in args.batches:
        data = batches(np.random.default_rng(0), args.updates, b, args.obs_size, args.action_size)
        progs = programs(agent, cfg, data, jax.random.PRNGKey(1))
        times = {name: [] for name in progs}
        for fn, x, _ in progs.values():
            jax.block_until_ready(fn(*x))  # warm-up
        for _ in range(args.repeats):
            for name, (fn, x, _) in progs.items():
                t = time.perf_counter()
                jax.block_until_ready(fn(*x))
                times[name].append(time.perf_counter() - t)
        med = {name: statistics.median(ts) / progs[name][2] for name, ts in times.items()}  # seconds per run
        for name, s in med.items():
            rows.append({"batch": b, "variant": name, "seconds_per_call_per_run": s,
                         "updates_per_s": args.updates / s, "time_vs_slice": s / med["slice"]})
            print(f"batch {b:5d} {name:11s} {args.updates / s:9.1f} updates/s per run   time x{s / med['slice']:.3f} "
                  "of slice", flush=True)
    result = dict(common.header(), command=common.command_line(), git_rev=common.git_rev(),
                  agent=f"TQC 3 x 25 atoms, d = 2, {' x '.join(map(str, args.hidden))}", updates_per_call=args.updates, rows=rows)
    common.write(args.out, result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
