"""Draws FetchReach failures of a policy that never moves (`tqc_jax.analysis.failures`), in a process of its own,
so that MUJOCO_GL (egl unless set) is read when MuJoCo is first imported: the pytest process has imported it
already. Usage: still_policy_failures.py OUT_DIR. Prints one JSON line: the summary, or {"no_gl": the one-line
reason} when there is no OpenGL context (tests/test_failures.py)."""

import json
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

import checkout  # noqa: E402, F401 - tests/ and this checkout first on sys.path
import envs  # noqa: E402, F401 - sets the CPU XLA flag before jax starts
from tqc_jax.analysis import failures as fl  # noqa: E402
from tqc_jax.run.policy import load_policy  # noqa: E402

POLICIES = Path(__file__).resolve().parents[2] / "policies"


class StillPolicy:
    """A FetchReach export's sizes with zero weights: the action is 0, so the mocap (and the hand) stays where
    the reset put it, in both envs. Which episodes succeed is then known by hand: those whose goal lies within
    the 5 cm threshold of the hand's start."""

    def __init__(self, policy):
        self.activation, self.normalizer, self.action_size = policy.activation, policy.normalizer, policy.action_size
        self.layers = [(np.zeros_like(w), np.zeros_like(b)) for w, b in policy.layers]
        self.path = "still"

    def __call__(self, obs):
        return np.zeros(self.action_size, np.float32)


try:
    fl.check_renderer(64, 48)
except fl.FailuresError as e:
    print(json.dumps({"no_gl": str(e)}))
    sys.exit(0)
summary = fl.failure_pictures(StillPolicy(load_policy(POLICIES / "FetchReach")), "FetchReach", Path(sys.argv[1]),
                              episodes=6, count=2, seed=3, frames=4, width=64, height=48)
print(json.dumps(summary))
