"""The training CLI on the toy envs, sending itself a real SIGINT (Ctrl-C) once the run starts compiling
(tests/test_faults.py::test_a_real_sigint_while_compiling_exits_130_with_one_line). Usage: the CLI's arguments."""

import os
import signal
import sys

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import run_with_toys  # noqa: F401 - registers the toy envs
from tqc_jax.cli.main import train_main
from tqc_jax.training.programs import Program

compile_ = Program.compile


def compile_with_sigint(self, carry):
    os.kill(os.getpid(), signal.SIGINT)  # a real Ctrl-C, delivered while the run compiles
    return compile_(self, carry)


Program.compile = compile_with_sigint
sys.exit(train_main(sys.argv[1:]))
