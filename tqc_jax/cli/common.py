"""What every command-line entry point shares (train, evaluate, the grid): the exit statuses, the one-line
bad-input error, and tyro parsing whose rejections become that one line instead of tyro's box.

Every `InputError` (the project's bad-input errors, `tqc_platform.errors`) is printed as one line with exit
status 2; a NaN/Inf loss exits with 3; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import contextlib
import io
import re
import sys
from typing import Sequence

from tqc_platform.errors import InputError

EXIT_BAD_INPUT = 2
EXIT_NON_FINITE = 3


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
