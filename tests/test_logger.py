"""RunLogger: JSONL/CSV with late keys, TensorBoard, resume without losing or duplicating rows, summary and curve."""

import csv
import glob
import json
import struct
import sys
import types

import numpy as np
import pytest

from tqc_jax.run.logger import LoggerError, RunLogger, curve_metric

CONFIG = {"env": "point_goal", "loop": {"num_envs": 4}}


def read_jsonl(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.reader(f))


def tb_scalars(logdir):
    """{tag: [(step, value)]} as TensorBoard shows it: event files in order, and a SessionLog START at step S
    (tensorboardX's purge_step) hides the earlier events at steps >= S."""
    from tensorboardX.proto import event_pb2

    out = {}
    for name in sorted(glob.glob(str(logdir / "events.*"))):
        data = open(name, "rb").read()
        pos = 0
        while pos < len(data):
            (n,) = struct.unpack("<Q", data[pos:pos + 8])
            ev = event_pb2.Event.FromString(data[pos + 12:pos + 12 + n])
            pos += 12 + n + 4
            if ev.HasField("session_log") and ev.session_log.status == ev.session_log.START:
                out = {k: [(s, v) for s, v in pts if s < ev.step] for k, pts in out.items()}
            for v in ev.summary.value:
                out.setdefault(v.tag, []).append((ev.step, v.simple_value))
    return out


def test_jsonl_is_the_source_and_csv_takes_late_keys(tmp_path):
    log = RunLogger(tmp_path, CONFIG)
    log.log(100, {"train_return": 1.5, "critic_loss": np.float32(0.25), "updates": np.int64(8)})
    log.log(200, {"train_return": 2.5, "critic_loss": 0.5, "updates": 16, "eval_return": 3.0, "eval_success": 0.5})
    log.log(300, {"train_return": float("nan"), "critic_loss": float("inf"), "updates": 24})
    rows = read_jsonl(tmp_path / "metrics.jsonl")
    assert [r["step"] for r in rows] == [100, 200, 300]
    assert rows[0]["updates"] == 8 and isinstance(rows[0]["updates"], int)
    assert rows[0]["critic_loss"] == 0.25
    assert rows[2]["train_return"] is None and rows[2]["critic_loss"] is None  # non-finite -> null (valid JSON)
    assert all(r["time"] > 0 and r["run_time"] >= 0 for r in rows)
    table = read_csv(tmp_path / "metrics.csv")
    header = table[0]
    assert header[:3] == ["step", "time", "run_time"]
    assert header[3:] == ["train_return", "critic_loss", "updates", "eval_return", "eval_success"]
    assert len(table) == 4
    by_name = [dict(zip(header, r)) for r in table[1:]]
    assert by_name[0]["eval_return"] == "" and by_name[1]["eval_return"] == "3.0" and by_name[2]["eval_return"] == ""
    assert by_name[2]["train_return"] == ""
    for r, j in zip(by_name, rows):  # the CSV holds exactly the JSONL values
        for k in header:
            assert (r[k] == "") == (j.get(k) is None)
            if r[k]:
                assert float(r[k]) == j[k]
    assert json.loads((tmp_path / "config.json").read_text()) == CONFIG
    log.close({"final_eval_success": 0.5})


def test_tensorboard_scalars(tmp_path):
    log = RunLogger(tmp_path, CONFIG)
    for step in (10, 20, 30):
        log.log(step, {"loss": step / 10, "eval_return": None if step == 20 else float(step)})
    log.close()
    tb = tb_scalars(tmp_path / "tb")
    assert tb["loss"] == [(10, 1.0), (20, 2.0), (30, 3.0)]
    assert tb["eval_return"] == [(10, 10.0), (30, 30.0)]
    assert not (RunLogger(tmp_path / "no_tb", CONFIG, tensorboard=False).run_dir / "tb").exists()


def test_bad_metrics_are_named(tmp_path):
    log = RunLogger(tmp_path, CONFIG, tensorboard=False)
    with pytest.raises(ValueError, match=r"metric name\(s\) \['step'\] are reserved"):
        log.log(1, {"step": 3})
    with pytest.raises(ValueError, match="metric 'phase' must be a number, got 'warmup'"):
        log.log(1, {"phase": "warmup"})
    with pytest.raises(ValueError, match="step must be an integer, got 1.5"):
        log.log(1.5, {"x": 1})
    assert not (tmp_path / "metrics.jsonl").exists() or read_jsonl(tmp_path / "metrics.jsonl") == []


