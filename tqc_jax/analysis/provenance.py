"""Where each committed policy came from and how well it does: `policies/<task>/provenance.json`, and the index
of them all (`policies/README.md`, the table `policies` of `tqc_jax.analysis.tables`; never typed by hand).

A provenance file (format 1) holds, each value copied from an evidence file of the repository or null:

* `task` (the folder's name, the env its config.json names); `actor_sha256` (of the folder's actor.npz: a
  policy replaced without its provenance is caught); `seed` (the policy's own seed: its config.json's
  `train_config.loop.seed`); `env_steps` (trained for); `commit`, `card`, `date` (of the training run);
  `train_command`, `eval_command` (the original-env check);
* `original_env`: `env`, `episodes`, `success`, `stderr` (the standard error of the success rate over the
  episodes, as `scripts/evaluate.py` prints it after ±); `mjx`: `episodes`, `success`;
* `evidence`: the files that tell the run's story (paths from the repository root); `checks`: where each value
  stands in them, ``{"field": "mjx.success", "file": PATH, "key": "results.0.seeds.1.final"}`` (a JSON file's
  value at that key path, compared exactly: the same number parsed from the same text) or ``{..., "text":
  "success {:.3f}"}`` (that text appears in the file, ``{}`` formatted with the field's value and named fields
  with the record's, as ``{original_env[success]:.3f}``);
* `notes`: why any value is null, naming each null field (e.g. ``commit``), and what else a reader must know.

The transfer ratio (original-env over MJX success) is derived when the index is rendered, never stored.

May import: the standard library only (no JAX, nothing of `tqc_jax`).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional, Tuple

FORMAT = 1
POLICIES = "policies"
FILE = "provenance.json"
_NUM = (int, float)
# field -> (allowed types, may it be null)
FIELDS: Dict[str, Tuple[tuple, bool]] = {
    "format": ((int,), False), "task": ((str,), False), "actor_sha256": ((str,), False),
    "original_env": ((dict,), False), "mjx": ((dict,), False),
    "seed": ((int,), True), "env_steps": ((int,), True), "commit": ((str,), True), "card": ((str,), True),
    "date": ((str,), True), "train_command": ((str,), True), "eval_command": ((str,), True),
    "evidence": ((list,), False), "checks": ((list,), False), "notes": ((str,), False),
}
RESULT_FIELDS = {
    "original_env": {"env": ((str,), False), "episodes": ((int,), True), "success": (_NUM, True),
                     "stderr": (_NUM, True)},
    "mjx": {"episodes": ((int,), True), "success": (_NUM, True)},
}


def source_files(root: Path) -> List[str]:
    """The provenance files under `root`/policies, relative to `root`, in the order of their folders' names."""
    return [f"{POLICIES}/{p.parent.name}/{FILE}" for p in sorted((Path(root) / POLICIES).glob(f"*/{FILE}"))]


def field(record: Mapping[str, Any], name: str) -> Any:
    """The value of the dotted field `name` ("mjx.success") of a provenance record; KeyError if absent."""
    value: Any = record
    for part in name.split("."):
        value = value[part]
    return value


def _at_key(data: Any, key: str) -> Any:
    """The value of a parsed JSON file at the dotted key path `key` (list items by index); KeyError if absent."""
    for part in key.split(".") if key else []:
        if isinstance(data, list) and part.isdigit() and int(part) < len(data):
            data = data[int(part)]
        elif isinstance(data, dict) and part in data:
            data = data[part]
        else:
            raise KeyError(part)
    return data


def _type_problems(record: Mapping[str, Any], fields: Mapping[str, Tuple[tuple, bool]], prefix: str) -> List[str]:
    out = []
    for name, (types, nullable) in fields.items():
        if name not in record:
            out.append(f"{prefix}{name} is missing")
            continue
        value = record[name]
        if value is None and nullable:
            continue
        if isinstance(value, bool) or not isinstance(value, types):
            out.append(f"{prefix}{name} must be {'/'.join(t.__name__ for t in types)}"
                       f"{' or null' if nullable else ''}, got {value!r}")
    return out


