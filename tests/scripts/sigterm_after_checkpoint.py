"""`scripts/train.py` in which process 1 sends itself SIGTERM (a preemption notice) right after its checkpoint
at env step 100 (tests/test_multihost.py::test_a_sigterm_to_one_process_stops_both_with_a_checkpoint).

Usage: the training CLI's arguments, --process-id among them (as scripts/launch_local.py passes it)."""

import os
import signal
import sys

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
from tqc_jax.run import checkpoint
from tqc_jax.cli.main import train_main

save = checkpoint.Checkpointer.save
me = sys.argv[sys.argv.index("--process-id") + 1]


def save_then_term(self, step, carry, meta=None):
    path = save(self, step, carry, meta)
    if step == 100 and me == "1":  # a preemption notice to process 1 only
        os.kill(os.getpid(), signal.SIGTERM)
    return path


checkpoint.Checkpointer.save = save_then_term
sys.exit(train_main(sys.argv[1:]))
