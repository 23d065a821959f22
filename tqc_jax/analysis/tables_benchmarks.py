"""The generated tables of docs/BENCHMARKS.md: each a spec that `tqc_jax.analysis.tables` registers
(`TABLES`: dicts of a `tables.Table`'s fields), and the tables there that hold no results (`DESCRIPTIVE`).

A table is built from its benchmark script's own output under docs/results/: its Markdown as it is
(`headline.included`), or its JSON through a renderer of `tqc_jax.analysis.bench_render`; a measurement whose
script kept no results file is a record under docs/results/records/ (`records.record_table`).

`DESCRIPTIVE` maps (target file, the table's header line as written) to why the table is not a results or benchmark
table (a list of files, options or envs): `tables.hand_typed` lists every other table outside a generated block.
Imports nothing of `tqc_jax` but `tqc_jax.analysis.records`, `tqc_jax.analysis.headline` and
`tqc_jax.analysis.bench_render`.
"""

from __future__ import annotations

from typing import Any, Dict, List, Tuple

from tqc_jax.analysis import bench_render as br
from tqc_jax.analysis.headline import included
from tqc_jax.analysis.records import record_spec

TARGET = "docs/BENCHMARKS.md"
DOCS = "docs"
CPU, GPU = "docs/results/cpu", "docs/results/gpu"


def _included(name: str, path: str) -> Dict[str, Any]:
    sources, render = included(path, DOCS)
    return {"name": name, "target": TARGET, "sources": sources, "render": render}


def _rendered(name: str, sources: List[str], render) -> Dict[str, Any]:
    return {"name": name, "target": TARGET, **br.sized(sources, render)}


_CORE_H100, _CORE_CPU = f"{GPU}/core_h100.json", "docs/results/core_cpu.json"
_FETCH_H200 = f"{GPU}/2026-12-15_h200/bench_fetch_push_h200.json"
_FETCH_CPU = ["docs/results/fetch/bench_fetch_cpu_reach.json", "docs/results/fetch/bench_fetch_cpu_objects.json"]
_CACHE = [(f"{GPU}/compile_cache_h200/FetchReach_k3_{c}.json", f"{GPU}/compile_cache_h200/FetchReach_k3_{c}.log")
          for c in ("cold", "warm")]
_MASK = f"{CPU}/truncation_mask_2026-12-22.json"
_COMPILE_G = f"{CPU}/compile_g_PointMaze_UMaze_2026-12-22.json"
_MAZE_H100 = f"{GPU}/point_maze_h100.json"

TABLES: List[Dict[str, Any]] = [
    _included("bench_startup_cpu", f"{CPU}/startup_FetchPush_2026-12-25.md"),
    _included("bench_startup_gpu", f"{GPU}/2026-12-25_h200/startup_FetchPush.md"),
    record_spec("bench_startup_profile_b8fc436", TARGET),
    _rendered("bench_compile_g", [_COMPILE_G], br.compile_g(_COMPILE_G, DOCS)),
    _included("bench_profile_cpu", f"{CPU}/profile_FetchPush_cpu.md"),
    _included("bench_update_options", f"{CPU}/update_cpu.md"),
    _rendered("bench_compile_cache", [p for run in _CACHE for p in run], br.compile_cache(_CACHE, DOCS)),
    _included("bench_program_size", f"{CPU}/program_size_fetchpush.md"),
    _rendered("bench_truncation_mask", [_MASK], br.truncation_mask(_MASK, DOCS)),
    record_spec("bench_grid_rates", TARGET),
    _rendered("bench_core_h100_updates", [_CORE_H100],
              br.core_updates(_CORE_H100, DOCS, "compile (a cache load, phase 2)")),
    _rendered("bench_core_h100_loop", [_CORE_H100], br.core_loop(_CORE_H100, DOCS, "loop compile (a cache load)")),
    _rendered("bench_point_maze_h100", [_MAZE_H100], br.point_maze(_MAZE_H100, DOCS)),
    _rendered("bench_fetch_h200", [_FETCH_H200], br.fetch_env([_FETCH_H200], DOCS, 1)),
    _rendered("bench_core_cpu_updates", [_CORE_CPU], br.core_updates(_CORE_CPU, DOCS, "compile")),
    _rendered("bench_core_cpu_loop", [_CORE_CPU], br.core_loop(_CORE_CPU, DOCS, "loop compile")),
    _rendered("bench_fetch_cpu", _FETCH_CPU, br.fetch_env(_FETCH_CPU, DOCS, 0)),
    record_spec("bench_tools_fetchreach", TARGET),
    record_spec("bench_allreduce_volume", TARGET),
    record_spec("bench_allreduce_ceiling", TARGET),
]

DESCRIPTIVE: Dict[Tuple[str, str], str] = {
    (TARGET, "| script | measures |"): "the benchmark scripts and what each measures: a list of files, no results",
}
