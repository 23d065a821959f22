"""Faults a user meets outside a training run's own checks (issue 31): the Python API's argument types, platform
and launch faults at the entry points, non-finite weights. Each is one line naming what to do (an `InputError`,
exit status 2 at the CLI, or the documented exit status), never a traceback, an assert or a segfault."""

import pytest

import envs
import tqc_jax
from tqc_jax.config import TrainConfig
from tqc_platform.errors import InputError, InputTypeError, InputValueError


# ------------------------------------------------------------------------------ the Python API's types
@pytest.mark.parametrize("args,kwargs,message", [
    (({"env": "FetchPush"},), {}, r"make_train: cfg must be a tqc_jax.TrainConfig, .*got a dict; "
                                  r"tqc_jax.config.from_dict\(d\) builds one"),
    ((None,), {}, r"make_train: cfg must be a tqc_jax.TrainConfig, .*got None$"),
    ((TrainConfig(env="toy_counting"),), {"env": "FetchPush"},
     r"make_train: env must be None \(the env of cfg.env\) or an env object such as envs.make\(name\), got the str "
     r"'FetchPush'; to train on an env by name set cfg.env='FetchPush'"),
    ((TrainConfig(env="toy_counting"),), {"agent_factory": "tqc"}, r"agent_factory must be None .* or a callable"),
])
def test_make_train_checks_its_argument_types(args, kwargs, message):
    with pytest.raises(InputTypeError, match=message) as e:
        tqc_jax.make_train(*args, **kwargs)
    assert isinstance(e.value, TypeError) and "\n" not in str(e.value)


def test_the_loop_and_the_programs_check_their_argument_types():
    from tqc_jax.training.loop import Loop
    from tqc_jax.training.programs import SeedTrainer, Trainer

    for build in (Loop, Trainer, lambda cfg: SeedTrainer(cfg, num_seeds=2)):
        with pytest.raises(InputTypeError, match=r"Loop: cfg must be a tqc_jax.TrainConfig, .*got a dict"):
            build({"env": "toy_counting"})
    with pytest.raises(InputTypeError, match=r"Loop: env must be None .*got the str 'FetchPush'"):
        Loop(TrainConfig(env="toy_counting"), env="FetchPush")


def test_train_spec_checks_its_spec_and_config_types():
    from tqc_jax.run.spec import RunSpec
    from tqc_jax.run.training_run import train_spec

    with pytest.raises(InputTypeError, match="train_spec: spec must be a tqc_jax.run.spec.RunSpec, got a dict"):
        train_spec({"cfg": TrainConfig()})
    with pytest.raises(InputTypeError, match="RunSpec: cfg must be a tqc_jax.TrainConfig"):
        train_spec(RunSpec(cfg=None))


def test_envs_make_checks_types_and_override_values():
    with pytest.raises(InputTypeError, match=r"envs.make: the env name must be a str .*got None"):
        envs.make(None)
    with pytest.raises(InputValueError, match=r"env 'FetchPush': substeps must divide 20 \(one of 1, 2, 4, 5, 10, "
                                              r"20.*got 7") as e:
        envs.make("FetchPush", substeps=7)
    assert isinstance(e.value, ValueError) and e.value.__cause__ is not None  # the env's own check, chained
    with pytest.raises(InputValueError, match=r"env 'PointMaze_UMaze': PointMaze: invalid continuing_task 'x'"):
        envs.make("PointMaze_UMaze", continuing_task="x")
    assert issubclass(InputTypeError, InputError)


