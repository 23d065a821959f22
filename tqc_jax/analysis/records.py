"""Recorded tables: a results table whose numbers live in one JSON file under `docs/results/records/`, rendered
into its Markdown file by `python scripts/make_tables.py` (`tqc_jax.analysis.tables`), never typed by hand.

A record is for a measurement whose own script wrote no results file (the older benchmarks printed a table, and
the table was what was kept). Where a script's JSON or Markdown output exists, the table is built from that
instead. A record holds:

* ``columns``: the header cells; ``rows``: one list of cells per row, as many as the columns (strings are kept
  as written, with their units and markup; numbers are written as Python writes them);
* ``provenance``: at least ``date`` and ``machine`` (the card or CPU), and where known ``commit``, ``command``
  and ``versions``;
* ``source``: one sentence on where the numbers come from (the run's log, or the commit whose document first
  held them when the raw output was not kept);
* optional ``files``: raw outputs the record was read from, relative to the repository root (each must exist),
  and ``note``: one line printed under the table.

`record_table(path, link_from)` gives the (sources, render, validate) of a `tables.Table` for one record.
Imports nothing of `tqc_jax`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable, List, Mapping, Sequence, Tuple

RECORDS = "docs/results/records"
REQUIRED = ("columns", "rows", "provenance", "source")
PROVENANCE_REQUIRED = ("date", "machine")


def problems(record: Any, root: Path) -> List[str]:
    """What is wrong with a parsed record, one line each (empty: it renders)."""
    if not isinstance(record, dict):
        return [f"a record is a JSON object, got {type(record).__name__}"]
    out = [f"the field {k!r} is missing" for k in REQUIRED if k not in record]
    if out:
        return out
    cols, rows = record["columns"], record["rows"]
    if not (isinstance(cols, list) and cols and all(isinstance(c, str) for c in cols)):
        out.append("'columns' must be a non-empty list of strings")
    elif not isinstance(rows, list) or not rows:
        out.append("'rows' must be a non-empty list of rows")
    else:
        for i, row in enumerate(rows):
            if not isinstance(row, list) or len(row) != len(cols):
                out.append(f"row {i + 1} must be a list of {len(cols)} cells, got {row!r:.80}")
            elif any(not isinstance(c, (str, int, float)) or isinstance(c, bool) for c in row):
                out.append(f"row {i + 1}: every cell is a string or a number")
    prov = record["provenance"]
    if not isinstance(prov, dict):
        out.append("'provenance' must be an object")
    else:
        out += [f"'provenance' needs {k!r}" for k in PROVENANCE_REQUIRED if not prov.get(k)]
    if not isinstance(record["source"], str) or not record["source"].strip():
        out.append("'source' must be a sentence")
    for f in record.get("files", []):
        if not (Path(root) / f).exists():
            out.append(f"'files' names {f}, which does not exist")
    return out


def cell(value: Any) -> str:
    """One table cell: a string as written ('|' escaped), a number as Python writes it."""
    return (value if isinstance(value, str) else repr(value)).replace("|", "\\|")


def table_row(cells: Sequence[Any]) -> str:
    """One Markdown table line of `cells` (each by `cell`)."""
    return "| " + " | ".join(cell(c) for c in cells) + " |"


def table_lines(columns: Sequence[Any], rows: Sequence[Sequence[Any]]) -> List[str]:
    """The Markdown lines of a table: the header, the rule under it, one line per row (`table_row`)."""
    return [table_row(columns), "|" + "---|" * len(columns)] + [table_row(r) for r in rows]


def link(path: str, link_from: str) -> str:
    """A Markdown link to `path` (relative to the repository root) from a file in the folder `link_from`."""
    return f"[{Path(path).name}]({os.path.relpath(path, link_from)})"


def render(record: Mapping[str, Any], record_link: str, link_from: str) -> str:
    """The Markdown table of `record`, then one line citing the record file (`record_link`, relative to the
    target's folder) and what it says of the numbers' source; raw `files` are cited relative to `link_from`."""
    lines = table_lines(record["columns"], record["rows"])
    prov = record["provenance"]
    where = ", ".join(str(prov[k]) for k in ("machine", "date", "commit") if prov.get(k))
    files = record.get("files", [])
    raw = ("; raw: " + ", ".join(link(f, link_from) for f in files)) if files else ""
    tail = [f"Recorded in [{Path(record_link).name}]({record_link}) ({where}): {record['source'].strip()}{raw}"]
    if record.get("note"):
        tail.append(f"{record['note'].strip()}")
    return "\n".join(lines) + "\n\n" + "\n".join(tail)


def record_table(path: str, link_from: str) -> Tuple[Callable, Callable, Callable]:
    """(sources, render, validate) of a table built from the record at `path` (relative to the repository root),
    placed in a Markdown file in the folder `link_from` (relative to the root)."""
    record_link = os.path.relpath(path, link_from)

    def sources(root: Path) -> List[str]:
        return [path]

    def render_files(files: Mapping[str, Any]) -> str:
        return render(files[path], record_link, link_from)

    def validate(root: Path) -> List[str]:
        try:
            record = json.loads((Path(root) / path).read_text(encoding="utf-8"))
        except (OSError, ValueError) as e:
            return [f"{path}: {e}"]
        return [f"{path}: {p}" for p in problems(record, root)]

    return sources, render_files, validate


def record_spec(name: str, target: str, record: str = "") -> dict:
    """The spec (`tables.Table`'s fields) of table `name` in the Markdown file `target`, built from the record
    `docs/results/records/<record or name>.json`."""
    sources, render_files, validate = record_table(f"{RECORDS}/{record or name}.json", str(Path(target).parent))
    return dict(name=name, target=target, sources=sources, render=render_files, validate=validate)


__all__ = ["REQUIRED", "PROVENANCE_REQUIRED", "RECORDS", "problems", "cell", "table_row", "table_lines", "link",
           "render", "record_table", "record_spec"]
