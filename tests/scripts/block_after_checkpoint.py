"""`scripts/train.py` whose processes each stop after writing their first checkpoint and wait there until killed
(tests/test_multihost.py::test_killed_after_a_checkpoint_and_resumed_equals_the_uninterrupted_run).

Usage: the training CLI's arguments; prints "checkpoint STEP written" once the checkpoint is on disk."""

import sys
import time

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
from tqc_jax.run import checkpoint
from tqc_jax.cli.main import train_main

save = checkpoint.Checkpointer.save


def save_then_wait(self, step, carry, meta=None):
    save(self, step, carry, meta)
    print(f"checkpoint {step} written", flush=True)
    while True:  # every process stops here after its first checkpoint, until the test kills it
        time.sleep(1)


checkpoint.Checkpointer.save = save_then_wait
sys.exit(train_main(sys.argv[1:]))
