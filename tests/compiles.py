"""Counting XLA compiles in tests: `count_compiles(fn)` runs `fn` and counts the backend compiles JAX reports
while it runs (its `tqc_platform.startup.COMPILE_EVENT` events), for the tests and the test scripts that check a
set-up compiles nothing (or how much)."""

import jax

from tqc_platform.startup import COMPILE_EVENT


def count_compiles(fn):
    """(fn(), the number of XLA backend compiles it ran)."""
    compiles = []

    def listen(event, seconds, **kwargs):
        if event == COMPILE_EVENT:
            compiles.append(seconds)

    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        return fn(), len(compiles)
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