def test_resume_appends_and_drops_steps_after_the_checkpoint(tmp_path):
    first = RunLogger(tmp_path, CONFIG)
    for step in (100, 200, 300, 400, 500):
        first.log(step, {"loss": step / 100, "run": 1})
    # Killed: never closed. tensorboardX writes events from its own thread (its flush() does not wait for the
    # queue), so what a kill leaves in the event file depends on timing: drain the first writer's queue, as a
    # process that lived a moment longer would have, so that the purge below is what is tested.
    first._tb.close()
    # The resumed run restarts from its checkpoint at step 300.
    second = RunLogger(tmp_path, CONFIG, resume_step=300)
    assert [r["step"] for r in read_jsonl(tmp_path / "metrics.jsonl")] == [100, 200, 300]
    assert [r["step"] for r in read_jsonl(tmp_path / "metrics.discarded.jsonl")] == [400, 500]
    for step in (400, 500, 600):
        second.log(step, {"loss": step / 100 + 0.5, "run": 2})
    second.close()
    rows = read_jsonl(tmp_path / "metrics.jsonl")
    assert [(r["step"], r["run"]) for r in rows] == [(100, 1), (200, 1), (300, 1), (400, 2), (500, 2), (600, 2)]
    times = [r["run_time"] for r in rows]
    assert times == sorted(times), "run_time adds up over sessions"
    assert [int(r[0]) for r in read_csv(tmp_path / "metrics.csv")[1:]] == [100, 200, 300, 400, 500, 600]
    assert tb_scalars(tmp_path / "tb")["loss"] == [(100, 1.0), (200, 2.0), (300, 3.0), (400, 4.5), (500, 5.5), (600, 6.5)]
    assert json.loads((tmp_path / "config.json").read_text()) == CONFIG


def test_resume_without_resume_step_drops_at_the_first_repeated_step(tmp_path):
    first = RunLogger(tmp_path, CONFIG)
    for step in (1, 2, 3, 4):
        first.log(step, {"x": step})
    first._tb.close()  # its queued events on disk (tensorboardX writes from a thread: see the test above)
    second = RunLogger(tmp_path, CONFIG)
    assert second.last_step == 4
    second.log(3, {"x": 30})
    assert [(r["step"], r["x"]) for r in second.rows] == [(1, 1), (2, 2), (3, 30)]
    assert [r["step"] for r in read_jsonl(tmp_path / "metrics.jsonl")] == [1, 2, 3]
    assert [r["step"] for r in read_jsonl(tmp_path / "metrics.discarded.jsonl")] == [3, 4]
    second.close()
    assert tb_scalars(tmp_path / "tb")["x"] == [(1, 1.0), (2, 2.0), (3, 30.0)]


def test_a_line_cut_by_a_kill_is_dropped_and_the_csv_rebuilt(tmp_path):
    log = RunLogger(tmp_path, CONFIG, tensorboard=False)
    log.log(1, {"a": 1.0})
    log.log(2, {"a": 2.0, "b": 3.0})
    with open(tmp_path / "metrics.jsonl", "a") as f:
        f.write('{"step": 3, "a": 4')  # torn
    (tmp_path / "metrics.csv").write_text("step,time\n1,")  # and a cut CSV
    again = RunLogger(tmp_path, CONFIG, tensorboard=False)
    assert [r["step"] for r in again.rows] == [1, 2]
    again.log(3, {"a": 5.0})
    assert [r["step"] for r in read_jsonl(tmp_path / "metrics.jsonl")] == [1, 2, 3]
    table = read_csv(tmp_path / "metrics.csv")
    assert table[0] == ["step", "time", "run_time", "a", "b"] and [r[0] for r in table[1:]] == ["1", "2", "3"]
    (tmp_path / "metrics.jsonl").write_text('{"step": 1}\nnot json\n{"step": 2}\n')
    with pytest.raises(LoggerError, match=r"metrics.jsonl: line 2 is not valid JSON"):
        RunLogger(tmp_path, CONFIG, tensorboard=False)


def test_changed_config_on_resume_is_kept_beside_the_first(tmp_path):
    RunLogger(tmp_path, CONFIG, tensorboard=False)
    RunLogger(tmp_path, dict(CONFIG, total_steps=10), tensorboard=False)
    RunLogger(tmp_path, dict(CONFIG, total_steps=10), tensorboard=False)
    assert json.loads((tmp_path / "config.json").read_text()) == CONFIG
    assert json.loads((tmp_path / "config.1.json").read_text())["total_steps"] == 10
    assert not (tmp_path / "config.2.json").exists()