def null_fields(record: Mapping[str, Any]) -> List[str]:
    """The dotted names of the record's fields that are null."""
    out = [name for name, (_, nullable) in FIELDS.items() if nullable and record.get(name) is None]
    for part, fields in RESULT_FIELDS.items():
        out += [f"{part}.{name}" for name, (_, nullable) in fields.items()
                if nullable and isinstance(record.get(part), dict) and record[part].get(name) is None]
    return out


def schema_problems(record: Any) -> List[str]:
    """What makes `record` no provenance record of format 1: fields missing or of the wrong type, unknown fields, a
    null value that `notes` does not name."""
    if not isinstance(record, dict):
        return [f"a provenance file holds a JSON object, got {type(record).__name__}"]
    out = _type_problems(record, FIELDS, "")
    out += [f"unknown field {name!r}" for name in record if name not in FIELDS]
    for part, fields in RESULT_FIELDS.items():
        if isinstance(record.get(part), dict):
            out += _type_problems(record[part], fields, f"{part}.")
            out += [f"unknown field '{part}.{n}'" for n in record[part] if n not in fields]
    if not out and record["format"] != FORMAT:
        out.append(f"format must be {FORMAT}, got {record['format']!r}")
    if not out:
        out += [f"{name} is null and notes do not say why (name it there)" for name in null_fields(record)
                if name not in record["notes"]]
    return out


def _check_problem(root: Path, record: Mapping[str, Any], check: Any) -> Optional[str]:
    """Why one entry of `checks` fails, or None."""
    if not isinstance(check, dict) or set(check) not in ({"field", "file", "key"}, {"field", "file", "text"}):
        return f"a check is {{field, file, key}} or {{field, file, text}}, got {check!r}"
    name, rel = check["field"], check["file"]
    try:
        value = field(record, name)
    except (KeyError, TypeError):
        return f"check of an unknown field {name!r}"
    if value is None:
        return f"check of {name}, which is null"
    try:
        text = (Path(root) / rel).read_text(encoding="utf-8")
    except OSError:
        return f"{name} cites {rel}, which does not exist"
    if "text" in check:
        try:
            wanted = check["text"].format(value, **record)
        except (KeyError, IndexError, ValueError, TypeError) as e:
            return f"{name}: the check's text {check['text']!r} cannot be formatted ({type(e).__name__}: {e})"
        return None if wanted in text else f"{name}: {rel} does not contain {wanted!r}"
    try:
        found = _at_key(json.loads(text), check["key"])
    except ValueError:
        return f"{name} cites {rel} by key, which is not a JSON file"
    except KeyError as e:
        return f"{name}: {rel} has no key {check['key']!r} (no {e.args[0]!r})"
    if found == value and isinstance(found, bool) == isinstance(value, bool):
        return None
    return f"{name} is {value!r}, {rel} at {check['key']} says {found!r}"


def _policy_file_problems(record: Mapping[str, Any], folder: Path) -> List[str]:
    """Where the record and the policy's own files disagree: its task, its actor.npz, its seed."""
    out = []
    config = json.loads((folder / "config.json").read_text(encoding="utf-8"))
    if record["task"] != folder.name or config.get("env") != folder.name:
        out.append(f"task is {record['task']!r}, the folder {folder.name!r}, its config.json's env "
                   f"{config.get('env')!r}")
    actor = folder / "actor.npz"
    digest = hashlib.sha256(actor.read_bytes()).hexdigest() if actor.is_file() else None
    if record["actor_sha256"] != digest:
        found = "(no actor.npz)" if digest is None else digest[:12] + "..."
        out.append(f"actor_sha256 is {record['actor_sha256'][:12]}..., actor.npz's {found}: the policy is not the "
                   "one described")
    seed = config.get("train_config", {}).get("loop", {}).get("seed")
    if record["seed"] is not None and record["seed"] != seed:
        out.append(f"seed is {record['seed']!r}, config.json's train_config.loop.seed {seed!r}")
    return out