# ------------------------------------------------------------------------------------ non-finite weights
def test_evaluate_refuses_an_actor_with_non_finite_weights(tmp_path, capsys):
    import shutil
    from pathlib import Path

    import numpy as np

    from tqc_jax.cli.main import EXIT_BAD_INPUT, evaluate_main
    from tqc_jax.run.policy import PolicyError, load_policy

    d = tmp_path / "nan_policy"
    shutil.copytree(Path(__file__).resolve().parent.parent / "policies" / "PointMaze_UMaze", d)  # no checksums
    with np.load(d / "actor.npz") as z:
        arrays = dict(z)
    arrays["params/MLP_0/Dense_1/kernel"][0, 0] = np.nan
    np.savez(d / "actor.npz", **arrays)
    with pytest.raises(PolicyError, match=r"params/MLP_0/Dense_1 holds non-finite weights \(NaN or Inf\)"):
        load_policy(d)
    assert evaluate_main(["--policy", str(d), "--episodes", "2"]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {d / 'actor.npz'}: params/MLP_0/Dense_1 holds non-finite"), err


# ------------------------------------------------------------------------------ platform and launch faults
import os  # noqa: E402
import socket  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from tqc_platform import preflight  # noqa: E402

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TINY = [
    "--env", "toy_point_goal",
    "--agent.n-quantiles", "5", "--agent.n-critics", "2", "--agent.drop-per-critic", "1",
    "--agent.actor-hidden", "16", "--agent.critic-hidden", "16",
    "--buffer.capacity", "4000",
    "--loop.num-envs", "4", "--loop.batch-size", "32", "--loop.grad-updates-per-step", "2",
    "--loop.steps-per-chunk", "25", "--loop.learning-starts", "40",
    "--loop.num-eval-envs", "4", "--log.no-progress-bar", "--total-steps", "100",
]


def cli(script: str, args, **env):
    """(exit status, stdout, stderr) of `scripts/<script>` with the toy envs registered, `env` added."""
    environ = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p))
    environ.update(env)
    p = subprocess.run([sys.executable, str(HERE / "run_with_toys.py"), str(ROOT / "scripts" / script), *args],
                       env=environ, capture_output=True, text=True, timeout=600)
    return p.returncode, p.stdout, p.stderr


def one_error_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err[-3000:]
    return lines[0]


def on_cpu_only() -> bool:
    import jax

    return jax.default_backend() == "cpu"


@pytest.mark.skipif(not on_cpu_only(), reason="JAX_PLATFORMS=cuda works on a machine with a GPU")
def test_jax_platforms_cuda_without_a_gpu_is_one_line(tmp_path):
    rc, out, err = cli("train.py", TINY + ["--run-dir", str(tmp_path / "r")], JAX_PLATFORMS="cuda")
    assert rc == 2
    line = one_error_line(err)
    assert line.startswith("error: JAX found no CUDA device (JAX_PLATFORMS=cuda; "), line
    assert line.endswith("install `.[cuda]` (CUDA 13, NVIDIA driver >= 580; `.[cuda12]`: >= 525) on a machine with "
                         "an NVIDIA GPU, or unset JAX_PLATFORMS"), line
    assert not (tmp_path / "r").exists()


def test_backend_messages():
    msg = preflight.backend_message("cuda", AssertionError())
    assert msg.startswith("JAX found no CUDA device (JAX_PLATFORMS=cuda; ") and msg.endswith(preflight.CUDA_HINT)
    msg = preflight.backend_message("tpu", RuntimeError("Unable to initialize backend 'tpu': INTERNAL: Failed to open "
                                                        "libtpu.so (set JAX_PLATFORMS='' to automatically choose an "
                                                        "available backend)"))
    assert msg == ("JAX could not start JAX_PLATFORMS=tpu (Unable to initialize backend 'tpu': INTERNAL: Failed to open "
                   "libtpu.so): unset JAX_PLATFORMS or name a backend this machine has (cpu; cuda with `.[cuda]` and "
                   "an NVIDIA GPU)")