@pytest.mark.parametrize("keys,expected", [
    (("eval_success", "eval_return", "train_return"), "eval_success"),
    (("eval_return", "train_return"), "eval_return"),
    (("train_return",), "train_return"),
    ((), None),
])
def test_close_writes_summary_and_curve(tmp_path, keys, expected):
    import matplotlib.image

    log = RunLogger(tmp_path, CONFIG, tensorboard=False)
    for step in (10, 20, 30):
        log.log(step, {k: step / 30 for k in keys} | {"loss": 1.0})
    assert curve_metric(log.rows) == expected
    log.close({"final_eval_return": 1.0})
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["summary"] == {"final_eval_return": 1.0} and summary["rows"] == 3
    assert summary["last"]["step"] == 30
    image = matplotlib.image.imread(tmp_path / "curve.png")
    assert image.shape[0] == 400 and image.shape[1] == 1000
    with pytest.raises(LoggerError, match="after close"):
        log.log(40, {"loss": 1.0})


def test_tensorboard_missing_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "tensorboardX", None)
    monkeypatch.setitem(sys.modules, "torch", None)
    with pytest.raises(LoggerError, match="tensorboard=True needs tensorboardX"):
        RunLogger(tmp_path, CONFIG)
    assert list(tmp_path.iterdir()) == [], "a logger that cannot start touches no file"
    RunLogger(tmp_path, CONFIG, tensorboard=False).log(1, {"x": 1.0})


def test_tensorboardx_is_imported_without_its_extras():
    """tensorboardX's import leaves out torch, boto3, google-cloud-storage and Comet (`TENSORBOARDX_EXTRAS`:
    seconds of a GPU machine's start for torch alone) and leaves no marker behind: in a fresh process none of
    them is imported after `check_sinks`, and each stays importable (here google-cloud-storage, where
    installed)."""
    import subprocess
    from pathlib import Path

    code = ("import importlib.util, sys\n"
            "from tqc_jax.run.logger import TENSORBOARDX_EXTRAS, check_sinks\n"
            "check_sinks(tensorboard=True)\n"
            "assert 'tensorboardX' in sys.modules\n"
            "assert not [n for n in TENSORBOARDX_EXTRAS if n in sys.modules], [n for n in TENSORBOARDX_EXTRAS if n in sys.modules]\n"
            "if importlib.util.find_spec('google') and importlib.util.find_spec('google.cloud.storage'):\n"
            "    import google.cloud.storage\n"
            "print('OK')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                         cwd=str(Path(__file__).resolve().parents[1]))
    assert out.returncode == 0 and out.stdout.strip().endswith("OK"), out.stdout[-2000:] + out.stderr[-3000:]


def test_wandb_missing_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", None)  # import wandb -> ImportError
    with pytest.raises(LoggerError, match="wandb_project='proj' was given but wandb is not installed"):
        RunLogger(tmp_path, CONFIG, tensorboard=False, wandb_project="proj")


def test_wandb_gets_rows_and_resumes_the_same_run(tmp_path, monkeypatch):
    calls = []

    class FakeRun:
        def __init__(self, **kw):
            self.id = kw["id"] or "abc123"
            self.summary = {}
            calls.append(("init", kw))

        def log(self, data, step):
            calls.append(("log", step, data))

        def finish(self):
            calls.append(("finish",))

    monkeypatch.setitem(sys.modules, "wandb", types.SimpleNamespace(init=lambda **kw: FakeRun(**kw)))
    log = RunLogger(tmp_path, CONFIG, tensorboard=False, wandb_project="proj")
    log.log(5, {"loss": 2.0})
    log.close({"score": 1.0})
    RunLogger(tmp_path, CONFIG, tensorboard=False, wandb_project="proj").close()
    inits = [c[1] for c in calls if c[0] == "init"]
    assert inits[0]["project"] == "proj" and inits[0]["config"] == CONFIG and inits[0]["id"] is None
    assert inits[1]["id"] == "abc123" and inits[1]["resume"] == "allow"
    logs = [c for c in calls if c[0] == "log"]
    assert logs[0][1] == 5 and logs[0][2]["loss"] == 2.0
    assert calls.count(("finish",)) == 2
