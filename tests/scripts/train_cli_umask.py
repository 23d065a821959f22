"""The training CLI with the tests' set-up (as train_cli.py) under the umask UMASK (octal), set before anything is
written. Usage: train_cli_umask.py UMASK CLI-ARGUMENTS... (tests/test_run_dir_safety.py; no preexec_fn there: the
test process has threads)."""

import os
import sys

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import conftest  # noqa: F401 - registers the toy envs
from tqc_jax.cli.main import train_main

os.umask(int(sys.argv[1], 8))
sys.exit(train_main(sys.argv[2:]))