def test_an_unknown_xla_flag_is_one_line_before_jax_starts(tmp_path, capsys, monkeypatch):
    """In this process (whose backend runs already) the check is the same: it comes before anything uses JAX, and
    its probe process is where XLA would abort."""
    from tqc_jax.cli.main import EXIT_BAD_INPUT, evaluate_main, train_main

    monkeypatch.setenv("XLA_FLAGS", "--xla_no_such_flag=1")
    monkeypatch.delenv(preflight.CHECKED_ENV, raising=False)
    assert train_main(TINY + ["--run-dir", str(tmp_path / "r")]) == EXIT_BAD_INPUT
    line = one_error_line(capsys.readouterr().err)
    assert line.startswith("error: XLA_FLAGS: XLA (jaxlib "), line
    assert line.endswith("does not know the flag --xla_no_such_flag=1; remove it from XLA_FLAGS (or unset XLA_FLAGS)")
    assert not (tmp_path / "r").exists()
    assert evaluate_main(["--policy", str(ROOT / "policies" / "PointMaze_UMaze")]) == EXIT_BAD_INPUT
    assert one_error_line(capsys.readouterr().err) == line
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "launch_local.py"), "-n", "2", "--", sys.executable,
                        "-c", "print('never')"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stdout == "" and one_error_line(p.stderr) == line


def test_xla_flags_are_probed_unless_known():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=banana")
    env.pop(preflight.CHECKED_ENV, None)
    problem = preflight.xla_flags_problem(env)  # the probe process: XLA's own verdict
    assert problem.startswith("XLA_FLAGS: 'banana' is not a valid value of --xla_force_host_platform_device_count"), problem
    env["XLA_FLAGS"] = "--xla_cpu_enable_fast_math=false"
    assert preflight.xla_flags_problem(env) is None and env[preflight.CHECKED_ENV] == env["XLA_FLAGS"]
    assert preflight.known_flags_only("--xla_force_host_platform_device_count=4")  # no probe for these
    assert not preflight.known_flags_only("--xla_force_host_platform_device_count=x")
    assert not preflight.known_flags_only("--xla_dump_to=/tmp")


def test_a_run_dir_name_over_255_bytes_is_one_line(tmp_path, capsys):
    from tqc_jax.cli.main import EXIT_BAD_INPUT, evaluate_main, train_main

    long = tmp_path / ("x" * 300) / "run"
    assert train_main(TINY + ["--run-dir", str(long)]) == EXIT_BAD_INPUT
    line = one_error_line(capsys.readouterr().err)
    assert line.endswith("is 300 bytes long, more than the 255 the filesystem allows; choose a shorter --run-dir"), line
    assert train_main(TINY + ["--resume", str(long)]) == EXIT_BAD_INPUT
    assert one_error_line(capsys.readouterr().err).endswith("is 300 bytes long, more than the 255 the filesystem allows")
    assert evaluate_main(["--policy", str(long)]) == EXIT_BAD_INPUT
    assert "File name too long" in one_error_line(capsys.readouterr().err)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_run_dir_is_refused_before_anything_is_built(tmp_path, capsys):
    from tqc_jax.cli.main import EXIT_BAD_INPUT, train_main

    d = tmp_path / "ro"
    d.mkdir()
    d.chmod(0o555)
    try:
        assert train_main(TINY + ["--run-dir", str(d)]) == EXIT_BAD_INPUT
    finally:
        d.chmod(0o755)
    assert one_error_line(capsys.readouterr().err) == (f"error: --run-dir {d} is not writable by this user; make it "
                                                       "writable or choose another --run-dir")
    assert not any(d.iterdir())


def test_first_unwritable_names_the_folder_or_file(tmp_path, monkeypatch):
    (tmp_path / "checkpoints" / "100").mkdir(parents=True)
    (tmp_path / "checkpoints" / "100" / "data").write_text("x")
    (tmp_path / "metrics.jsonl").write_text("{}\n")
    refused = set()
    real = os.access
    monkeypatch.setattr(preflight.os, "access", lambda p, mode: Path(p) not in refused and real(p, mode))
    assert preflight.first_unwritable(tmp_path, skip=("checkpoints",)) is None
    refused.add(tmp_path / "checkpoints" / "100" / "data")  # a checkpoint's file: replaced, never written
    assert preflight.first_unwritable(tmp_path, skip=("checkpoints",)) is None
    refused.add(tmp_path / "metrics.jsonl")
    assert preflight.first_unwritable(tmp_path, skip=("checkpoints",)) == tmp_path / "metrics.jsonl"
    refused.add(tmp_path / "checkpoints" / "100")
    assert preflight.first_unwritable(tmp_path / "checkpoints") == tmp_path / "checkpoints" / "100"


