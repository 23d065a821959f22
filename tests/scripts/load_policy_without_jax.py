"""Loads an exported policy with `tqc_jax.load_policy` and runs it on a zero goal observation of the toy
point-goal env without importing JAX (tests/test_cli.py::test_exported_policy_loads_without_jax).

Usage: python tests/scripts/load_policy_without_jax.py POLICY_DIR; prints the action's shape."""

import sys

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import numpy as np
import tqc_jax

p = tqc_jax.load_policy(sys.argv[1])
a = p({'observation': np.zeros(2), 'desired_goal': np.zeros(1), 'achieved_goal': np.zeros(1)})
assert 'jax' not in sys.modules, 'jax was imported'
print(a.shape)
