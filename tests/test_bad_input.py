"""Bad input to the four entry points (train, evaluate, grid, campaign): one line on stderr naming the bad value,
exit status 2, nothing already written touched; an internal error keeps its traceback instead. Also: the final
evaluation of a stopped run joins its last chunk's row."""

import hashlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import tiny
from tqc_jax.cli.main import EXIT_BAD_INPUT, evaluate_main, parse_train_args, spec_from_args, train_main
from tqc_jax.cli.common import tyro_message
from tqc_platform.errors import InputError, InputValueError

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TINY = tiny.args()


def snapshot(d: Path) -> dict:
    """Every file under `d`: size, mtime and content hash (what "nothing touched" compares)."""
    return {str(p.relative_to(d)): (p.stat().st_size, p.stat().st_mtime_ns, hashlib.sha1(p.read_bytes()).hexdigest())
            for p in sorted(d.rglob("*")) if p.is_file()}


def one_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


@pytest.fixture(scope="module")
def stopped_run(tmp_path_factory):
    """A tiny run of 400 planned env steps without periodic evaluations, stopped by a hook after its second chunk
    (env step 200): its final evaluation is the one a stop (SIGINT, --max-minutes) adds."""
    from tqc_jax.run.training_run import train_spec

    d = tmp_path_factory.mktemp("runs") / "stopped"
    args = parse_train_args(TINY + ["--total-steps", "400", "--loop.eval-every", "0", "--run-dir", str(d)])
    spec = spec_from_args(args)
    result = train_spec(spec, hooks=[lambda carry, step, ms: step >= 200])
    assert result.summary["env_steps"] == 200
    return d


def copy_of(run: Path, tmp_path: Path) -> Path:
    dst = tmp_path / run.name
    shutil.copytree(run, dst)
    return dst


# ------------------------------------------------------------------------------------------- logger
def test_amend_joins_the_last_row_and_discards_nothing(tmp_path):
    from tqc_jax.run.logger import RunLogger

    log = RunLogger(tmp_path, {"env": "x"}, tensorboard=False)
    log.log(10, {"loss": 1.0})
    log.log(20, {"loss": 0.5})
    log.amend(20, {"eval_return": 3.0})  # the same step: one row with both
    log.amend(30, {"eval_return": 4.0})  # a later step: a row of its own
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [(r["step"], r.get("loss"), r.get("eval_return")) for r in rows] == [(10, 1.0, None), (20, 0.5, 3.0),
                                                                                (30, None, 4.0)]
    assert (tmp_path / "metrics.csv").read_text().splitlines()[2].endswith(",0.5,3.0")
    assert not (tmp_path / "metrics.discarded.jsonl").exists()
    log.close()