def test_ctrl_c_while_compiling_a_new_run_leaves_it_empty(tmp_path, capsys, monkeypatch):
    from tqc_jax.cli.main import EXIT_INTERRUPTED, train_main
    from tqc_jax.training.programs import Trainer

    def interrupted(self, *args):
        raise KeyboardInterrupt  # what Ctrl-C raises while XLA compiles (the jitted init, then the chunk)

    monkeypatch.setattr(Trainer, "init", interrupted)
    d = tmp_path / "r"
    assert train_main(TINY + ["--run-dir", str(d)]) == EXIT_INTERRUPTED == 130
    err = capsys.readouterr().err.strip().splitlines()
    # The run removes the folder it created and left empty (tqc_jax.run.lock), so nothing of it stays.
    assert err == [f"interrupted: nothing was trained; {d} does not exist (run the command again to start over)"]
    assert not d.exists()


def listening_socket():
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s


def test_a_port_in_use_is_one_line_in_launch_local_and_distributed(tmp_path, capsys):
    from tqc_jax.cli.main import EXIT_BAD_INPUT, train_main

    with listening_socket() as s:
        port = s.getsockname()[1]
        assert preflight.port_problem(port) == f"port {port} is in use (another process listens on it)"
        p = subprocess.run([sys.executable, str(ROOT / "scripts" / "launch_local.py"), "-n", "2", "--port", str(port),
                            "--", sys.executable, "-c", "print('never')"], capture_output=True, text=True, timeout=120)
        assert p.returncode == 2 and p.stdout == "", p
        assert one_error_line(p.stderr) == (f"error: --port {port}: port {port} is in use (another process listens on "
                                            "it); choose another --port or leave it out (a free one is chosen)")
        assert train_main(TINY + ["--run-dir", str(tmp_path / "r"), "--distributed", "--coordinator-address",
                                  f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", "0"]) == EXIT_BAD_INPUT
        assert one_error_line(capsys.readouterr().err) == (f"error: --coordinator-address 127.0.0.1:{port}: port {port} "
                                                           "is in use (another process listens on it); choose another port")
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("port", [70000, -1])
def test_a_port_outside_0_65535_is_one_line_in_launch_local_and_distributed(port, tmp_path, capsys):
    from tqc_jax.cli.main import EXIT_BAD_INPUT, train_main

    assert preflight.port_problem(port) == f"port {port} is outside 0-65535 (a TCP port is 16 bits)"
    assert preflight.port_problem(65535) in (None, "port 65535 is in use (another process listens on it)")
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "launch_local.py"), "-n", "2", "--port", str(port),
                        "--", sys.executable, "-c", "print('never')"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stdout == "", p
    assert one_error_line(p.stderr) == (f"error: --port {port}: port {port} is outside 0-65535 (a TCP port is 16 bits); "
                                        "choose another --port or leave it out (a free one is chosen)")
    if port > 0:  # "host:-1" is not a number there: its own line
        assert train_main(TINY + ["--run-dir", str(tmp_path / "r"), "--distributed", "--coordinator-address",
                                  f"127.0.0.1:{port}", "--num-processes", "2", "--process-id", "0"]) == EXIT_BAD_INPUT
        assert one_error_line(capsys.readouterr().err) == (f"error: --coordinator-address 127.0.0.1:{port}: port {port} "
                                                           "is outside 0-65535 (a TCP port is 16 bits); choose another port")
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("command,message", [
    (["no_such_program_here"], "no_such_program_here: command not found (not on PATH)"),
    ([str(ROOT / "README.md")], f"{ROOT / 'README.md'}: not an executable file"),
])
def test_launch_local_with_a_command_it_cannot_run(command, message):
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "launch_local.py"), "-n", "2", "--", *command],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and p.stdout == ""
    assert one_error_line(p.stderr) == f"error: launch_local.py: cannot run the command: {message}"


