"""Generated tables (`tqc_jax.analysis.tables`, `scripts/make_tables.py`) and the policies' provenance files
(`tqc_jax.analysis.provenance`): the committed tables are their files' build, cite only files that exist, and every
provenance value agrees with the evidence file it names. Plain JSON and text: no JAX."""

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest

from tqc_jax.analysis import headline, provenance
from tqc_jax.analysis.tables import (REGISTRY, Table, TableError, block, build, cited_paths, markers,
                                     missing_citations, register, splice, update)

ROOT = Path(__file__).resolve().parent.parent


# ------------------------------------------------------------------------------------ the committed files
def test_committed_tables_are_the_build_of_their_files():
    assert provenance.problems(ROOT) == []
    assert update(ROOT, write=False) == []  # run python scripts/make_tables.py
    assert headline.update_figure(ROOT, write=False) == []  # the picture's data is its files' (the same command)


def test_no_table_of_the_docs_is_typed_by_hand():
    # Every table of README.md and docs/*.md is a generated block or a declared descriptive one (a map of files,
    # options or envs, with its reason in tables_results / tables_benchmarks / tables_envs .DESCRIPTIVE).
    from tqc_jax.analysis.tables import DESCRIPTIVE, documents, hand_typed, tables_outside_blocks

    assert hand_typed(ROOT) == [], "generate it (docs/results/ + a spec), or declare it descriptive with a reason"
    present = {(rel, head) for rel in documents(ROOT) for _, head in tables_outside_blocks((ROOT / rel).read_text())}
    assert sorted(set(DESCRIPTIVE) - present) == []  # no reason kept for a table that is gone
    assert all(reason.strip() for reason in DESCRIPTIVE.values())


@pytest.mark.parametrize("name", sorted(REGISTRY))
def test_committed_tables_cite_only_files_that_exist(name):
    table = REGISTRY[name]
    committed = block((ROOT / table.target).read_text(), name, table.target)
    assert cited_paths(committed), "a table of results cites its files"
    assert missing_citations(ROOT, table, committed) == []


def test_every_committed_policy_has_a_provenance_file_and_the_index_a_row():
    folders = sorted(p.parent.name for p in (ROOT / "policies").glob("*/config.json"))
    assert folders and provenance.source_files(ROOT) == [f"policies/{f}/provenance.json" for f in folders]
    index = block((ROOT / "policies" / "README.md").read_text(), "policies")
    assert [line.split("]")[0][3:] for line in index.splitlines()[2:2 + len(folders)]] == folders


# ------------------------------------------------------------------------------------ the renderer, by hand
def record(task="FetchPush", **changes):
    r = {"format": 1, "task": task, "actor_sha256": "0" * 64,
         "original_env": {"env": "FetchPush-v4", "episodes": 1000, "success": 0.986, "stderr": 0.0037},
         "mjx": {"episodes": 1000, "success": 0.978}, "seed": 1, "env_steps": 2048000, "commit": "7236418",
         "card": "NVIDIA H100 80GB HBM3", "date": "2026-12-17", "train_command": "bash run.sh a|b",
         "eval_command": "python scripts/evaluate.py --policy policies/FetchPush --backend gym",
         "evidence": ["docs/e/README.md"],
         "checks": [{"field": "original_env.success", "file": "docs/e/campaign.json", "key": "r.0.success_rate"},
                    {"field": "mjx.success", "file": "docs/e/campaign.json", "key": "r.0.final"}],
         "notes": "Seed 1 of 3."}
    for name, value in changes.items():
        part, _, leaf = name.partition("__")
        if leaf:
            r[part] = dict(r[part], **{leaf: value})
        else:
            r[part] = value
    return r


