"""Recorded tables (`tqc_jax.analysis.records`) and the finder of tables typed by hand (`tables.hand_typed`)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tqc_jax.analysis import records, tables

RECORD = {
    "columns": ["env", "env steps/s", "note"],
    "rows": [["ant", 18300, "a | b"], ["hopper", 1.5, "x"]],
    "provenance": {"date": "2026-12-25", "machine": "NVIDIA H200", "commit": "8b11abf"},
    "source": "the run's log.",
    "files": ["docs/results/raw.log"],
    "note": "One line under the table.",
}


def write_tree(tmp_path: Path) -> Path:
    (tmp_path / "docs" / "results" / "records").mkdir(parents=True)
    (tmp_path / "docs" / "results" / "raw.log").write_text("raw\n")
    (tmp_path / "docs" / "results" / "records" / "speed.json").write_text(json.dumps(RECORD))
    return tmp_path


def test_a_record_renders_as_written(tmp_path):
    # Strings as written ('|' escaped), numbers as Python writes them, the record and its raw file cited from docs/.
    root = write_tree(tmp_path)
    sources, render, validate = records.record_table("docs/results/records/speed.json", "docs")
    assert sources(root) == ["docs/results/records/speed.json"] and validate(root) == []
    md = render({"docs/results/records/speed.json": RECORD})
    assert md.splitlines()[:4] == ["| env | env steps/s | note |", "|---|---|---|", "| ant | 18300 | a \\| b |",
                                   "| hopper | 1.5 | x |"]
    assert md.splitlines()[5] == ("Recorded in [speed.json](results/records/speed.json) (NVIDIA H200, 2026-12-25, "
                                  "8b11abf): the run's log.; raw: [raw.log](results/raw.log)")
    assert md.splitlines()[6] == "One line under the table."
    table = tables.Table("speed", "docs/X.md", sources, render, validate)
    assert tables.build(root, table) == md  # its citations name files that exist


@pytest.mark.parametrize("change, problem", [
    ({"rows": [["ant", 1]]}, "row 1 must be a list of 3 cells, got ['ant', 1]"),
    ({"rows": [["ant", True, "x"]]}, "row 1: every cell is a string or a number"),
    ({"provenance": {"date": "2026-12-25"}}, "'provenance' needs 'machine'"),
    ({"source": " "}, "'source' must be a sentence"),
    ({"files": ["docs/results/gone.log"]}, "'files' names docs/results/gone.log, which does not exist"),
    ({"columns": []}, "'columns' must be a non-empty list of strings"),
])
def test_a_bad_record_is_one_line_naming_what_is_wrong(tmp_path, change, problem):
    root = write_tree(tmp_path)
    bad = dict(RECORD, **change)
    (root / "docs" / "results" / "records" / "speed.json").write_text(json.dumps(bad))
    _, render, validate = records.record_table("docs/results/records/speed.json", "docs")
    assert validate(root) == [f"docs/results/records/speed.json: {problem}"]
    with pytest.raises(tables.TableError, match="table speed: docs/results/records/speed.json: "):
        tables.build(root, tables.Table("speed", "docs/X.md", *records.record_table(
            "docs/results/records/speed.json", "docs")))


def test_a_missing_field_is_named(tmp_path):
    assert records.problems({"columns": ["a"], "rows": [["1"]], "source": "s."}, tmp_path) == [
        "the field 'provenance' is missing"]
    assert records.problems([1, 2], tmp_path) == ["a record is a JSON object, got list"]


def test_tables_outside_blocks_skip_generated_blocks_and_code():
    text = "\n".join([
        "# T", "| a | b |", "|---|---|", "| 1 | 2 |", "",          # line 2: a table typed by hand
        "<!-- table:x -->", "| gen |", "|---|", "<!-- /table:x -->",  # generated: not listed
        "```", "| in code |", "```",                                  # fenced: not a table
        "| c |", "|---|",                                             # line 13: another
    ])
    assert tables.tables_outside_blocks(text) == [(2, "| a | b |"), (13, "| c |")]


def test_hand_typed_lists_what_is_neither_generated_nor_descriptive(tmp_path, monkeypatch):
    (tmp_path / "docs").mkdir()
    (tmp_path / "README.md").write_text("| you want | read |\n|---|---|\n")
    (tmp_path / "docs" / "R.md").write_text("x\n| run | return |\n|---|---|\n")
    monkeypatch.setattr(tables, "DESCRIPTIVE", {("README.md", "| you want | read |"): "a map of the docs"})
    assert tables.hand_typed(tmp_path) == ["docs/R.md:2: | run | return |"]


def test_a_table_in_a_list_item_keeps_its_indentation():
    # The block between indented markers is the table's own text (the closing marker's indentation is not part of
    # it), and a new block is put back with the closing marker indented as the opening one: the list item goes on.
    text = "1. item\n\n   <!-- table:t -->\n   | a |\n   |---|\n   <!-- /table:t -->\n\n   more of the item\n"
    assert tables.block(text, "t") == "   | a |\n   |---|"
    assert tables.splice(text, "t", "   | b |\n   |---|") == (
        "1. item\n\n   <!-- table:t -->\n   | b |\n   |---|\n   <!-- /table:t -->\n\n   more of the item\n")
    flush = "<!-- table:t -->\n| a |\n<!-- /table:t -->\n"
    assert tables.splice(flush, "t", "| b |") == "<!-- table:t -->\n| b |\n<!-- /table:t -->\n"
