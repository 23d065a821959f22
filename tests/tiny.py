"""The tests' tiny runs, in one place: as configs (for `Trainer` and friends) and as CLI flags (for `train_main`).

The tiny run: TQC with 2 critics of 5 atoms (1 dropped per critic) on one hidden layer of 16 units, 4 envs, chunks
of 25 vector steps (100 env steps), 40 env steps of warm-up, then 2 updates of a batch of 32 per vector step.
A test that needs other sizes names only what differs (`loop_cfg(seed=1)`, `args("toy_counting",
"--buffer.capacity", "2000")`), so what it changes stands in the test. The goldens (tests/golden.py) keep
their own configs: they must stay those recorded at b8fc436.
"""

from __future__ import annotations

import dataclasses
from typing import Optional

from tqc_jax.config import BufferConfig, LoopConfig, NormalizerConfig, SACConfig, TQCConfig, TrainConfig

# ------------------------------------------------------------------------------------------ configs
TQC = TQCConfig(n_quantiles=5, n_critics=2, drop_per_critic=1, actor_hidden=(16,), critic_hidden=(16,))
TQC_TWO_LAYERS = dataclasses.replace(TQC, actor_hidden=(16, 16), critic_hidden=(16, 16))
SAC = SACConfig(actor_hidden=(16,), critic_hidden=(16,))
# An agent that learns the counting env's known Q values (tests/toy_envs.py): gamma 0.9, fast learning rates,
# no truncation, and a temperature too small to matter that stays put.
COUNTING_AGENT = TQCConfig(
    n_quantiles=5, n_critics=2, drop_per_critic=0, actor_hidden=(32, 32), critic_hidden=(32, 32),
    gamma=0.9, tau=0.05, critic_lr=1e-3, actor_lr=1e-3, alpha_lr=1e-9, init_alpha=1e-4,
)

LOOP = dict(num_envs=4, total_steps=300, learning_starts=40, batch_size=32, grad_updates_per_step=2,
            steps_per_chunk=25, eval_every=0, num_eval_envs=4, seed=0)
COUNTING_LOOP = dict(num_envs=4, total_steps=4 * 100 * 6, learning_starts=40, batch_size=64,
                     grad_updates_per_step=4, steps_per_chunk=100, eval_every=0, num_eval_envs=2, seed=0)


def loop_cfg(**changes) -> LoopConfig:
    """The tiny loop (`LOOP`: 300 env steps in 3 chunks, no periodic evaluation, seed 0) with `changes`."""
    return LoopConfig(**{**LOOP, **changes})


def goal_cfg(env: str = "point_goal", agent=TQC, algo: str = "tqc", **loop) -> TrainConfig:
    """The tiny run on a goal env (HER on, the default), the normaliser on, a buffer of 800; `loop` changes
    fields of the tiny loop."""
    return TrainConfig(env=env, algo=algo, agent=agent, buffer=BufferConfig(capacity=800),
                       normalizer=NormalizerConfig(enabled=True), loop=loop_cfg(**loop))


def counting_cfg(**loop) -> TrainConfig:
    """`COUNTING_AGENT` on the counting env: 4 envs, chunks of 100 vector steps, 4 updates of 64 per step."""
    return TrainConfig(env="counting", agent=COUNTING_AGENT, loop=LoopConfig(**{**COUNTING_LOOP, **loop}))


# -------------------------------------------------------------------------------------- CLI flags
FLAGS = {  # flag: value (None: a flag without one)
    "--agent.n-quantiles": "5", "--agent.n-critics": "2", "--agent.drop-per-critic": "1",
    "--agent.actor-hidden": "16", "--agent.critic-hidden": "16",
    "--buffer.capacity": "4000",
    "--loop.num-envs": "4", "--loop.batch-size": "32", "--loop.grad-updates-per-step": "2",
    "--loop.steps-per-chunk": "25", "--loop.learning-starts": "40", "--loop.num-eval-envs": "4",
    "--log.no-progress-bar": None,
}
TQC_FLAGS = ("--agent.n-quantiles", "--agent.n-critics", "--agent.drop-per-critic")  # other algos refuse them


def args(env: Optional[str] = "toy_point_goal", *changes, drop=()) -> list:
    """`--env ENV` (left out for None) and the tiny run's flags, each once: a flag in `changes` (a command line:
    `"--flag", "value"` or a bare `"--flag"`) takes the place of the tiny run's value or comes after them; the
    flags in `drop` are left out (to keep the env's preset value)."""
    flags = {flag: value for flag, value in FLAGS.items() if flag not in drop}
    unknown = set(drop) - set(FLAGS)
    assert not unknown, f"not tiny-run flags: {sorted(unknown)}"
    changes = [str(c) for c in changes]
    for i, flag in enumerate(changes):
        if flag.startswith("--"):
            value = changes[i + 1] if i + 1 < len(changes) and not changes[i + 1].startswith("--") else None
            flags[flag] = value
    argv = [] if env is None else ["--env", env]
    for flag, value in flags.items():
        argv += [flag] if value is None else [flag, value]
    return argv


def flags(*names) -> list:
    """Just the tiny run's `names` flags with their values (for scripts that pass them on to the CLI)."""
    return [x for name in names for x in ([name] if FLAGS[name] is None else [name, FLAGS[name]])]


# The grid tests' base cell (tests/test_experiments.py, tests/test_utd.py): a tiny TQC on the counting toy env.
GRID_BASE = TrainConfig(
    env="toy_counting",
    agent=TQCConfig(n_quantiles=5, n_critics=2, drop_per_critic=1, actor_hidden=(8,), critic_hidden=(8,), gamma=0.5),
    loop=LoopConfig(num_envs=4, total_steps=200, learning_starts=40, batch_size=16, grad_updates_per_step=1,
                    steps_per_chunk=25, eval_every=100, num_eval_envs=2),
)
