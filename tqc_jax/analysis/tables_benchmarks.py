"""The generated tables of docs/BENCHMARKS.md: each a spec that `tqc_jax.analysis.tables` registers
(`TABLES`: dicts of a `tables.Table`'s fields), and the tables there that hold no results (`DESCRIPTIVE`).

`DESCRIPTIVE` maps (target file, the table's header line as written) to why the table is not a results or benchmark
table (a list of files, options or envs): `tables.hand_typed` lists every other table outside a generated block.
Imports nothing of `tqc_jax` but `tqc_jax.analysis.records` and `tqc_jax.analysis.headline`.
"""

from __future__ import annotations

from typing import Any, Dict, List, Tuple

from tqc_jax.analysis.records import record_table  # noqa: F401  (the specs below build on it)

TABLES: List[Dict[str, Any]] = []

DESCRIPTIVE: Dict[Tuple[str, str], str] = {}