# --------------------------------------------------------------------------- the same faults elsewhere
def test_ctrl_c_in_a_grid_says_what_its_cells_hold_and_an_empty_cell_starts_again(tmp_path, capsys, monkeypatch):
    from tqc_jax.experiments import grid as grid_mod
    from tqc_jax.training.programs import SeedTrainer

    def interrupted(self, *args):
        raise KeyboardInterrupt  # what Ctrl-C raises while the first cell compiles

    monkeypatch.setattr(SeedTrainer, "init", interrupted)
    out = tmp_path / "grid"
    argv = ["--env", "toy_counting", "--algos", "tqc", "sac", "--num-seeds", "2", "--total-steps", "100",
            "--num-envs", "2", "--out-dir", str(out), "--no-overestimation"]
    assert grid_mod.main(argv) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"interrupted: 0 of 2 cells finished (kept in {out}); the same command continues the grid"], err
    g = grid_mod.GridConfig(env="toy_counting", algos=("tqc", "sac"), num_seeds=2, out_dir=out)
    first = grid_mod.cells(g)[0]
    assert grid_mod.cell_state(g, first) == "new"  # removed (or empty): not "broken"


def test_risk_experiment_bad_input_is_one_line(tmp_path, capsys, monkeypatch):
    import importlib.util

    spec = importlib.util.spec_from_file_location("risk_experiment", ROOT / "scripts" / "risk_experiment.py")
    mod = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "risk_experiment", mod)  # its dataclass looks its module up
    spec.loader.exec_module(mod)
    assert mod.main(["--alphas", "x"]) == 2
    assert one_error_line(capsys.readouterr().err).startswith("error: --alphas: ")
    runs = tmp_path / "runs"
    assert mod.main(["--skip-train", "--alphas", "1.0", "--num-seeds", "1", "--runs-dir", str(runs),
                     "--out-dir", str(tmp_path / "out")]) == 2
    assert one_error_line(capsys.readouterr().err) == (f"error: policy export {runs / 'alpha_1' / 'seed_0' / 'policy'} "
                                                       "does not exist or is not a folder")
    assert not (tmp_path / "out").exists()


def test_benchmarks_refuse_platform_faults_in_one_line(monkeypatch, capsys):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import common
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    monkeypatch.setenv("XLA_FLAGS", "--xla_no_such_flag")
    monkeypatch.delenv(preflight.CHECKED_ENV, raising=False)
    with pytest.raises(SystemExit) as e:
        common.preflight()
    assert e.value.code == 2
    assert "does not know the flag --xla_no_such_flag" in one_error_line(capsys.readouterr().err)
    monkeypatch.delenv("XLA_FLAGS")
    monkeypatch.setenv("JAX_PLATFORMS", "cuda")
    if preflight.platform_problem() is not None:  # no CUDA plugin installed here
        with pytest.raises(SystemExit):
            common.preflight()
        assert one_error_line(capsys.readouterr().err).startswith("error: JAX found no CUDA device")


SIGINT_WHILE_COMPILING = HERE / "scripts" / "sigint_while_compiling.py"  # Ctrl-C once the run compiles


@pytest.mark.slow  # a fresh process (JAX imported, the program built): the smoke tier tests the same path in process
def test_a_real_sigint_while_compiling_exits_130_with_one_line(tmp_path):
    d = tmp_path / "r"
    p = subprocess.run([sys.executable, str(SIGINT_WHILE_COMPILING), *TINY, "--run-dir", str(d)], capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 130, p.stderr[-3000:]
    assert p.stderr.strip().splitlines() == [
        f"interrupted: nothing was trained; {d} does not exist (run the command again to start over)"], p.stderr[-3000:]
    assert not d.exists()  # the run removes the folder it created and left empty (tqc_jax.run.lock)
