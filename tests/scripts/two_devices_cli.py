"""Two fake CPU devices: `--devices all|2` through the CLI (tests/test_parallel.py::test_two_devices_cli).

Usage: python tests/scripts/two_devices_cli.py TMP_DIR, in a process started with
XLA_FLAGS=--xla_force_host_platform_device_count=2; the runs go under TMP_DIR; prints OK when every check
passed.
"""

import contextlib
import io
import json
import sys
from pathlib import Path

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import conftest  # noqa: F401 - registers the toy envs
import jax
import numpy as np

import tiny
from tqc_jax.cli.main import EXIT_BAD_INPUT, train_main
from tqc_jax.run.checkpoint import Checkpointer

assert jax.device_count() == 2
tmp = Path(sys.argv[1])
TINY = tiny.args("toy_point_goal", "--loop.eval-every", "200")


def rows(d):
    return [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]


def train_err(argv):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        rc = train_main(argv)
    return rc, err.getvalue().strip().splitlines()


# an uninterrupted 2-device run, and one checkpointed at 200 and resumed to 300
full, d = tmp / "full", tmp / "run"
assert train_main(TINY + ["--devices", "all", "--total-steps", "300", "--run-dir", str(full)]) == 0
assert train_main(TINY + ["--devices", "2", "--total-steps", "200", "--checkpoint.every", "100",
                          "--run-dir", str(d)]) == 0
summary = json.loads((d / "summary.json").read_text())["summary"]
assert summary["devices"] == 2 and summary["env_steps"] == 200 and "eval_success" in summary["final"]
assert json.loads((d / "config.json").read_text())["devices"] == 2
assert (d / "policy" / "actor.npz").is_file()
assert Checkpointer(d / "checkpoints").all_steps() == [100, 200]
rc, lines = train_err(["--resume", str(d), "--total-steps", "300", "--log.no-progress-bar"])
assert rc == EXIT_BAD_INPUT and lines == [f"error: --resume {d}: the run was trained on 2 device(s), not 1; "
                                          "pass --devices 2"], lines
assert train_main(["--resume", str(d), "--devices", "2", "--total-steps", "300", "--log.no-progress-bar"]) == 0
got, ref = rows(d), rows(full)
assert [r["step"] for r in got] == [r["step"] for r in ref] == [100, 200, 300]
for k in ("critic_loss", "actor_loss", "alpha", "eval_return", "train_reward"):
    np.testing.assert_allclose([r.get(k, np.nan) for r in got], [r.get(k, np.nan) for r in ref], rtol=1e-5, err_msg=k)
pa, pb = np.load(d / "policy" / "actor.npz"), np.load(full / "policy" / "actor.npz")
for k in pa.files:
    np.testing.assert_allclose(pa[k], pb[k], rtol=1e-6, atol=1e-7)

# seeds x devices: 2 seeds vmapped inside each of the 2 devices; seed 0 is the 2-device run of seed 0 (to the
# rounding of batched matrix products), seed 1 differs.
sxd = tmp / "sxd"
assert train_main(TINY + ["--devices", "2", "--num-seeds", "2", "--total-steps", "200", "--run-dir", str(sxd)]) == 0
top = json.loads((sxd / "summary.json").read_text())
assert top["seeds"] == [0, 1] and top["env_steps"] == 200
s0, s1 = rows(sxd / "seed_0"), rows(sxd / "seed_1")
for k in ("critic_loss", "actor_loss", "alpha", "train_reward"):
    np.testing.assert_allclose([r[k] for r in s0], [r[k] for r in ref[:2]], rtol=1e-4, atol=1e-5, err_msg=k)
assert s0[-1]["critic_loss"] != s1[-1]["critic_loss"]

for extra, message in (
    (["--devices", "2", "--host-env", "FetchReach-v4"], "--host-env is not supported with --devices 2"),
    (["--devices", "2", "--loop.num-envs", "3"], "loop.num_envs=3 is not divisible by the 2 devices"),
    (["--devices", "3"], "--devices 3: only 2 cpu device(s) are visible"),
):
    bad = tmp / "bad"
    rc, lines = train_err(TINY + extra + ["--total-steps", "100", "--run-dir", str(bad)])
    assert rc == EXIT_BAD_INPUT and len(lines) == 1 and message in lines[0], (extra, rc, lines)
    assert not bad.exists()
print("OK")
