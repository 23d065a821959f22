"""Loads tqc_jax/run/policy.py as a lone file, with jax, flax and tqc_jax made unimportable, and prints the
actions of an exported policy as JSON (tests/test_policy.py::test_runs_without_jax_or_this_package).

Usage: python tests/scripts/standalone_policy.py POLICY_PY POLICY_DIR OBS_NPZ"""

import importlib.util
import json
import sys

import numpy as np

policy_py, policy_dir, obs_npz = sys.argv[1:]
for name in ("jax", "jaxlib", "flax", "optax", "orbax", "tqc_jax", "envs"):
    sys.modules[name] = None  # any import of them raises ImportError
spec = importlib.util.spec_from_file_location("standalone_policy", policy_py)
mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mod)
policy = mod.load_policy(policy_dir)
obs = dict(np.load(obs_npz))
print(json.dumps(policy(obs).tolist()))
