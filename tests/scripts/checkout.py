"""Imported first by the scripts in this folder: puts tests/ (`conftest`, `tiny`, `toy_envs`) and this checkout
(`tqc_jax`, `envs`) at the front of sys.path, so that a script runs the code next to it wherever it is started
from (a script's own folder is already on sys.path, so `import checkout` finds this file)."""

import sys
from pathlib import Path

TESTS = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(TESTS), str(TESTS.parent)]
