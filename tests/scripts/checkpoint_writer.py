"""Saves checkpoint 1 and then checkpoint 2 of a carry with a large buffer, printing "saved STEP" after each
(tests/test_checkpoint.py::test_sigkill_mid_write_leaves_the_last_checkpoint_usable kills it mid-write).

Usage: python tests/scripts/checkpoint_writer.py CHECKPOINT_DIR BUFFER_SIZE; the buffer is BUFFER_SIZE random
float32 values of seed k at step k."""

import sys

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import jax
import numpy as np
from tqc_jax.run.checkpoint import Checkpointer
from tqc_jax.training.loop import TrainCarry


def carry(k, n):
    return TrainCarry(agent={"w": np.full((4, 4), k, np.float32)}, env={"t": np.arange(3) + k},
                      buffer={"big": np.random.default_rng(k).random(n, np.float32)}, key=jax.random.PRNGKey(k),
                      vec_step=np.asarray(k, np.int32))


directory, big = sys.argv[1], int(sys.argv[2])
ckpt = Checkpointer(directory, keep=2)
ckpt.save(1, carry(1, big), {"k": 1})
print("saved 1", flush=True)
ckpt.save(2, carry(2, big), {"k": 2})
print("saved 2", flush=True)
