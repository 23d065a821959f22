"""What every command-line entry point shares (train, evaluate, the grid): the exit statuses, the one-line
bad-input error, and tyro parsing whose rejections become that one line instead of tyro's box.

Every `InputError` (the project's bad-input errors, `tqc_platform.errors`) is printed as one line with exit
status 2; a NaN/Inf loss exits with 3; Ctrl-C that ends a command (while it compiles, or the second one of a
training run) exits with 130 and one line saying what the run directory holds (`report_interrupt`); anything
else is a bug and keeps its traceback. Before anything uses JAX, `start_platform` checks $XLA_FLAGS and starts
the backend $JAX_PLATFORMS asks for (`tqc_platform.preflight`), so that a platform fault is one line too.
"""

from __future__ import annotations

import contextlib
import io
import re
import sys
import time
from pathlib import Path
from typing import Callable, Optional, Sequence, TypeVar

from tqc_platform.errors import InputError

EXIT_BAD_INPUT = 2
EXIT_NON_FINITE = 3
EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a command Ctrl-C ended
T = TypeVar("T")


class CLIError(InputError):
    """Bad input: printed as one line, exit status 2."""


_BOX_EDGES = "│╭╮╰╯┃┏┓┗┛|"
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def tyro_message(text: str) -> str:
    """tyro's error (a title, sections split by rules, wrapped lines; drawn as a box, or as plain text when the
    stream cannot show box characters) as one line: the first paragraph of the message, plus the flags of a
    "Perhaps you meant" section."""
    lines = [_ANSI.sub("", line).strip() for line in text.splitlines()]
    while lines and not lines[0]:
        lines.pop(0)
    boxed = bool(lines) and lines[0].startswith(("╭", "┏"))
    if lines and not boxed:
        lines = lines[1:]  # the plain form's first line is the title (the box puts it into its top edge)
    lines = [line.strip(_BOX_EDGES).strip() for line in lines]
    sections, current = [], []
    for line in lines:
        if line and set(line) <= set("─━-╌ "):  # a rule between sections (the box's bottom edge included)
            if current:
                sections.append(current)
            current = []
        elif boxed and line[:1] == "─":  # the box's top edge, with the title in it
            continue
        else:
            current.append(line)
    if current:
        sections.append(current)
    if not sections:
        return ""
    first = []
    for line in sections[0]:
        if not line:
            if first:
                break
            continue
        first.append(line)
    message = re.sub(r"\s+", " ", " ".join(first)).strip()
    message = re.sub(r"^Error parsing (\S+?):", r"\1:", message)
    message = re.sub(r"no type matching (\S+) could be instantiated from \[(.*)\]\.?$", r"expected \1, got \2", message)
    message = re.sub(r"invalid literal for int\(\) with base 10: (.*)$", r"expected an integer, got \1", message)
    message = re.sub(r"could not convert string to float: (.*)$", r"expected a number, got \1", message)
    for section in sections[1:]:
        if section and section[0].lower().startswith("perhaps you meant"):
            flags = [line.split()[0] for line in section[1:] if line.startswith("-")]
            if flags:
                message += f" (perhaps you meant {', '.join(dict.fromkeys(flags))})"
    return message


def tyro_cli(cls, args: Sequence[str], prog: str, **kw):
    """`tyro.cli(cls, args=args, prog=prog, **kw)`, with a rejected command line raised as one-line `CLIError`
    instead of tyro's box (`--help` and what tyro prints on success pass through)."""
    import tyro

    captured = io.StringIO()
    try:
        with contextlib.redirect_stderr(captured):
            return tyro.cli(cls, args=list(args), prog=prog, **kw)
    except SystemExit as e:
        if e.code in (0, None):
            raise
        message = tyro_message(captured.getvalue()) or f"cannot parse the arguments {' '.join(args)!r}"
        captured = io.StringIO()  # reported as the one line: not printed again
        raise CLIError(message) from None
    finally:
        sys.stderr.write(captured.getvalue())


def report_input_error(e: InputError) -> int:
    """Prints a bad-input error as the one line the entry points promise; returns the exit status (2)."""
    print(f"error: {e}", file=sys.stderr, flush=True)
    return EXIT_BAD_INPUT


# ------------------------------------------------------------------------------------------ the platform
def wants_help(argv: Sequence[str]) -> bool:
    return any(a in ("-h", "--help") for a in argv)


