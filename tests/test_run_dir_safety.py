"""A run directory stays whole when two things happen at once (issue 31): one writer per run directory (a
lock, tested with real second processes in both orders), a run that stops when its directory vanishes,
resumes that record what they changed, and files written whole-or-nothing with the modes of the user's umask.

The second processes are a small Python one that only takes (or tries) a run dir's lock (`tests/scripts/hold_lock.py`), or the
training CLI itself on tests/test_cli.py's tiny run (`cli`)."""

import json
import os
import signal
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from test_cli import TINY, run_cli
from tqc_platform import files

HERE = Path(__file__).resolve().parent
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join([str(HERE.parent)] + os.environ.get("PYTHONPATH", "").split(os.pathsep)))
SCRIPTS = HERE / "scripts"
HOLD = SCRIPTS / "hold_lock.py"  # takes a run dir's lock and holds it
CLI = SCRIPTS / "train_cli.py"  # the training CLI with the tests' set-up
CLI_UMASK = SCRIPTS / "train_cli_umask.py"  # the same under a given umask


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def hold(path, seconds: float = 300.0) -> subprocess.Popen:
    """A process holding `path`'s lock (returned once it holds it)."""
    proc = subprocess.Popen([sys.executable, str(HOLD), str(path), str(seconds)], stdout=subprocess.PIPE, text=True,
                            env=ENV)
    line = proc.stdout.readline()
    assert line.startswith("holding"), line
    return proc


def try_lock(path) -> subprocess.CompletedProcess:
    """Another process trying to take `path`'s lock (and giving it back at once)."""
    return subprocess.run([sys.executable, str(HOLD), str(path), "0"], capture_output=True, text=True, timeout=120,
                          env=ENV)