def policy_problems(root: Path, folder: Path) -> List[str]:
    """What is wrong with the provenance of the policy in `folder` (under `root`/policies), one line each."""
    where = f"{POLICIES}/{folder.name}/{FILE}"
    try:
        record = json.loads((folder / FILE).read_text(encoding="utf-8"))
    except OSError:
        return [f"{where} does not exist"]
    except ValueError as e:
        return [f"{where} is not valid JSON: {e}"]
    out = schema_problems(record)
    if not out:
        out = _policy_file_problems(record, folder)
        out += [f"evidence {rel} does not exist" for rel in record["evidence"] if not (Path(root) / rel).exists()]
        out += [p for p in (_check_problem(root, record, c) for c in record["checks"]) if p]
    return [f"{where}: {p}" for p in out]


def problems(root: Path) -> List[str]:
    """The provenance problems of every policy under `root`/policies (a folder with a config.json), one line each."""
    folders = sorted(p.parent for p in (Path(root) / POLICIES).glob("*/config.json"))
    return [p for folder in folders for p in policy_problems(Path(root), folder)]


# ------------------------------------------------------------------------------------------------- the index
COLUMNS = ("task", "original env: success ± s.e. (episodes)", "MJX success (episodes)", "original / MJX", "seed",
           "env steps", "commit", "card", "date", "training command")
UNKNOWN = "unknown"


def _cited(record: Mapping[str, Any], name: str, text: str) -> str:
    """`text` linked to the file that the record's first check of field `name` cites (from policies/)."""
    files = [c["file"] for c in record["checks"] if c.get("field") == name]
    return f"[{text}](../{files[0]})" if files else text


def _code(text: Optional[str]) -> str:
    return UNKNOWN if text is None else "`" + text.replace("|", "\\|") + "`"


def _success(result: Mapping[str, Any], with_stderr: bool) -> str:
    if result["success"] is None:
        return UNKNOWN
    spread = f" ± {result['stderr']:.3f}" if with_stderr and result.get("stderr") is not None else ""
    episodes = UNKNOWN if result["episodes"] is None else result["episodes"]
    return f"{result['success']:.3f}{spread} ({episodes})"


def transfer_ratio(record: Mapping[str, Any]) -> Optional[float]:
    """Original-env success over MJX success; None where either is unknown or MJX's is 0."""
    o, m = record["original_env"]["success"], record["mjx"]["success"]
    return None if o is None or not m else o / m


def index_row(record: Mapping[str, Any]) -> List[str]:
    """The index's cells of one provenance record, in the order of `COLUMNS`."""
    ratio = transfer_ratio(record)
    return [
        f"[{record['task']}]({record['task']}/)",
        _cited(record, "original_env.success", _success(record["original_env"], True)),
        _cited(record, "mjx.success", _success(record["mjx"], False)),
        UNKNOWN if ratio is None else f"{ratio:.3f}",
        UNKNOWN if record["seed"] is None else str(record["seed"]),
        UNKNOWN if record["env_steps"] is None else f"{record['env_steps']:,}",
        _code(record["commit"]),
        record["card"] or UNKNOWN,
        record["date"] or UNKNOWN,
        _code(record["train_command"]),
    ]


def render_index(files: Mapping[str, Any]) -> str:
    """The index of the policies (Markdown: the table, then each policy's original-env command and notes) from the
    parsed provenance files `files` ({path: record}), in the order of their paths. Pure."""
    records = [files[path] for path in sorted(files)]
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(index_row(r)) + " |" for r in records]
    lines += ["", "The original-env checks:", ""]
    lines += [f"- {r['task']}: {_code(r['eval_command'])}" for r in records]
    lines += ["", "Notes:", ""]
    lines += [f"- {r['task']}: {r['notes']}" for r in records]
    return "\n".join(lines)


__all__ = ["FORMAT", "FIELDS", "RESULT_FIELDS", "source_files", "field", "null_fields", "schema_problems",
           "policy_problems", "problems", "COLUMNS", "transfer_ratio", "index_row", "render_index"]