def start_platform(argv: Sequence[str], initialize: Optional[Callable[[], T]] = None) -> Optional[T]:
    """What an entry point runs before anything else touches JAX: $XLA_FLAGS checked (XLA would abort the
    process on a flag it does not know), then `initialize()` (e.g. `jax.distributed.initialize`, which must
    come before the backend), then the backend started (a CUDA install without a GPU is named). Each fault is
    a one-line `tqc_platform.preflight.PlatformError`. `--help` skips the checks. Returns `initialize()`'s result."""
    from tqc_platform.preflight import check_xla_flags, start_backend

    if not wants_help(argv):
        check_xla_flags()
    result = initialize() if initialize is not None else None
    if not wants_help(argv):
        start_backend()
    return result


def check_coordinator_port(address: Optional[str], process_id: Optional[int]) -> None:
    """Process 0 of a multi-process run listens on the coordinator's port: one already in use is a one-line
    `CLIError` now (inside `jax.distributed.initialize` it is a gRPC error line, and a segfault)."""
    from tqc_platform.preflight import port_problem

    host, _, port = (address or "").rpartition(":")
    if process_id != 0 or not host:
        return  # only process 0 listens; an address without a port is jax's to refuse
    if not port.isdigit():
        raise CLIError(f"--coordinator-address {address}: the port {port!r} is not a number; give host:port")
    problem = port_problem(int(port))
    if problem:
        raise CLIError(f"--coordinator-address {address}: {problem}; choose another port")


# ----------------------------------------------------------------------------------------------- Ctrl-C
def run_dir_state(run_dir: Optional[Path]) -> str:
    """What an interrupted run leaves in `run_dir`, and what to do with it, as the end of one line."""
    if run_dir is None:
        return "nothing was written"
    if not Path(run_dir).is_dir():  # never created, or created and left empty: the run removes it (run.lock)
        return f"nothing was trained; {run_dir} does not exist (run the command again to start over)"
    run_dir = Path(run_dir)
    from tqc_jax.run.checkpoint import list_steps

    steps = list_steps(run_dir / "checkpoints")
    if steps:
        return (f"{run_dir} is resumable from its checkpoint at env step {steps[-1]:,}: python scripts/train.py "
                f"--resume {run_dir}")
    if not any(run_dir.iterdir()):
        return f"nothing was trained; {run_dir} is empty (run the command again to start over)"
    return (f"{run_dir} holds no checkpoint yet, so nothing can be resumed; remove it or choose another --run-dir "
            "to start again")


def newest_run_dir(pattern_dir: Path, since: float) -> Optional[Path]:
    """The run's default directory (runs/ENV-ALGO-sSEED[-kK]-TIME): the newest one like `pattern_dir` (a
    default dir of the run's config, with a later time) changed at or after `since`."""
    prefix = pattern_dir.name.rsplit("-", 2)[0] + "-"
    try:
        found = [p for p in pattern_dir.parent.iterdir() if p.name.startswith(prefix) and p.is_dir()
                 and p.stat().st_mtime >= since - 1.0]
    except OSError:
        return None
    return max(found, key=lambda p: p.name, default=None)


def interrupted_run_dir(run) -> Optional[Path]:
    """The run directory of `run`: its parsed `TrainArgs` or its `RunSpec` (None: interrupted before either);
    a default one (runs/ENV-ALGO-sSEED-TIME, chosen when the run started) is looked up (`newest_run_dir`)."""
    if run is None:
        return None
    from tqc_jax.run.spec import RunSpec, default_run_dir

    if isinstance(run, RunSpec):
        given, cfg = run.run_dir, run.cfg
    else:
        given, cfg = run.resume or run.run_dir, run.config
    return Path(given) if given else newest_run_dir(default_run_dir(cfg, run.num_seeds), STARTED)


def report_interrupt(run) -> int:
    """Prints the one line of a training command that Ctrl-C ended, saying what its run dir holds (`run`: its
    `TrainArgs` or `RunSpec`, None where it was interrupted before); returns the exit status (130)."""
    print(f"interrupted: {run_dir_state(interrupted_run_dir(run))}", file=sys.stderr, flush=True)
    return EXIT_INTERRUPTED


STARTED = time.time()  # when this process imported the CLI: a default run dir changed since then is this run's