def test_the_index_of_two_records_by_hand():
    # 0.986 / 0.978 = 1.00818 -> 1.008. The second: original 0.726 over 300 episodes, MJX unknown -> ratio unknown;
    # its commit and seed are null, no check cites its successes (no links), 4812800 env steps with separators.
    slide = record("FetchSlide", original_env__success=0.726, original_env__stderr=0.0141, original_env__episodes=300,
                   mjx__success=None, mjx__episodes=None, seed=None, commit=None, env_steps=4812800, checks=[],
                   card="NVIDIA H200", date="2026-12-24", train_command="bash s.sh", eval_command=None,
                   notes="commit, seed, mjx.success, mjx.episodes, eval_command: not recorded.")
    files = {"policies/FetchSlide/provenance.json": slide, "policies/FetchPush/provenance.json": record()}
    expected = (
        "| task | original env: success ± s.e. (episodes) | MJX success (episodes) | original / MJX | seed | env steps "
        "| commit | card | date | training command |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
        "| [FetchPush](FetchPush/) | [0.986 ± 0.004 (1000)](../docs/e/campaign.json) | [0.978 (1000)](../docs/e/campaign.json)"
        " | 1.008 | 1 | 2,048,000 | `7236418` | NVIDIA H100 80GB HBM3 | 2026-12-17 | `bash run.sh a\\|b` |\n"
        "| [FetchSlide](FetchSlide/) | 0.726 ± 0.014 (300) | unknown | unknown | unknown | 4,812,800 | unknown "
        "| NVIDIA H200 | 2026-12-24 | `bash s.sh` |\n"
        "\n"
        "The original-env checks:\n"
        "\n"
        "- FetchPush: `python scripts/evaluate.py --policy policies/FetchPush --backend gym`\n"
        "- FetchSlide: unknown\n"
        "\n"
        "Notes:\n"
        "\n"
        "- FetchPush: Seed 1 of 3.\n"
        "- FetchSlide: commit, seed, mjx.success, mjx.episodes, eval_command: not recorded.")
    assert provenance.render_index(files) == expected
    assert provenance.transfer_ratio(record(mjx__success=0.0)) is None  # no ratio of a zero


def test_cited_paths_are_the_relative_links():
    md = "[a](../x/y.json) [b](https://e.org/z) [c](#top) [d](FetchPush/#part) [e](mailto:x@e.org) (f) [g] (h i)"
    assert cited_paths(md) == ["../x/y.json", "FetchPush/"]


# ------------------------------------------------------------------------------------ markers
def test_splice_replaces_only_between_the_markers():
    begin, end = markers("t")
    assert (begin, end) == ("<!-- table:t -->", "<!-- /table:t -->")
    text = f"intro\n{begin}\nold\nrows\n{end}\noutro\n"
    new = splice(text, "t", "\nnew\n\n")
    assert new == f"intro\n{begin}\nnew\n{end}\noutro\n" and block(new, "t") == "new"
    assert splice(f"{begin}{end}", "t", "x") == f"{begin}\nx\n{end}"
    for bad, found in ((f"{begin}\n", "found 1 and 0"), (f"{begin}{end}{begin}", "found 2 and 1")):
        with pytest.raises(TableError, match=f"README.md must hold <!-- table:t --> and <!-- /table:t --> once each, {found}"):
            splice(bad, "t", "x", "README.md")
    with pytest.raises(TableError, match="README.md: <!-- /table:t --> comes before <!-- table:t -->"):
        block(f"{end}{begin}", "t", "README.md")


def test_register_refuses_a_second_table_of_a_name_and_odd_names():
    table = REGISTRY["policies"]
    with pytest.raises(TableError, match="a table named 'policies' is registered already"):
        register(table)
    with pytest.raises(TableError, match="a table name is letters, digits, '_', '.' or '-', got 'a b'"):
        register(Table("a b", "x.md", lambda root: [], lambda files: ""))
    # The engine's own seven, then each group's specs in their modules' order.
    from tqc_jax.analysis import tables_benchmarks, tables_envs, tables_results

    groups = tables_results.TABLES + tables_benchmarks.TABLES + tables_envs.TABLES
    assert list(REGISTRY) == ["policies", "headline_goal", "headline_tqc_sac", "utd_map", "figure_headline",
                              "time_to_solve", "brax_compare"] + [spec["name"] for spec in groups]
    assert len(tables_benchmarks.TABLES) >= 20 and len(tables_envs.TABLES) >= 20


