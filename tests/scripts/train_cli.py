"""The training CLI (`scripts/train.py`) with the tests' set-up: `conftest` registers the toy envs and points
the compile cache at the test session's. Usage: the CLI's arguments.

tests/test_cli.py and tests/test_bad_input.py run it to signal or kill a training process from outside;
tests/test_benchmarks.py links it as an older checkout's scripts/train.py."""

import sys

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import conftest  # noqa: F401 - registers the toy envs
from tqc_jax.cli.main import train_main

sys.exit(train_main(sys.argv[1:]))
