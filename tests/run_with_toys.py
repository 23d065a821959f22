"""Runs a script with the tests' toy envs registered: `python tests/run_with_toys.py SCRIPT [ARGS...]`.

The benchmark smoke tests (tests/test_benchmarks.py) and the multi-process tests (tests/test_multihost.py) use it
to run the benchmark scripts and scripts/train.py end to end on envs that compile in seconds on a CPU."""

import runpy
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]

import envs  # noqa: E402, F401  - sets the CPU XLA flag before jax starts
from envs.registry import register  # noqa: E402

register("toy_counting", "toy_envs", "CountingEnv")
register("toy_point_goal", "toy_envs", "PointGoalEnv")

if __name__ == "__main__":
    script = sys.argv[1]
    sys.argv = sys.argv[1:]
    sys.path.insert(0, str(Path(script).resolve().parent))
    runpy.run_path(script, run_name="__main__")
