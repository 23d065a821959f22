"""Learning test: TQC on Brax MJX inverted_pendulum reaches an eval return of at least 900 (of 1000).

Uses the env's preset (the one `python scripts/train.py --env inverted_pendulum` runs) and stops as
soon as a deterministic evaluation over 16 episodes reaches 900. Measured on the 2-core CPU: return
1000 after about 10k env steps, ~2 minutes including compilation.
"""

import dataclasses

import pytest

from tqc_jax.config.presets import preset
from tqc_jax.training.programs import Trainer


@pytest.mark.slow
def test_inverted_pendulum_reaches_900():
    cfg = preset("inverted_pendulum")
    cfg = dataclasses.replace(cfg, loop=dataclasses.replace(cfg.loop, total_steps=30_000, eval_every=2_000))
    trainer = Trainer(cfg)
    evals = []

    def on_chunk(carry, step, m):
        if "eval_return" in m:
            evals.append((step, m["eval_return"]))
        return bool(evals) and evals[-1][1] >= 900

    trainer.train(on_chunk=on_chunk)
    print("eval returns (env step, return):", evals)
    assert evals and evals[-1][1] >= 900, evals