# ------------------------------------------------------------------------------------------- train
def test_final_evaluation_of_a_stopped_run_joins_its_last_row(stopped_run):
    rows = [json.loads(line) for line in (stopped_run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [100, 200]
    last = rows[-1]
    assert "critic_loss" in last and "updates" in last and "eval_success" in last, last  # training and eval in one row
    assert "eval_success" not in rows[0]
    assert not (stopped_run / "metrics.discarded.jsonl").exists()
    header = (stopped_run / "metrics.csv").read_text().splitlines()
    assert len(header) == 3 and "eval_success" in header[0].split(",")
    summary = json.loads((stopped_run / "summary.json").read_text())
    assert summary["last"]["critic_loss"] == last["critic_loss"] and "eval_success" in summary["summary"]["final"]


@pytest.mark.parametrize("extra,message", [
    (["--seed", "100000000000000000000"], "LoopConfig.seed must be an integer in [0, 4294967295]"),
    (["--seed", "-1"], "got -1"),
    (["--seed", "4294967295", "--num-seeds", "2"], "the seeds run up to 4294967296, past the largest seed"),
    (["--loop.batch-size", "1000", "--buffer.capacity", "400"],
     "loop.batch_size=1000 is larger than the replay buffer (buffer.capacity=400"),
    (["--num-envs", "abc"], "error: --num-envs: expected {None}|INT, got 'abc'"),
    (["--loop.seed", "1.5"], "error: --loop.seed: expected an integer, got '1.5'"),
    (["--agent.n-quantilez", "5"], "--agent.n-quantilez is not a setting of --algo tqc"),
    (["--algo", "sac", "--agent.n-quantiles", "5"], "error: --agent.n-quantiles is not a setting of --algo sac"),
    (["--agent.activation", "sigmoid"], "invalid choice 'sigmoid' for argument '--agent.activation'"),
    (["--bogus-flag"], "Unrecognized options: --bogus-flag"),
    (["--devices", "abc"], "--devices must be a positive integer or 'all', got 'abc'"),
    (["--env", "hopr"], "unknown env 'hopr'. Did you mean hopper?"),
    (["--host-env", "FetchReech-v4"], "unknown Gymnasium env id 'FetchReech-v4'"),  # no gymnasium-robotics notice
])
def test_bad_flags_are_one_line_before_anything_is_written(extra, message, capsys, tmp_path):
    d = tmp_path / "r"
    assert train_main(TINY + extra + ["--run-dir", str(d)]) == EXIT_BAD_INPUT
    assert message in one_line(capsys)
    assert not d.exists()


def test_a_missing_logging_sink_is_named_before_anything_compiles(capsys, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "wandb", None)  # `import wandb` raises ImportError, installed or not
    d = tmp_path / "r"
    assert train_main(TINY + ["--log.wandb-project", "X", "--run-dir", str(d)]) == EXIT_BAD_INPUT
    assert "wandb_project='X' was given but wandb is not installed" in one_line(capsys)
    assert not d.exists()
    out = capsys.readouterr().out
    assert "compiled" not in out


def test_run_dir_below_a_file(capsys, tmp_path):
    f = tmp_path / "notes.txt"
    f.write_text("mine")
    assert train_main(TINY + ["--run-dir", str(f / "run")]) == EXIT_BAD_INPUT
    assert one_line(capsys) == f"error: --run-dir {f / 'run'}: {f} is a file, not a directory; choose another --run-dir"
    assert f.read_text() == "mine"


def test_resume_to_fewer_or_the_same_steps_is_refused_and_touches_nothing(stopped_run, capsys, tmp_path):
    d = copy_of(stopped_run, tmp_path)
    before = snapshot(d)
    assert train_main(["--resume", str(d), "--total-steps", "100", "--log.no-progress-bar"]) == EXIT_BAD_INPUT
    assert (f"error: --resume {d}: the run has trained 200 env steps, more than --total-steps 100"
            in one_line(capsys))
    assert train_main(["--resume", str(d), "--total-steps", "200", "--log.no-progress-bar"]) == EXIT_BAD_INPUT
    assert f"--resume {d}: the run already finished its 200 env steps" in one_line(capsys)
    assert snapshot(d) == before


def test_ctrl_c_while_compiling_a_resumed_run_leaves_it_resumable(stopped_run, capsys, tmp_path, monkeypatch):
    from tqc_jax.cli.main import EXIT_INTERRUPTED
    from tqc_jax.training.programs import Program

    def interrupted(self, carry):
        raise KeyboardInterrupt  # what Ctrl-C raises while XLA compiles

    monkeypatch.setattr(Program, "compile", interrupted)
    d = copy_of(stopped_run, tmp_path)
    before = snapshot(d)
    assert train_main(["--resume", str(d), "--total-steps", "400", "--log.no-progress-bar"]) == EXIT_INTERRUPTED
    assert capsys.readouterr().err.strip().splitlines() == [
        f"interrupted: {d} is resumable from its checkpoint at env step 200: python scripts/train.py --resume {d}"]
    assert snapshot(d) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_resuming_a_read_only_run_is_refused_before_compiling(stopped_run, capsys, tmp_path):
    d = copy_of(stopped_run, tmp_path)
    before = snapshot(d)
    subprocess.run(["chmod", "-R", "a-w", str(d)], check=True)
    try:
        assert train_main(["--resume", str(d), "--total-steps", "400", "--log.no-progress-bar"]) == EXIT_BAD_INPUT
        assert one_line(capsys) == (f"error: --resume {d} is not writable by this user; make it writable or resume a "
                                    "copy of it")
        d.chmod(0o755)  # the folder writable, its metrics.jsonl not: still refused, naming the file
        assert train_main(["--resume", str(d), "--total-steps", "400", "--log.no-progress-bar"]) == EXIT_BAD_INPUT
        assert one_line(capsys).startswith(f"error: --resume {d}: {d}/")
    finally:
        subprocess.run(["chmod", "-R", "u+w", str(d)], check=True)
    assert "compiled" not in capsys.readouterr().out
    assert snapshot(d) == before


def test_truncated_checkpoint_is_one_line_without_event_loop_tracebacks(stopped_run, tmp_path):
    # Truncating the state's data file fails one read while orbax has others in flight; those finish after orbax
    # closed its event loop; uncollected, each prints "RuntimeError: Event loop is closed" (checkpoint.py keeps them quiet).
    d = copy_of(stopped_run, tmp_path)
    data = sorted((d / "checkpoints" / "200" / "state" / "d").iterdir())
    assert data
    for f in data:
        with open(f, "r+b") as fh:
            fh.truncate(f.stat().st_size // 2)
    before = snapshot(d)
    proc = subprocess.run([sys.executable, str(HERE / "scripts" / "train_cli.py"), "--resume", str(d), "--total-steps",
                           "300", "--log.no-progress-bar"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == EXIT_BAD_INPUT, proc.stderr[-3000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr[-3000:]
    assert lines[0].startswith(f"error: {d / 'checkpoints' / '200'}: cannot read checkpoint: ")
    assert "is not valid for value of size" in lines[0]  # the innermost cause: the file is shorter than written
    assert snapshot(d) == before


def test_an_internal_value_error_keeps_its_traceback(monkeypatch, tmp_path):
    # A shape check inside the jitted loop (here: the buffer's insert) is a bug, not bad input: not exit 2.
    from tqc_jax.data import buffer

    def broken_add(*args, **kwargs):
        raise ValueError("buffer.add: got a leaf of shape (3,), the buffer stores (2,)")

    monkeypatch.setattr(buffer, "add", broken_add)
    with pytest.raises(ValueError, match="buffer.add: got a leaf of shape"):
        train_main(TINY + ["--total-steps", "100", "--run-dir", str(tmp_path / "r")])


def test_input_errors_are_one_class():
    from envs.playground import PlaygroundNotInstalledError
    from tqc_jax.data.buffer import BufferTooLargeError
    from tqc_jax.run.checkpoint import CheckpointError
    from tqc_jax.cli.main import CLIError
    from tqc_jax.config import ConfigError
    from tqc_jax.cli.evaluate import EvalError
    from tqc_jax.run.logger import LoggerError
    from tqc_jax.run.spec import RunError

    for cls in (CLIError, ConfigError, RunError, CheckpointError, LoggerError, EvalError, BufferTooLargeError,
                PlaygroundNotInstalledError):
        assert issubclass(cls, InputError), cls
    assert not issubclass(ConfigError, ValueError)  # tyro would box a ValueError raised while it builds a config
    import envs

    with pytest.raises(InputValueError, match="unknown env 'hopr'"):  # still a ValueError for library callers
        envs.make("hopr")


def test_tyro_boxes_become_one_line():
    box = ("╭─ Unrecognized options ───────────────────────╮\n"
           "│ Unrecognized options: --agent.n-quantilez, 5 │\n"
           "│ ──────────────────────────────────────────── │\n"
           "│ Perhaps you meant:                           │\n"
           "│     --agent.n-quantiles INT                  │\n"
           "│         N: atoms per critic. (default: 25)   │\n"
           "│ ──────────────────────────────────────────── │\n"
           "│ For full helptext, run tqc-train --help      │\n"
           "╰──────────────────────────────────────────────╯\n")
    assert tyro_message(box) == "Unrecognized options: --agent.n-quantilez, 5 (perhaps you meant --agent.n-quantiles)"
    plain = ("Value error\n"  # the form tyro prints where the stream cannot show box characters
             " ------------------------------------------------------------------------------\n"
             "  Error parsing --num-envs: no type matching {None}|INT could be instantiated\n"
             "  from ['abc'].\n"
             "\n"
             "  Got errors:\n"
             "  - <class 'int'>: invalid literal for int() with base 10: 'abc'\n"
             "  ------------------------------------------------------------------------------\n"
             "  For full helptext, see tqc-train --help\n")
    assert tyro_message(plain) == "--num-envs: expected {None}|INT, got 'abc'"


# ---------------------------------------------------------------------------------------- evaluate
def test_evaluate_refuses_a_policy_of_other_spaces_in_mjx(stopped_run, capsys):
    assert evaluate_main(["--policy", str(stopped_run / "policy"), "--env", "toy_counting"]) == EXIT_BAD_INPUT
    line = one_line(capsys)
    assert line.startswith("error: --env toy_counting (the policy was trained on toy_point_goal): the policy takes "
                           "goal observations"), line


@pytest.mark.parametrize("where", ["below_a_file", "a_directory"])
def test_evaluate_checks_out_before_evaluating(stopped_run, capsys, tmp_path, where):
    f = tmp_path / "file"
    f.write_text("mine")
    out = f / "result.json" if where == "below_a_file" else tmp_path
    assert evaluate_main(["--policy", str(stopped_run / "policy"), "--episodes", "2", "--out", str(out)]) == EXIT_BAD_INPUT
    err = capsys.readouterr()
    assert f"--out {out}" in err.err and len(err.err.strip().splitlines()) == 1
    assert "episodes: return" not in err.out  # nothing was evaluated
    assert f.read_text() == "mine"


def test_evaluate_creates_the_folder_of_out(stopped_run, capsys, tmp_path):
    out = tmp_path / "no" / "such" / "result.json"
    assert evaluate_main(["--policy", str(stopped_run / "policy"), "--episodes", "2", "--batch", "2",
                          "--out", str(out)]) == 0
    assert json.loads(out.read_text())["episodes"] == 2


@pytest.mark.parametrize("extra,message", [
    (["--episodes", "abc"], "error: --episodes: expected an integer, got 'abc'"),
    (["--episodes", "0"], "error: --episodes must be positive, got 0"),
    (["--env", "nope"], "unknown env 'nope'"),
])
def test_evaluate_bad_flags(stopped_run, capsys, extra, message):
    assert evaluate_main(["--policy", str(stopped_run / "policy")] + extra) == EXIT_BAD_INPUT
    assert message in one_line(capsys)


# -------------------------------------------------------------------------------------------- grid
def test_grid_out_dir_below_a_file_and_bad_flags(capsys, tmp_path):
    from tqc_jax.experiments.grid import main

    f = tmp_path / "notes.txt"
    f.write_text("mine")
    assert main(["--env", "toy_counting", "--out-dir", str(f / "grid")]) == EXIT_BAD_INPUT
    assert one_line(capsys) == f"error: --out-dir {f / 'grid'}: {f} is a file, not a directory; choose another --out-dir"
    assert f.read_text() == "mine"
    assert main(["--env", "toy_counting", "--num-seeds", "x", "--out-dir", str(tmp_path / "g")]) == EXIT_BAD_INPUT
    assert "--num-seeds: expected an integer, got 'x'" in one_line(capsys)
    (tmp_path / "g").mkdir()
    (tmp_path / "g" / "results.json").write_text("{ torn")
    before = snapshot(tmp_path / "g")
    assert main(["--env", "toy_counting", "--out-dir", str(tmp_path / "g")]) == EXIT_BAD_INPUT
    assert "results.json is unreadable" in one_line(capsys)
    assert snapshot(tmp_path / "g") == before


# ---------------------------------------------------------------------------------------- campaign
@pytest.fixture(scope="module")
def campaign():
    spec = importlib.util.spec_from_file_location("campaign_under_test", ROOT / "benchmarks" / "gpu" / "campaign.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.modules.pop(spec.name, None)


@pytest.mark.parametrize("task,message", [
    ("FetchPush:1:--total-steps '1000", "error: task \"FetchPush:1:--total-steps '1000\": cannot split its extra args "
                                        "(No closing quotation)"),
    ("NoSuchEnv:1", "error: task NoSuchEnv: unknown env 'NoSuchEnv'"),
    ("FetchPush:1:--total-steps abc", "error: task FetchPush: --total-steps: expected {None}|INT, got 'abc'"),
])
def test_campaign_validates_every_task_before_starting(campaign, capsys, tmp_path, task, message):
    out, runs = tmp_path / "out", tmp_path / "runs"
    assert campaign.main(["run", "--out", str(out), "--runs-dir", str(runs), task]) == EXIT_BAD_INPUT
    assert one_line(capsys).startswith(message)
    assert not out.exists() and not runs.exists()
