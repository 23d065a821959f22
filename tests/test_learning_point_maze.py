"""Learning test for HER + goal-conditioned TQC: PointMaze_UMaze reaches >= 0.9 deterministic success.

CPU-sized settings (32 envs, batch 256, 4 updates per vector step, 128x128 networks, normalised inputs,
HER future k=4). Measured on the 2-core CPU with other jobs running: success 0.906 over 64 episodes after
80k env steps (~200 s); the test stops at the first evaluation >= 0.9.
"""

import pytest

from tqc_jax.config import BufferConfig, HerConfig, LoopConfig, NormalizerConfig, TQCConfig, TrainConfig
from tqc_jax.training.programs import Trainer

CPU_CFG = TrainConfig(
    env="PointMaze_UMaze",
    agent=TQCConfig(actor_hidden=(128, 128), critic_hidden=(128, 128), gamma=0.98, tau=0.02,
                    actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3),
    her=HerConfig(strategy="future", n_sampled_goal=4),
    normalizer=NormalizerConfig(enabled=True),
    buffer=BufferConfig(capacity=500_000),
    loop=LoopConfig(num_envs=32, total_steps=240_000, learning_starts=5_000, batch_size=256,
                    grad_updates_per_step=4, steps_per_chunk=100, eval_every=16_000, num_eval_envs=64, seed=0),
)


@pytest.mark.slow
def test_point_maze_umaze_reaches_090_success():
    trainer = Trainer(CPU_CFG)
    assert trainer.loop.use_her
    evals = []

    def on_chunk(carry, step, m):
        if "eval_success" in m:
            evals.append((step, round(m["eval_success"], 3)))
        return bool(evals) and evals[-1][1] >= 0.9

    trainer.train(on_chunk=on_chunk)
    print("eval success (env step, rate over 64 episodes):", evals)
    assert evals and evals[-1][1] >= 0.9, evals