# ------------------------------------------------------------------------------------ a tree of its own
def tiny_tree(root: Path) -> Table:
    """A checkout with one policy T (seed 3), its evidence and provenance, and an index of it to be built."""
    (root / "policies" / "T").mkdir(parents=True)
    (root / "docs").mkdir()
    (root / "policies" / "T" / "config.json").write_text(json.dumps({"env": "T", "train_config": {"loop": {"seed": 3}}}))
    (root / "policies" / "T" / "actor.npz").write_bytes(b"abc")  # sha256 ba7816bf8f01cfea414140de5dae2223b00361a3...
    (root / "docs" / "eval.json").write_text(json.dumps({"success_rate": 0.5, "episodes": 20, "runs": [{"final": 0.75}]}))
    (root / "docs" / "run.log").write_text("done at commit `abc1234`: success 0.500 ± 0.112\n")
    r = record("T", original_env__env="T-v1", original_env__success=0.5, original_env__stderr=0.11180339887498948,
               original_env__episodes=20, mjx__success=0.75, mjx__episodes=20, seed=3, commit="abc1234",
               actor_sha256="ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad",
               evidence=["docs/run.log"], notes="A tiny policy.",
               checks=[{"field": "original_env.success", "file": "docs/eval.json", "key": "success_rate"},
                       {"field": "original_env.episodes", "file": "docs/eval.json", "key": "episodes"},
                       {"field": "mjx.success", "file": "docs/eval.json", "key": "runs.0.final"},
                       {"field": "original_env.stderr", "file": "docs/run.log", "text": "± {:.3f}"},
                       {"field": "commit", "file": "docs/run.log", "text": "commit `{}`: success "
                                                                         "{original_env[success]:.3f}"}])
    write_record(root, r)
    begin, end = markers("policies")
    (root / "policies" / "README.md").write_text(f"# Policies\n\n{begin}\n{end}\n\nhand-written\n")
    return REGISTRY["policies"]


def write_record(root: Path, r) -> None:
    (root / "policies" / "T" / "provenance.json").write_text(json.dumps(r))


def read_record(root: Path):
    return json.loads((root / "policies" / "T" / "provenance.json").read_text())


def test_update_writes_the_index_between_the_markers_and_then_agrees(tmp_path):
    table = tiny_tree(tmp_path)
    assert provenance.problems(tmp_path) == []
    assert update(tmp_path, write=False, tables=[table]) == [
        "policies in policies/README.md: 11 of 11 lines differ, the first at line 1 of the block"]
    assert (tmp_path / "policies" / "README.md").read_text().count("T-v1") == 0  # --check writes nothing
    assert len(update(tmp_path, tables=[table])) == 1
    text = (tmp_path / "policies" / "README.md").read_text()
    assert text.startswith("# Policies\n\n<!-- table:policies -->\n| task |") and text.endswith("\n\nhand-written\n")
    assert "| [T](T/) | [0.500 ± 0.112 (20)](../docs/eval.json) | [0.750 (20)](../docs/eval.json) | 0.667 | 3 |" in text
    assert update(tmp_path, write=False, tables=[table]) == []
    r = read_record(tmp_path)
    r["notes"] = "Changed."
    write_record(tmp_path, r)
    assert update(tmp_path, write=False, tables=[table]) == [
        "policies in policies/README.md: 1 of 11 lines differ, the first at line 11 of the block"]


