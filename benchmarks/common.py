"""Shared helpers for the benchmark scripts: timing, environment description, result files."""

from __future__ import annotations

import datetime as _dt
import json
import platform
import statistics
import subprocess
import time
from pathlib import Path
from typing import Callable

import envs  # noqa: F401  - sets the CPU XLA flag where safe, before jax starts
import jax


def preflight() -> None:
    """XLA_FLAGS that XLA would abort on, and JAX_PLATFORMS=cuda without a CUDA plugin, as one line and exit
    status 2 before a benchmark starts JAX (`tqc_platform.preflight`; the backend itself is not started here:
    a parent process must not take GPU memory before its children)."""
    import sys

    try:
        from tqc_platform.preflight import platform_problem, xla_flags_problem
    except ImportError:  # an older checkout measured with --code DIR
        return
    problem = xla_flags_problem() or platform_problem()
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        raise SystemExit(2)


preflight()
try:
    from tqc_platform import package_versions
except ImportError:  # an older checkout measured with --code DIR (program_size.py): it kept them in tqc_jax.policy
    from tqc_jax.policy import package_versions


def device_name() -> str:
    d = jax.devices()[0]
    if d.platform == "gpu":
        try:
            name = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"], capture_output=True,
                                  text=True, timeout=10).stdout.strip().splitlines()[0]
            return name
        except Exception:  # noqa: BLE001
            return d.device_kind
    import os

    return f"CPU ({os.cpu_count()} cores, {platform.processor() or platform.machine()})"


def header() -> dict:
    return {"date": _dt.datetime.now().isoformat(timespec="seconds"), "device": device_name(),
            "backend": jax.default_backend(), "versions": package_versions()}


def git_rev(path: str | Path | None = None) -> str | None:
    """The commit of the checkout at `path` (default: this repo), with "+dirty" for uncommitted changes."""
    cwd = str(path or Path(__file__).resolve().parents[1])
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=cwd,
                             timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, cwd=cwd, timeout=10).stdout.strip()
    except Exception:  # noqa: BLE001 - no git, or not a checkout
        return None
    return (rev + ("+dirty" if dirty else "")) if rev else None


def command_line() -> str:
    import shlex
    import sys

    return " ".join(shlex.quote(a) for a in [Path(sys.argv[0]).name] + sys.argv[1:])


def split_train_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """(the script's own arguments, the train.py flags after a `--`)."""
    if "--" in argv:
        i = argv.index("--")
        return argv[:i], argv[i + 1:]
    return list(argv), []


CONFIG_FLAGS = ("--agent.", "--buffer.", "--her.", "--normalizer.", "--loop.", "--algo", "--num-envs", "--total-steps",
                "--seed", "--episode-length", "--physics")


def flag_name(arg: str) -> str:
    """`--loop.batch_size=8` -> `--loop.batch-size` (tyro takes either spelling)."""
    return arg.split("=", 1)[0].replace("_", "-")


def check_config_flags(train_args: list[str], fixed: tuple[str, ...] = ()) -> None:
    """Only config flags after `--`, and none of `fixed`; else a one-line error (exit status 2)."""
    import sys

    for a in train_args:
        if not a.startswith("--"):
            continue
        name = flag_name(a)
        msg = None
        if not name.startswith(CONFIG_FLAGS):
            accepted = ", ".join(f + "*" if f.endswith(".") else f for f in CONFIG_FLAGS)
            msg = f"{name} after -- is not a config flag (accepted: {accepted})"
        elif name in fixed:
            msg = f"{name} after -- is set by this script itself; use its own option instead"
        if msg:
            print(f"error: {msg}", file=sys.stderr)
            raise SystemExit(2)


def train_config(env: str, train_args: list[str] = (), fixed: tuple[str, ...] = ()):
    """The TrainConfig `scripts/train.py --env ENV TRAIN_ARGS` would train (its preset and flag parsing).
    Only config flags are accepted, and none of `fixed` (flags the calling script sets itself); bad flags end
    the process with a one-line error (exit status 2)."""
    import sys

    try:
        from tqc_jax.cli.main import CLIError, parse_train_args
    except ImportError:  # an older checkout measured with --code DIR: the flat layout before 2026-12-22
        from tqc_jax.cli import parse_train_args
        from tqc_jax.cliutil import CLIError
    from tqc_jax.config import ConfigError

    def fail(msg: str):
        print(f"error: {msg}", file=sys.stderr)
        raise SystemExit(2)

    check_config_flags(train_args, fixed)
    try:
        return parse_train_args(["--env", env, *train_args]).config
    except (CLIError, ConfigError, ValueError) as e:
        fail(str(e))


def time_fn(fn: Callable[[], object], repeats: int = 5) -> tuple[float, float, list[float]]:
    """Compile+first-call time, then the median of `repeats` timed calls (block_until_ready)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return first, statistics.median(times), times


def write(out: str | None, payload: dict) -> None:
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(payload, indent=2))


def finish(out: str | None, res: dict, md: str) -> dict:
    """Prints the markdown table `md` last, stores it in `res` and writes OUT (JSON) and OUT.md."""
    res["markdown"] = md
    print(md, flush=True)
    write(out, res)
    if out:
        Path(out).with_suffix(".md").write_text(md)
    return res


def train_with_env_override(train_args: list[str], name: str, value, env_ok: Callable[[str], bool],
                            env_rule: str) -> int:
    """`scripts/train.py` with `train_args` (one seed, one device, from scratch), the MJX env built as
    ``envs.make(ENV, name=value)``: the override the training config does not hold. RUN_DIR/<name>.json
    records it. Bad input (the env fails `env_ok`, whose rule `env_rule` names; an invalid value) is one line
    and exit status 2. Returns the exit status."""
    import sys

    from tqc_jax.cli.main import CLIError, parse_train_args, setup_compile_cache, spec_from_args
    from tqc_jax.run.training_run import train_spec
    from tqc_jax.training.programs import Trainer

    try:
        targs = parse_train_args(train_args)
        if targs.num_seeds != 1 or str(targs.devices) != "1" or targs.host_env or targs.resume:
            raise CLIError("this script trains one seed on one device from scratch (no --num-seeds, --devices, "
                           "--host-env or --resume)")
        if not env_ok(targs.env):
            raise CLIError(f"--env {targs.env}: {name} is an override of {env_rule} only")
        setup_compile_cache(targs.compile_cache)
        spec = spec_from_args(targs, train_args)
        env = envs.make(spec.cfg.env, **{name: value})
    except (CLIError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    result = train_spec(spec, program=Trainer(spec.cfg, env=env))
    (result.run_dir / f"{name}.json").write_text(json.dumps({"env": spec.cfg.env, name: value}) + "\n")
    print(f"trained {spec.cfg.env} with {name}={value}: {result.run_dir}")
    return 0


def env_override_main(argv, doc: str, flag: str, kind, helptext: str, check, accepts, label: str) -> int:
    """The whole `main` of a script that trains with one env override (`fetch_slide_train.py`,
    `fetch_substeps_train.py`): parse `--FLAG VALUE` before ``--``, check VALUE with `check` (a ValueError is one
    line, exit 2), then `train_with_env_override` with the rest of the command line."""
    import argparse
    import sys

    own, train_args = split_train_args(sys.argv[1:] if argv is None else list(argv))
    p = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    p.add_argument(f"--{flag.replace('_', '-')}", type=kind, required=True, help=helptext)
    value = getattr(p.parse_args(own), flag)
    try:
        check(value)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return train_with_env_override(train_args, flag, value, accepts, label)
