"""Takes RUN_DIR's lock (`tqc_jax.run.lock.RunLock`) and holds it for SECONDS; prints "holding PID", or
"refused: ..." and exits 2 when another process holds it. Usage: hold_lock.py RUN_DIR SECONDS
(tests/test_run_dir_safety.py)."""

import os
import sys
import time

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
from tqc_jax.run.lock import LockError, RunLock

try:
    lock = RunLock.take(sys.argv[1])
except LockError as e:
    print("refused:", e, flush=True)
    sys.exit(2)
print("holding", os.getpid(), flush=True)
time.sleep(float(sys.argv[2]))
