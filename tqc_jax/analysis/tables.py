"""Tables generated from files: every registered Markdown table is built from the files it names by one command,
`python scripts/make_tables.py` (`--check` compares instead of writing), so no number in them is typed by hand.

A table is a `Table`:

* `name`, and the Markdown file it lives in (`target`, relative to the repository root), between the markers
  ``<!-- table:NAME -->`` and ``<!-- /table:NAME -->``; the rest of the file is the author's;
* `sources(root)`: the files it is built from, relative to the root;
* `render(files)`: a pure function of their parsed contents (`files[path]`: a JSON file's value, any other
  file's text) to the Markdown between the markers;
* `validate(root)` (optional): problems with the sources that no table should be built from, one line each.

A generated block's relative links (``[text](path)``, from the target's folder) are what it cites: `update`
refuses a block whose citations name no file. Adding a table is one `register(Table(...))` below.

The tables of each group of documents are specs in their own module (`tables_results`: README, RESULTS,
EXPERIMENTS; `tables_benchmarks`: BENCHMARKS; `tables_envs`: the env and reference documents), registered here;
a table whose measurement kept no results file of its own is a record (`tqc_jax.analysis.records`). Those modules
also name the tables that hold no results (`DESCRIPTIVE`): `hand_typed(root)` lists every other table of
README.md and docs/*.md that stands outside a generated block, and a test requires that list to be empty.

Imports nothing of `tqc_jax` but the analysis modules named above, and no JAX.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

from tqc_platform.errors import InputError
from tqc_platform.files import atomic_write_text

from tqc_jax.analysis import headline, provenance, tables_benchmarks, tables_envs, tables_results


class TableError(InputError):
    """A table that cannot be built or placed (a source or a marker missing, a citation of no file): one line."""


@dataclass(frozen=True)
class Table:
    """One generated table (see the module's docstring)."""

    name: str
    """Its markers' name: ``<!-- table:NAME -->`` ... ``<!-- /table:NAME -->``."""
    target: str
    """The Markdown file that holds it, relative to the repository root."""
    sources: Callable[[Path], List[str]]
    """`sources(root)`: the files it is built from, relative to `root`."""
    render: Callable[[Mapping[str, Any]], str]
    """`render({path: parsed contents})`: the Markdown between the markers; pure."""
    validate: Optional[Callable[[Path], List[str]]] = None
    """`validate(root)`: what is wrong with the sources, one line each (none: nothing to build it from)."""


REGISTRY: Dict[str, Table] = {}


def register(table: Table) -> Table:
    """Adds `table` to the tables `update` builds; a second table of the same name is a `TableError`."""
    if not re.fullmatch(r"[A-Za-z0-9_.-]+", table.name):
        raise TableError(f"a table name is letters, digits, '_', '.' or '-', got {table.name!r}")
    if table.name in REGISTRY:
        raise TableError(f"a table named {table.name!r} is registered already (target {REGISTRY[table.name].target})")
    REGISTRY[table.name] = table
    return table


def markers(name: str) -> Tuple[str, str]:
    """The comment lines that open and close table `name` in its target file."""
    return f"<!-- table:{name} -->", f"<!-- /table:{name} -->"


def _span(text: str, name: str, where: str) -> Tuple[int, int]:
    """(start, end) of the text between the markers of table `name`: each exactly once, opening first."""
    begin, end = markers(name)
    counts = (text.count(begin), text.count(end))
    if counts != (1, 1):
        raise TableError(f"{where} must hold {begin} and {end} once each, found {counts[0]} and {counts[1]}")
    start, stop = text.index(begin) + len(begin), text.index(end)
    if stop < start:
        raise TableError(f"{where}: {end} comes before {begin}")
    while stop > start and text[stop - 1] in " \t":  # the closing marker's indentation is not the block's
        stop -= 1
    return start, stop


def _indent(text: str, name: str) -> str:
    """The spaces and tabs before the opening marker of table `name` on its line (a table in a list item)."""
    at = text.index(markers(name)[0])
    line_start = text.rfind("\n", 0, at) + 1
    prefix = text[line_start:at]
    return prefix if not prefix.strip(" \t") else ""


def block(text: str, name: str, where: str = "the file") -> str:
    """What stands between the markers of table `name` in `text` (without the newlines next to the markers)."""
    start, stop = _span(text, name, where)
    return text[start:stop].strip("\n")


def splice(text: str, name: str, new_block: str, where: str = "the file") -> str:
    """`text` with the block of table `name` replaced by `new_block`, one newline after and before the markers;
    the closing marker gets the opening one's indentation (a table inside a list item stays in it)."""
    start, stop = _span(text, name, where)
    rest = text[stop:].lstrip(" \t")
    return text[:start] + "\n" + new_block.strip("\n") + "\n" + _indent(text, name) + rest


def cited_paths(markdown: str) -> List[str]:
    """The relative link targets of `markdown` (``[text](path)``), anchors dropped; web and mail links left out."""
    out = []
    for target in re.findall(r"\]\(([^)\s]+)\)", markdown):
        if re.match(r"[a-z][a-z0-9+.-]*:", target, re.I) or target.startswith("#"):
            continue
        out.append(target.split("#", 1)[0])
    return out


def missing_citations(root: Path, table: Table, markdown: str) -> List[str]:
    """The links of `markdown` (placed in `table.target`) that name no file or folder under `root`."""
    base = (Path(root) / table.target).parent
    return [p for p in cited_paths(markdown) if not (base / p).exists()]


def read_sources(root: Path, table: Table) -> Dict[str, Any]:
    """{path: parsed contents} of the table's sources (JSON files parsed, other files as text)."""
    files = {}
    for rel in table.sources(Path(root)):
        path = Path(root) / rel
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as e:
            raise TableError(f"table {table.name}: cannot read its source {rel}: {e.strerror or e}") from None
        try:
            files[rel] = json.loads(text) if rel.endswith(".json") else text
        except ValueError as e:
            raise TableError(f"table {table.name}: its source {rel} is not valid JSON: {e}") from None
    return files


def build(root: Path, table: Table) -> str:
    """Table `table` rendered from its sources under `root` (validated first, and its citations checked)."""
    problems = table.validate(Path(root)) if table.validate is not None else []
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise TableError(f"table {table.name}: {problems[0]}{more}")
    markdown = table.render(read_sources(root, table)).strip("\n")
    missing = missing_citations(root, table, markdown)
    if missing:
        raise TableError(f"table {table.name} cites files that do not exist (from {table.target}): "
                         f"{', '.join(missing)}")
    return markdown


def _line_diff(old: str, new: str) -> str:
    """How two blocks differ, in a few words: "3 of 9 lines differ, the first at line 4 of the block"."""
    a, b = old.splitlines(), new.splitlines()
    differ = sum(x != y for x, y in zip(a, b)) + abs(len(a) - len(b))
    first = next((i for i, (x, y) in enumerate(zip(a, b)) if x != y), min(len(a), len(b)))
    return f"{differ} of {max(len(a), len(b))} lines differ, the first at line {first + 1} of the block"


def update(root: Path, write: bool = True, tables: Optional[Sequence[Table]] = None) -> List[str]:
    """Builds every table (or those of `tables`) and, with `write`, puts each in its target file. Returns one
    phrase per table whose committed block differs from its build ("NAME in TARGET: how"), empty when all agree.
    Nothing is written unless every table builds."""
    root = Path(root)
    tables = list(REGISTRY.values()) if tables is None else list(tables)
    texts: Dict[str, str] = {}
    changed, dirty = [], set()
    for table in tables:
        path = root / table.target
        if table.target not in texts:
            try:
                texts[table.target] = path.read_text(encoding="utf-8")
            except OSError as e:
                raise TableError(f"table {table.name}: cannot read its target {table.target}: "
                                 f"{e.strerror or e}") from None
        new = build(root, table)
        old = block(texts[table.target], table.name, table.target)
        if old != new:
            changed.append(f"{table.name} in {table.target}: {_line_diff(old, new)}")
            texts[table.target] = splice(texts[table.target], table.name, new, table.target)
            dirty.add(table.target)
    if write:
        for target in sorted(dirty):
            atomic_write_text(root / target, texts[target])
    return changed


register(Table("policies", "policies/README.md", provenance.source_files, provenance.render_index,
               provenance.problems))
register(Table("headline_goal", "README.md", headline.goal_sources, headline.render_goal, headline.problems))
register(Table("headline_tqc_sac", "README.md", headline.tqc_sac_sources, headline.render_tqc_sac, headline.problems))
register(Table("utd_map", "docs/EXPERIMENTS.md", *headline.included("docs/results/experiments/utd_map/utd_map.md", "docs")))
register(Table("figure_headline", "README.md", headline.figure_sources, headline.render_figure))
register(Table("time_to_solve", "docs/BENCHMARKS.md", headline.time_to_solve_sources, headline.render_time_to_solve))
register(Table("brax_compare", "docs/BENCHMARKS.md",
               *headline.included("docs/results/gpu/2026-12-21_h200/brax_compare_ant_165s.md", "docs")))

for _spec in tables_results.TABLES + tables_benchmarks.TABLES + tables_envs.TABLES:
    register(Table(**_spec))

DESCRIPTIVE: Dict[Tuple[str, str], str] = {**tables_results.DESCRIPTIVE, **tables_benchmarks.DESCRIPTIVE,
                                           **tables_envs.DESCRIPTIVE}
"""(target, header line) -> why that table holds no results (a map of files, options, envs)."""


def documents(root: Path) -> List[str]:
    """The Markdown files whose tables must be generated or descriptive: README.md and docs/*.md."""
    root = Path(root)
    return ["README.md"] + sorted(p.relative_to(root).as_posix() for p in (root / "docs").glob("*.md"))


def tables_outside_blocks(text: str) -> List[Tuple[int, str]]:
    """(line number, header line) of every Markdown table of `text` outside the generated blocks (the marker
    comments of `markers`) and outside fenced code."""
    out, inside, fenced, previous = [], False, False, False
    for number, line in enumerate(text.splitlines(), 1):
        stripped = line.strip()
        if stripped.startswith("```"):
            fenced = not fenced
        if re.match(r"<!-- table:[A-Za-z0-9_.-]+ -->", stripped):
            inside = True
        elif re.match(r"<!-- /table:[A-Za-z0-9_.-]+ -->", stripped):
            inside = False
        is_row = stripped.startswith("|") and not fenced
        if is_row and not previous and not inside:
            out.append((number, stripped))
        previous = is_row
    return out


def hand_typed(root: Path) -> List[str]:
    """"FILE:LINE: header" for every table of `documents(root)` neither generated nor in `DESCRIPTIVE`."""
    out = []
    for rel in documents(root):
        text = (Path(root) / rel).read_text(encoding="utf-8")
        out += [f"{rel}:{n}: {head[:100]}" for n, head in tables_outside_blocks(text) if (rel, head) not in DESCRIPTIVE]
    return out


__all__ = ["Table", "TableError", "REGISTRY", "register", "markers", "block", "splice", "cited_paths",
           "missing_citations", "read_sources", "build", "update", "DESCRIPTIVE", "documents",
           "tables_outside_blocks", "hand_typed"]
