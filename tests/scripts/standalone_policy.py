"""Runs numpy_policy.py where it was copied alone, beside an export: FOLDER/numpy_policy.py, FOLDER/policy/ and
FOLDER/obs.npz (tests/test_policy.py::test_the_loader_runs_alone_beside_an_export). Started with `python -S`
and NumPy alone on PYTHONPATH; it first checks that neither this project nor JAX nor gymnasium can be imported,
then prints the loader's file and the policy's actions for the observations as JSON.

Usage: python -S tests/scripts/standalone_policy.py FOLDER"""

import importlib.util
import json
import os
import sys

folder = sys.argv[1]
present = [name for name in ("tqc_jax", "tqc_platform", "envs", "jax", "flax", "gymnasium")
           if importlib.util.find_spec(name) is not None]
if present:
    sys.exit(f"not alone: {', '.join(present)} can be imported here")
sys.path.insert(0, folder)

import numpy as np  # noqa: E402

import numpy_policy  # noqa: E402

print(f"loaded {numpy_policy.__file__}")
policy = numpy_policy.load_policy(os.path.join(folder, "policy"))
obs = dict(np.load(os.path.join(folder, "obs.npz")))
print(json.dumps(policy(obs).tolist()))
