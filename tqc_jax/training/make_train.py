"""Read this first: the whole training algorithm as one pure function, `make_train(cfg) -> train(key)`.

    train = jax.jit(tqc_jax.make_train(cfg))
    carry, history = train(jax.random.PRNGKey(0))   # history["eval_return"]: (num_chunks,)

`train(key)` is a full run on the device: `Loop.init(key)` (agent, vector env, empty replay buffer), then a
`lax.scan` over the run's `num_chunks` chunks. Each chunk is `Loop.chunk`: `steps_per_chunk` iterations of

    action  = uniform random (first `learning_starts` env steps) or a ~ pi(.|obs)     `Loop.act`
    env     = vector env step, auto-reset of finished episodes (true final obs kept)  `envs.VectorEnv`
    buffer  = insert the transition (terminated and truncated kept apart)             `Loop.learn`
    agent   = G gradient updates on (G, B) batches, HER-relabeled for goal envs       `agent.update_many`

then, on the evaluation schedule the host driver uses (every `eval_every` env steps and after the last chunk),
the chunk's evaluation phase: `num_eval_envs` deterministic episodes (those of `Loop.evaluate`). Nothing here
re-implements the loop: this module only strings its pieces together. The algorithm itself is the agent of
`cfg.algo` (`tqc_jax.agents`).

Returns the final `TrainCarry` and the metrics history: one (num_chunks,) array per metric, the names the
driver logs (`Loop.summarize`'s training metrics, the evaluation metrics, `env_steps`). Where the driver
leaves a metric out of a chunk's record, the history holds NaN: update metrics during warm-up, episode
metrics of chunks where no episode ended, evaluation metrics of chunks not evaluated.

Same config and key PRNGKey(seed): the same parameters, training metrics and evaluations as `Trainer`
(`tqc_jax.training.programs`) and `scripts/train.py --seed seed`, bit for bit (tests/test_make_train.py): every
evaluation key is `loop.eval_key(key, step)`, a function of the run's key alone (for PRNGKey(seed) the key
the programs use). What `make_train` leaves to the programs, the driver and the run
directory (`scripts/train.py`): checkpoints and resume, progress, the non-finite guard, wall-clock metrics,
vmapped seeds and devices. (`jax.vmap(train)` over keys works too; there the loop's `lax.cond`s on the step
counter (warm-up) and on finished episodes (auto-reset) become selects that compute both branches, which
`SeedTrainer` avoids by sharing the step counter across seeds.)
"""

from __future__ import annotations

from typing import Dict, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from tqc_jax.config import TrainConfig
from tqc_jax.training.arguments import check_train_arguments
from tqc_jax.training.driver import ChunkReport
from tqc_jax.training.loop import Loop, TrainCarry, eval_key

def eval_schedule(loop: Loop) -> np.ndarray:
    """(num_chunks,) bool: the chunks after which the host driver evaluates (`driver.ChunkReport.eval_due`)."""
    report = ChunkReport({}, loop.cfg.loop.eval_every, 0, loop.total_env_steps)
    return np.array([report.eval_due((i + 1) * loop.env_steps_per_chunk) for i in range(loop.num_chunks)])


def make_train(cfg: TrainConfig, env=None, agent_factory=None):
    """`train(key) -> (final TrainCarry, {metric: (num_chunks,) array})` for `cfg`: pure and jittable (see
    the module docstring). `env` / `agent_factory` replace the env of `cfg.env` / the agent of `cfg.algo`, as
    in `Loop`."""
    check_train_arguments("make_train", cfg, env, agent_factory)
    loop = Loop(cfg, env=env, agent_factory=agent_factory)
    steps = jnp.arange(1, loop.num_chunks + 1, dtype=jnp.int32) * loop.env_steps_per_chunk  # after each chunk
    do_eval = jnp.asarray(eval_schedule(loop))

    def train(key: jax.Array) -> Tuple[TrainCarry, Dict[str, jax.Array]]:
        def chunk(carry, xs):
            step, evaluate = xs
            carry, metrics, ev = loop.chunk(carry, True, evaluate, eval_key(key, step))
            ev = {k: jnp.where(evaluate, v, jnp.nan) for k, v in ev.items()}
            return carry, {**metrics, **ev, "env_steps": step}

        return jax.lax.scan(chunk, loop.init(key), (steps, do_eval))

    return train


__all__ = ["make_train", "eval_schedule"]
