#!/usr/bin/env python
"""Builds every generated Markdown table from its files (`tqc_jax.analysis.tables`): `python scripts/make_tables.py`
writes them, `--check` only compares (exit status 1 and one line when a committed table differs). A source that
cannot be read, a provenance value its evidence file contradicts, or a citation of no file: one line, exit status 2."""

import dataclasses
import sys
from pathlib import Path
from typing import Tuple

from tqc_jax.analysis import headline
from tqc_jax.analysis.tables import REGISTRY, update
from tqc_jax.cli.common import report_input_error, tyro_cli
from tqc_platform.errors import InputError

ROOT = Path(__file__).resolve().parent.parent


@dataclasses.dataclass(frozen=True)
class MakeTablesArgs:
    """Build the generated tables (the index of policies/, ...) from their files."""

    check: bool = False
    """Compare only: exit status 1, with one line naming what differs, when a committed table is not its build."""
    root: Path = ROOT
    """The repository checkout whose tables are built (default: the one this script is in)."""
    tables: Tuple[str, ...] = ()
    """Only these tables (by name; default every registered one)."""


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = tyro_cli(MakeTablesArgs, argv, "make_tables.py")
        unknown = [t for t in args.tables if t not in REGISTRY]
        if unknown:
            raise InputError(f"--tables {unknown[0]}: no such table (one of {', '.join(REGISTRY)})")
        chosen = [REGISTRY[t] for t in args.tables] if args.tables else None
        changed = []
        if not args.tables or "figure_headline" in args.tables:  # first: the figure's table cites its data
            changed += headline.update_figure(args.root, write=not args.check)
        changed += update(args.root, write=not args.check, tables=chosen)
    except InputError as e:
        return report_input_error(e)
    if args.check and changed:
        print(f"tables differ from their files: {'; '.join(changed)} (run python scripts/make_tables.py)",
              file=sys.stderr)
        return 1
    names = args.tables or tuple(REGISTRY)
    print(f"wrote: {'; '.join(changed)}" if changed else f"up to date: {', '.join(sorted(names))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