def cli(*args, wait: bool = True, umask=None):
    """The training CLI in another process on the tiny run (finished, or started when `wait` is False)."""
    script = [str(CLI)] if umask is None else [str(CLI_UMASK), format(umask, "o")]  # no preexec_fn: threads here
    cmd = [sys.executable] + script + TINY + [str(a) for a in args]
    kw = dict(stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if wait:
        return subprocess.run(cmd, timeout=900, **kw)
    return subprocess.Popen(cmd, **kw)


def wait_for(condition, proc, what: str, timeout: float = 900):
    """Waits for `condition()` while `proc` runs (the deadline only guards against a hung run)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None and not condition():
        time.sleep(0.2)
    if not condition():
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"{what} never happened (exit status {proc.returncode}): {err[-2000:]}")


def checkpoints(d: Path):
    ck = d / "checkpoints"
    return sorted(int(p.name) for p in ck.iterdir() if p.name.isdigit()) if ck.is_dir() else []


# ------------------------------------------------------------------------------- file modes (item 5)
@pytest.fixture(params=[0o022, 0o077, 0o002])
def umask(request):
    old = os.umask(request.param)
    try:
        yield request.param
    finally:
        os.umask(old)


def test_the_umask_is_read_without_changing_it(umask):
    assert files.current_umask() == umask
    assert files.current_umask() == umask  # still the same after the read
    assert files.file_mode() == 0o666 & ~umask and files.dir_mode() == 0o777 & ~umask


def test_atomic_files_and_temp_dirs_get_the_umask_modes(umask, tmp_path):
    plain = tmp_path / "plain.txt"
    plain.write_text("x")  # what any ordinary file of the user gets
    files.atomic_write_text(tmp_path / "a.json", "{}")
    files.atomic_write_bytes(tmp_path / "b.bin", b"\0")
    with files.atomic_path(tmp_path / "c.npz", suffix=".npz") as tmp:
        tmp.write_bytes(b"1")
    d = files.make_temp_dir(tmp_path, ".policy.tmp-")
    assert mode(tmp_path / "a.json") == mode(tmp_path / "b.bin") == mode(tmp_path / "c.npz") == mode(plain)
    assert mode(plain) == 0o666 & ~umask
    (tmp_path / "plain_dir").mkdir()
    assert mode(d) == mode(tmp_path / "plain_dir") == 0o777 & ~umask
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".") and p != d] == []  # no temp file left


def test_a_failed_atomic_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "f.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with files.atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["f.txt"]


def test_a_folder_of_files_is_written_whole(umask, tmp_path):
    """atomic_write_dir: the files in a new folder with the umask's modes, no hidden folder left; a folder that
    already holds files is left alone (False). atomic_write_files: the named files replaced, the others kept."""
    d = tmp_path / "export"
    assert files.atomic_write_dir(d, {"a.npz": b"1", "config.json": b"{}"})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["export"]
    assert {p.name: (p.read_bytes(), mode(p)) for p in d.iterdir()} == {
        "a.npz": (b"1", 0o666 & ~umask), "config.json": (b"{}", 0o666 & ~umask)}
    assert mode(d) == 0o777 & ~umask
    assert not files.atomic_write_dir(d, {"a.npz": b"2"})  # d has files: nothing written
    assert (d / "a.npz").read_bytes() == b"1" and sorted(p.name for p in tmp_path.iterdir()) == ["export"]
    files.atomic_write_files(d, {"a.npz": b"3", "b.npz": b"4"})
    assert {p.name: p.read_bytes() for p in d.iterdir()} == {"a.npz": b"3", "b.npz": b"4", "config.json": b"{}"}
    assert mode(d / "b.npz") == 0o666 & ~umask


def test_a_failed_write_of_several_files_replaces_none(tmp_path):
    (tmp_path / "a").write_bytes(b"old a")
    (tmp_path / "b").write_bytes(b"old b")
    with pytest.raises(TypeError):  # the second file's bytes cannot be written: after the first was, unrenamed
        files.atomic_write_files(tmp_path, {"a": b"new a", "b": 3})
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == {"a": b"old a", "b": b"old b"}  # no temp left


# ------------------------------------------------------------------------------------ one writer (item 1)
def test_a_second_writer_is_refused_with_the_holders_pid_and_host(tmp_path, capsys):
    d = tmp_path / "run"
    holder = hold(d)
    try:
        assert run_cli("--total-steps", "100", "--run-dir", str(d)) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"pid {holder.pid} on host {socket.gethostname()}" in err[0], err
        assert "is in use by another run" in err[0]
        assert sorted(p.name for p in d.iterdir()) == [".tqc-jax.lock"]  # nothing written by the refused run
    finally:
        holder.kill()
        holder.wait()


def test_the_run_holds_its_lock_while_it_trains_and_gives_it_back(tmp_path, capsys):
    from tqc_jax.cli.main import parse_train_args, spec_from_args
    from tqc_jax.run.training_run import train_spec

    d = tmp_path / "run"
    seen = []

    def second_writer(carry, step, ms):  # another process tries to take the lock while this run trains
        if not seen:
            seen.append(try_lock(d))
        return False

    spec = spec_from_args(parse_train_args(TINY + ["--total-steps", "100", "--run-dir", str(d)]))
    train_spec(spec, hooks=[second_writer])
    (other,) = seen
    assert other.returncode == 2 and f"pid {os.getpid()} on host" in other.stdout, other.stdout + other.stderr
    assert not (d / ".tqc-jax.lock").exists()  # given back: the run dir holds what it held before
    assert try_lock(d).returncode == 0


def test_a_stale_lock_is_taken_over_and_said(tmp_path, capsys):
    d = tmp_path / "run"
    holder = hold(d)
    holder.send_signal(signal.SIGKILL)  # its lock file stays, its flock goes with the process
    holder.wait()
    assert (d / ".tqc-jax.lock").exists()
    assert run_cli("--total-steps", "100", "--run-dir", str(d)) == 0
    out = capsys.readouterr().out
    assert f"took over the lock of a run that is gone (pid {holder.pid} on host" in out
    assert (d / "summary.json").is_file() and not (d / ".tqc-jax.lock").exists()


def test_a_failed_start_leaves_no_lock_and_no_new_folder(tmp_path, capsys):
    d = tmp_path / "new" / "run"
    # The buffer's memory is checked after the lock (in TrainingRun.start): the run stops there with one line.
    assert run_cli("--total-steps", "100", "--run-dir", str(d), "--buffer.capacity", str(10**13)) == 2
    assert "buffer.capacity=10,000,000,000,000 needs" in capsys.readouterr().err
    assert not d.exists() and (tmp_path / "new").is_dir()  # the folder it made goes; the parent it made stays


@pytest.mark.slow
def test_two_training_clis_on_one_run_dir_in_both_orders(tmp_path):
    d = tmp_path / "run"
    # A new run holds the dir: a second new run and a resume are refused, naming it.
    first = cli("--total-steps", 10**7, "--run-dir", d, "--checkpoint.every", 100, wait=False)
    wait_for(lambda: checkpoints(d), first, "a first checkpoint")
    for args in (("--total-steps", 400, "--run-dir", d), ("--resume", d, "--total-steps", 10**7)):
        other = cli(*args)
        lines = other.stderr.strip().splitlines()
        assert other.returncode == 2 and len(lines) == 1, other.stderr[-2000:]
        assert f"is in use by another run (pid {first.pid} on host {socket.gethostname()}" in lines[0]
    first.send_signal(signal.SIGINT)  # stops after the chunk, checkpointed: the lock is given back
    assert first.wait(timeout=900) == 0
    # The other order: a resume holds the dir, a second resume is refused; then it dies and its lock is taken over.
    resumer = cli("--resume", d, "--total-steps", 10**7, "--checkpoint.every", 100, wait=False)
    done = checkpoints(d)[-1]
    wait_for(lambda: checkpoints(d)[-1] > done, resumer, "a checkpoint of the resumed run")
    other = cli("--resume", d, "--total-steps", 10**7)
    assert other.returncode == 2 and f"(pid {resumer.pid} on host" in other.stderr, other.stderr[-2000:]
    resumer.send_signal(signal.SIGKILL)
    resumer.wait()
    target = checkpoints(d)[-1] + 100
    last = cli("--resume", d, "--total-steps", target)
    assert last.returncode == 0, last.stderr[-2000:]
    assert f"took over the lock of a run that is gone (pid {resumer.pid} on host" in last.stdout
    rows = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["step"] == target and not (d / ".tqc-jax.lock").exists()


def test_a_second_grid_on_one_out_dir_is_refused(tmp_path, capsys):
    from tqc_jax.experiments.grid import main as grid_main

    out = tmp_path / "grid"
    holder = hold(out)  # as the first grid holds it
    try:
        assert grid_main(["--env", "toy_counting", "--algos", "sac", "--out-dir", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"--out-dir {out} is in use by another run (pid {holder.pid}" in err[0], err
        assert sorted(p.name for p in out.iterdir()) == [".tqc-jax.lock"]
    finally:
        holder.kill()
        holder.wait()


# --------------------------------------------------------------------------- a vanished run dir (item 3)
def replace_with_copy(path: Path) -> None:
    """`path` (a file or folder) replaced by a copy of itself: same content, another inode."""
    import shutil

    tmp = path.with_name(path.name + ".copy")
    (shutil.copytree if path.is_dir() else shutil.copy2)(path, tmp)
    (shutil.rmtree if path.is_dir() else os.unlink)(path)
    os.rename(tmp, path)


@pytest.mark.parametrize("what", ["run dir deleted"] + [pytest.param(w, marks=pytest.mark.slow) for w in
                                                         ("run dir replaced", "config.json", "checkpoints")])
def test_a_run_whose_dir_vanishes_stops_with_one_line_and_is_not_done(what, tmp_path, capsys):
    import shutil

    from tqc_jax.cli.main import parse_train_args, spec_from_args
    from tqc_jax.run.lock import LockError
    from tqc_jax.run.training_run import train_spec

    d = tmp_path / "run"

    def vandal(carry, step, ms):  # after the first checkpoint (step 100), before the second chunk's writes
        if step == 200:
            if what == "run dir deleted":
                shutil.rmtree(d)
            elif what == "run dir replaced":
                replace_with_copy(d)
            else:
                replace_with_copy(d / what)
        return False

    spec = spec_from_args(parse_train_args(TINY + ["--total-steps", "400", "--run-dir", str(d), "--checkpoint.every",
                                                   "100"]))
    with pytest.raises(LockError, match="while the run was writing to it; stopped without writing more") as e:
        train_spec(spec, hooks=[vandal])
    assert ("was deleted" if what == "run dir deleted" else "was replaced") in str(e.value)
    assert "done:" not in capsys.readouterr().out
    if what == "run dir deleted":
        assert not d.exists()  # not re-created
    else:
        rows = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
        assert [r["step"] for r in rows] == [100] and checkpoints(d) == [100] and not (d / "summary.json").exists()


@pytest.mark.slow
def test_rm_rf_of_the_run_dir_under_the_cli_exits_2_without_done(tmp_path):
    import shutil

    d = tmp_path / "run"
    proc = cli("--total-steps", 10**7, "--run-dir", d, "--checkpoint.every", 0, wait=False)  # no save to race with

    def rows():
        return len((d / "metrics.jsonl").read_text().splitlines()) if (d / "metrics.jsonl").is_file() else 0

    wait_for(lambda: rows() >= 2, proc, "two logged chunks")
    shutil.rmtree(d, ignore_errors=True)  # what `rm -rf D` does between two writes
    out, err = proc.communicate(timeout=900)
    assert proc.returncode == 2, err[-2000:]
    last = err.strip().splitlines()[-1]
    # rm -rf may still be on its way through the folder when the run looks: the folder or a file in it is gone
    assert last.startswith(f"error: {d}: the ") and "while the run was writing to it" in last, err[-2000:]
    assert "done:" not in out and not (d / "config.json").exists() and not (d / "summary.json").exists()


# ------------------------------------------------------------------------ resumes record changes (item 4)
def test_every_resume_writes_its_settings_and_what_changed(tmp_path, capsys):
    d = tmp_path / "run"
    assert run_cli("--total-steps", "100", "--run-dir", str(d)) == 0
    first = json.loads((d / "config.json").read_text())
    assert run_cli("--resume", str(d), "--total-steps", "200", "--agent.actor-lr", "0.001", "--seed", "7") == 0
    out = capsys.readouterr().out
    assert ("resume 1 at env step 100 (config.1.json): seeds: [0] -> [7]; train.agent.actor_lr: 0.0003 -> 0.001; "
            "train.loop.seed: 0 -> 7; train.loop.total_steps: 100 -> 200") in out
    one = json.loads((d / "config.1.json").read_text())
    assert one["train"]["agent"]["actor_lr"] == 0.001 and one["train"]["loop"]["seed"] == 7
    assert one["resumed"]["number"] == 1 and one["resumed"]["at_env_step"] == 100
    assert json.loads((d / "config.json").read_text()) == first  # the first settings stay as they were
    # A second resume continues from the newest settings (lr 0.001, seed 7) and writes config.2.json, also when
    # nothing changes but --total-steps.
    assert run_cli("--resume", str(d), "--total-steps", "300") == 0
    out = capsys.readouterr().out
    assert "resume 2 at env step 200 (config.2.json): train.loop.total_steps: 200 -> 300\n" in out
    two = json.loads((d / "config.2.json").read_text())
    assert two["train"]["agent"]["actor_lr"] == 0.001 and two["resumed"]["changes"] == ["train.loop.total_steps: 200 -> 300"]


def test_half_run_dirs_are_refused_with_a_command_that_works(tmp_path, capsys):
    import shutil

    d = tmp_path / "run"
    assert run_cli("--total-steps", "200", "--run-dir", str(d), "--checkpoint.every", "100") == 0
    # Checkpoints but no config.json: the new-run refusal says --resume, and --resume works (settings from the
    # newest checkpoint; config.json written again).
    os.unlink(d / "config.json")
    capsys.readouterr()
    assert run_cli("--total-steps", "300", "--run-dir", str(d)) == 2
    err = capsys.readouterr().err
    assert f"already holds a run's checkpoints (its config.json is gone" in err and f"pass --resume {d}" in err
    assert run_cli("--resume", str(d), "--total-steps", "300") == 0
    out, err = capsys.readouterr()
    assert "resume 1 at env step 200 (config.json, restored)" in out
    assert err == (f"warning: --resume {d}: no config.json; the run goes on with the settings of its newest checkpoint "
                   "(env step 200), written to config.json again\n")
    assert json.loads((d / "config.json").read_text())["train"]["loop"]["total_steps"] == 300
    # config.json but no checkpoint (stopped before its first): --resume starts it again from step 0.
    shutil.rmtree(d / "checkpoints")
    assert run_cli("--total-steps", "100", "--run-dir", str(d)) == 2
    err = capsys.readouterr().err
    assert f"a run stopped before its first checkpoint; pass --resume {d} to start it again from env step 0" in err
    assert run_cli("--resume", str(d), "--total-steps", "100") == 0
    assert capsys.readouterr().err == (f"warning: --resume {d}: no checkpoint; the run starts again from env step 0 with "
                                       "the settings of config.json; its logged rows go to metrics.discarded.jsonl\n")
    rows = [json.loads(line) for line in (d / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [100] and (d / "metrics.discarded.jsonl").is_file()
    # Neither: not a run; the new-run refusal does not point at --resume.
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("x")
    assert run_cli("--total-steps", "100", "--run-dir", str(other)) == 2
    err = capsys.readouterr().err
    assert "holds other files (not a tqc-jax run); choose another --run-dir" in err and "--resume" not in err
    assert run_cli("--resume", str(other)) == 2
    assert "no config.json and no checkpoint there, so it is not a tqc-jax run directory" in capsys.readouterr().err


# ------------------------------------------------- resumes that replace or restart say so (issue 37, item 6)
def fake_run_dir(d: Path, config: str = None, steps=(), unfinished=()) -> Path:
    """A run dir as a resume finds it, without training: config.json's text, finished checkpoint folders (the
    three orbax items of `tqc_jax.run.checkpoint`) and unfinished ones (by name), one logged row."""
    d.mkdir()
    if config is not None:
        (d / "config.json").write_text(config)
    for s in steps:
        for item in ("state", "manifest", "meta"):
            (d / "checkpoints" / str(s) / item).mkdir(parents=True)
    for name in unfinished:
        (d / "checkpoints" / name / "state").mkdir(parents=True)
        (d / "checkpoints" / name / "state" / "part").write_text("half")
    (d / "metrics.jsonl").write_text('{"step": 100}\n')
    return d


def test_a_resume_sets_aside_what_it_passes_over_and_says_so_in_one_line(tmp_path):
    from tqc_jax.run.salvage import set_aside_for_resume

    good = json.dumps({"train": {}})
    # A readable config.json and a finished checkpoint: nothing to say, nothing moved.
    d = fake_run_dir(tmp_path / "ok", good, steps=[100, 200])
    assert set_aside_for_resume(d, [d]) == [] and sorted(os.listdir(d / "checkpoints")) == ["100", "200"]
    # Garbage: renamed beside the new config.json, which the run writes from the newest checkpoint's settings.
    d = fake_run_dir(tmp_path / "garbage", "{not json", steps=[100, 200])
    assert set_aside_for_resume(d, [d]) == [
        f"--resume {d}: config.json is unreadable (JSONDecodeError: Expecting property name enclosed in double quotes: "
        "line 1 column 2 (char 1)); the run goes on with the settings of its newest checkpoint (env step 200), written "
        "to config.json again; kept as config.json.damaged-1"]
    assert (d / "config.json.damaged-1").read_text() == "{not json" and not (d / "config.json").exists()
    # A JSON list, with an earlier damaged copy already set aside: the next free name.
    d = fake_run_dir(tmp_path / "list", "[1, 2]", steps=[100])
    (d / "config.json.damaged-1").write_text("older")
    assert set_aside_for_resume(d, [d]) == [
        f"--resume {d}: config.json holds no run settings (a JSON list); the run goes on with the settings of its "
        "newest checkpoint (env step 100), written to config.json again; kept as config.json.damaged-2"]
    assert (d / "config.json.damaged-1").read_text() == "older" and (d / "config.json.damaged-2").read_text() == "[1, 2]"
    # The newest resume's config.1.json damaged, config.json readable: the run goes on with config.json's settings.
    d = fake_run_dir(tmp_path / "numbered", good, steps=[100])
    (d / "config.1.json").write_text("7")
    assert set_aside_for_resume(d, [d]) == [
        f"--resume {d}: config.1.json holds no run settings (a JSON number); the run goes on with the settings of "
        "config.json; kept as config.1.json.damaged-1"]
    # Only an unfinished checkpoint (a killed or disk-full save): moved aside, the run starts again from step 0.
    d = fake_run_dir(tmp_path / "tmp", good, unfinished=["200.orbax-checkpoint-tmp-1700000000"])
    assert set_aside_for_resume(d, [d]) == [
        f"--resume {d}: its only checkpoint, checkpoints/200.orbax-checkpoint-tmp-1700000000, is unfinished (a save "
        "that was killed or ran out of disk space); the run starts again from env step 0 with the settings of "
        "config.json; the unfinished checkpoint kept in checkpoints.unfinished-1/; its logged rows go to "
        "metrics.discarded.jsonl"]
    assert os.listdir(d / "checkpoints") == []
    assert (d / "checkpoints.unfinished-1" / "200.orbax-checkpoint-tmp-1700000000" / "state" / "part").read_text() == "half"
    # An unfinished checkpoint after finished ones: the run goes on from the newest finished one.
    d = fake_run_dir(tmp_path / "later", good, steps=[100], unfinished=["200.orbax-checkpoint-tmp-1", "300"])
    assert set_aside_for_resume(d, [d]) == [
        f"--resume {d}: checkpoints/200.orbax-checkpoint-tmp-1, checkpoints/300 are unfinished (a save that was killed "
        "or ran out of disk space); the run goes on from its newest finished checkpoint (env step 100); kept in "
        "checkpoints.unfinished-1/"]
    assert os.listdir(d / "checkpoints") == ["100"]
    assert sorted(os.listdir(d / "checkpoints.unfinished-1")) == ["200.orbax-checkpoint-tmp-1", "300"]
    # No checkpoint and nothing logged yet: the restart alone.
    d = fake_run_dir(tmp_path / "none", good)
    (d / "metrics.jsonl").write_text("")
    assert set_aside_for_resume(d, [d]) == [
        f"--resume {d}: no checkpoint; the run starts again from env step 0 with the settings of config.json"]


@pytest.mark.parametrize("damage", ["garbage", "only_unfinished"])
def test_resumes_that_go_on_or_restart_say_so_and_keep_the_old_files(damage, tmp_path, capsys):
    """Through the CLI: a garbage config.json (the run goes on from the checkpoint's settings) and a run whose
    only checkpoint is unfinished (it starts again from step 0; orbax's writer would have deleted it)."""
    d = tmp_path / "run"
    assert run_cli("--total-steps", "100", "--run-dir", str(d)) == 0
    if damage == "garbage":
        (d / "config.json").write_text("{not json")
    else:
        os.rename(d / "checkpoints" / "100", d / "checkpoints" / "100.orbax-checkpoint-tmp-1700000000")
    capsys.readouterr()
    assert run_cli("--resume", str(d), "--total-steps", "200") == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"warning: --resume {d}: "), err
    if damage == "garbage":
        assert "the run goes on with the settings of its newest checkpoint (env step 100)" in err[0]
        assert (d / "config.json.damaged-1").read_text() == "{not json"
        assert json.loads((d / "config.json").read_text())["resumed"]["at_env_step"] == 100
        assert checkpoints(d) == [100, 200]
    else:
        assert "the run starts again from env step 0" in err[0] and "checkpoints.unfinished-1/" in err[0]
        assert (d / "checkpoints.unfinished-1" / "100.orbax-checkpoint-tmp-1700000000").is_dir()
        assert checkpoints(d) == [200] and (d / "metrics.discarded.jsonl").is_file()


# ------------------------------------------------------------------------ a run dir's file modes (item 5)
# 022 is the umask that tells a private temporary file (0600) from an ordinary one (0644): that one in the smoke tier.
@pytest.mark.parametrize("mask", [0o022, pytest.param(0o077, marks=pytest.mark.slow)])
def test_a_run_dirs_files_get_the_modes_of_the_users_umask(mask, tmp_path):
    from tqc_jax.cli.main import evaluate_main

    d = tmp_path / "run"
    p = cli("--total-steps", "200", "--run-dir", d, "--checkpoint.every", "100", umask=mask)
    assert p.returncode == 0, p.stderr[-2000:]
    file_mode, dir_mode = 0o666 & ~mask, 0o777 & ~mask
    for name in ("config.json", "summary.json", "metrics.csv", "metrics.jsonl", "curve.png", "policy/actor.npz",
                 "policy/normalizer.npz", "policy/config.json"):
        assert mode(d / name) == file_mode, (name, oct(mode(d / name)))
    for name in (".", "policy", "tb", "checkpoints"):
        assert mode(d / name) == dir_mode, (name, oct(mode(d / name)))
    old = os.umask(mask)  # scripts/evaluate.py's outputs, written under the same umask
    try:
        assert evaluate_main(["--run", str(d), "--episodes", "4", "--out", str(tmp_path / "eval.json")]) == 0
        assert evaluate_main(["--run", str(d), "--episodes", "4", "--plot-distribution", str(tmp_path / "dist.png")]) == 0
    finally:
        os.umask(old)
    for name in ("eval.json", "dist.png", "dist.json"):
        assert mode(tmp_path / name) == file_mode, (name, oct(mode(tmp_path / name)))


def test_the_campaigns_figure_gets_the_umask_mode(tmp_path):
    sys.path.insert(0, str(HERE.parent / "benchmarks" / "gpu"))
    try:
        import campaign
    finally:
        sys.path.remove(str(HERE.parent / "benchmarks" / "gpu"))
    old = os.umask(0o022)
    try:
        path = campaign.plot([], tmp_path / "campaign.png")
    finally:
        os.umask(old)
    assert mode(path) == 0o644