def test_a_provenance_that_its_files_contradict_is_named(tmp_path):
    tiny_tree(tmp_path)
    good = read_record(tmp_path)
    where = "policies/T/provenance.json: "
    cases = [
        ({"mjx": dict(good["mjx"], success=0.7)}, "mjx.success is 0.7, docs/eval.json at runs.0.final says 0.75"),
        ({"original_env": dict(good["original_env"], stderr=0.2)}, "original_env.stderr: docs/run.log does not contain '± 0.200'"),
        ({"commit": "abc9999"}, "commit: docs/run.log does not contain 'commit `abc9999`: success 0.500'"),
        ({"seed": 0}, "seed is 0, config.json's train_config.loop.seed 3"),
        ({"actor_sha256": "0" * 64}, "actor_sha256 is 000000000000..., actor.npz's ba7816bf8f01...: the policy is not "
                                     "the one described"),
        ({"task": "U"}, "task is 'U', the folder 'T', its config.json's env 'T'"),
        ({"evidence": ["docs/gone.log"]}, "evidence docs/gone.log does not exist"),
        ({"checks": [{"field": "mjx.success", "file": "docs/gone.json", "key": "x"}]},
         "mjx.success cites docs/gone.json, which does not exist"),
        ({"checks": [{"field": "mjx.success", "file": "docs/eval.json", "key": "runs.1.final"}]},
         "mjx.success: docs/eval.json has no key 'runs.1.final' (no '1')"),
        ({"checks": [{"field": "mjx.success", "file": "docs/run.log", "key": "x"}]},
         "mjx.success cites docs/run.log by key, which is not a JSON file"),
        ({"checks": [{"field": "mjx.speed", "file": "docs/eval.json", "key": "x"}]}, "check of an unknown field 'mjx.speed'"),
        ({"checks": [{"field": "mjx.success", "file": "docs/run.log", "text": "{nope}"}]},
         "mjx.success: the check's text '{nope}' cannot be formatted (KeyError: 'nope')"),
        ({"checks": [{"field": "seed", "file": "docs/run.log"}]}, "a check is {field, file, key} or {field, file, text}"),
        ({"commit": None}, "commit is null and notes do not say why (name it there)"),
        ({"mjx": dict(good["mjx"], episodes=None)}, "mjx.episodes is null and notes do not say why"),
        ({"seed": "3"}, "seed must be int or null, got '3'"),
        ({"seed": True}, "seed must be int or null, got True"),
        ({"format": 2}, "format must be 1, got 2"),
        ({"speed": 1}, "unknown field 'speed'"),
    ]
    for change, message in cases:
        write_record(tmp_path, dict(copy.deepcopy(good), **change))
        found = provenance.problems(tmp_path)
        assert len(found) == 1 and found[0].startswith(where + message), (change, found)
    unchecked = [c for c in good["checks"] if c["field"] != "commit"]
    write_record(tmp_path, dict(copy.deepcopy(good), commit=None, checks=unchecked, notes="commit: not recorded."))
    assert provenance.problems(tmp_path) == []
    write_record(tmp_path, dict(copy.deepcopy(good), commit=None, notes="commit: not recorded."))
    assert provenance.problems(tmp_path) == ["policies/T/provenance.json: check of commit, which is null"]
    (tmp_path / "policies" / "T" / "provenance.json").unlink()
    assert provenance.problems(tmp_path) == ["policies/T/provenance.json does not exist"]


def test_update_refuses_contradicted_sources_and_missing_citations(tmp_path):
    table = tiny_tree(tmp_path)
    before = (tmp_path / "policies" / "README.md").read_text()
    r = read_record(tmp_path)
    write_record(tmp_path, dict(r, seed=4))
    with pytest.raises(TableError, match=r"table policies: policies/T/provenance.json: seed is 4, config.json's"):
        update(tmp_path, tables=[table])
    write_record(tmp_path, r)
    cites_nothing = Table("policies", table.target, table.sources, lambda files: "[gone](../docs/gone.json)")
    with pytest.raises(TableError, match=r"table policies cites files that do not exist \(from policies/README.md\): "
                                         r"\.\./docs/gone\.json"):
        build(tmp_path, cites_nothing)
    assert (tmp_path / "policies" / "README.md").read_text() == before


def test_the_command_line_check_and_write(tmp_path):
    tiny_tree(tmp_path)
    script = [sys.executable, str(ROOT / "scripts" / "make_tables.py")]

    def run(*args):
        return subprocess.run(script + ["--tables", "policies"] + list(args), capture_output=True, text=True,
                              cwd=ROOT, timeout=120)

    out = run("--check", "--root", str(tmp_path))
    assert out.returncode == 1 and out.stdout == ""
    assert out.stderr == ("tables differ from their files: policies in policies/README.md: 11 of 11 lines differ, the "
                          "first at line 1 of the block (run python scripts/make_tables.py)\n")
    out = run("--root", str(tmp_path))
    assert out.returncode == 0 and out.stdout.startswith("wrote: policies in policies/README.md")
    out = run("--check", "--root", str(tmp_path))
    assert (out.returncode, out.stdout, out.stderr) == (0, "up to date: policies\n", "")
    (tmp_path / "policies" / "T" / "provenance.json").write_text("{")
    out = run("--root", str(tmp_path))
    assert out.returncode == 2 and out.stderr.startswith("error: table policies: policies/T/provenance.json is not "
                                                         "valid JSON") and len(out.stderr.splitlines()) == 1
