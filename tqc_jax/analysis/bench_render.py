"""Renderers of docs/BENCHMARKS.md's generated tables: each a pure function of the parsed results files of one
benchmark script (`files[path]`: a JSON file's value, any other file's text) to the Markdown between a table's
markers (`tqc_jax.analysis.tables`), ending with one line that links the files it was built from.

The scripts: `benchmarks/bench_core.py` (`core_*`), `bench_fetch.py` (`fetch_env`), `bench_truncation_mask.py`
(`truncation_mask`), `dump_hlo.py` (`compile_g`), `bench_point_maze.py` (`point_maze`) and the compile-cache
runs of `benchmarks/gpu/gpu_campaign.sh` (`compile_cache`). Numbers are shown as the hand-typed tables they
replace showed them (`rate`: thousands separated at 100 and above, one decimal below).

Imports nothing of `tqc_jax`, and no JAX.
"""

from __future__ import annotations

import re
from typing import Any, Callable, Dict, List, Mapping, Sequence, Tuple

from tqc_jax.analysis.records import link, table_lines


def _table(columns: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    return "\n".join(table_lines(columns, rows))


def cite(paths: Sequence[str], link_from: str) -> str:
    """The line under a generated table: the files it was built from."""
    return "Generated from " + ", ".join(link(p, link_from) for p in paths) + "."


def rate(value: float) -> str:
    """A rate as the tables show it: 2,903 (100 and above, no decimals), 47.1 (below 100, one decimal)."""
    return f"{value:,.0f}" if abs(value) >= 99.95 else f"{value:.1f}"


def sized(sources: List[str], render: Callable[[Mapping[str, Any]], str]) -> Dict[str, Any]:
    """The `sources` and `render` fields of a `tables.Table` built from the fixed list `sources`."""
    return {"sources": lambda root: list(sources), "render": render}


# ----------------------------------------------------------------------------------- benchmarks/bench_core.py
def core_updates(path: str, link_from: str, compile_label: str) -> Callable[[Mapping[str, Any]], str]:
    """`bench_core.py`'s update table: updates/s of the default TQC update per batch, and its compile."""

    def render(files: Mapping[str, Any]) -> str:
        rows = [[str(u["batch"]), rate(u["updates_per_s"]), f"{u['compile_s']:.1f} s"] for u in files[path]["updates"]]
        return _table(["batch", "updates/s", compile_label], rows) + "\n\n" + cite([path], link_from)

    return render


def core_loop(path: str, link_from: str, compile_label: str) -> Callable[[Mapping[str, Any]], str]:
    """`bench_core.py`'s whole-loop table: per (env, num_envs) of its arguments, the loop's env steps/s, the env's
    and the update's alone, their ratio to the ideal num_envs / (t_env + t_update), the loop's compile; a pair its
    file has no result for is "not measured"."""

    def render(files: Mapping[str, Any]) -> str:
        data = files[path]
        found = {(r["env"], r["num_envs"]): r for r in data["loop"]}
        rows = []
        for env in data["args"]["envs"]:
            for n in data["args"]["num_envs"]:
                r = found.get((env, n))
                if r is None:
                    rows.append([env, str(n), "not measured (no result in the file)", "", "", "", ""])
                    continue
                rows.append([env, str(n), f"{r['loop']['env_steps_per_s']:,.0f}",
                             f"{r['env_only']['env_steps_per_s']:,.0f}", f"{r['update_only']['updates_per_s']:,.0f}",
                             f"{r['loop_over_ideal']:.2f}",
                             f"{r['loop']['compile_s']:.0f} s"])
        cols = ["env", "num_envs", "loop env steps/s", "env alone env steps/s", "update alone updates/s",
                "loop / ideal", compile_label]
        return _table(cols, rows) + "\n\n" + cite([path], link_from)

    return render


# ----------------------------------------------------------------------------------- benchmarks/bench_point_maze.py
def millions(value: float) -> str:
    """Env steps/s in millions, three significant digits: 23.3M, 301M."""
    m = value / 1e6
    digits = 0 if m >= 99.95 else 1 if m >= 9.995 else 2
    return f"{m:,.{digits}f}M"


def point_maze(path: str, link_from: str) -> Callable[[Mapping[str, Any]], str]:
    """`bench_point_maze.py`'s analytic env alone: env steps/s per map (rows) and num_envs (columns)."""

    def render(files: Mapping[str, Any]) -> str:
        data = files[path]
        sizes = data["args"]["num_envs"]
        got = {(r["maze"], r["num_envs"]): r["steps_per_s"] for r in data["results"]
               if r["kind"] == "env" and r["physics"] == "analytic"}
        mazes = [m for m in data["args"]["mazes"] if any((m, n) in got for n in sizes)]
        rows = [[m] + [millions(got[m, n]) if (m, n) in got else "not measured" for n in sizes] for m in mazes]
        return (_table(["map"] + [f"{n} envs" for n in sizes], rows) + "\n\nEnv steps/s (M: millions). "
                + cite([path], link_from))

    return render


# ----------------------------------------------------------------------------------- benchmarks/bench_fetch.py
def fetch_env(paths: Sequence[str], link_from: str, compile_digits: int) -> Callable[[Mapping[str, Any]], str]:
    """`bench_fetch.py`'s rows of every file of `paths`, in order: the env's steps/s, raw `mjx.step`'s in env-step
    equivalents, their ratio, and both compiles (`compile_digits` decimals)."""

    def render(files: Mapping[str, Any]) -> str:
        rows = []
        for p in paths:
            for r in files[p]["results"]:
                env, raw = r["env"], r["mjx_step"]
                rows.append([r["task"], str(r["num_envs"]), f"{env['steps_per_s']:,.0f}",
                             f"{raw['env_step_equivalent_per_s']:,.0f}",
                             f"{env['steps_per_s'] / raw['env_step_equivalent_per_s']:.2f}",
                             f"{env['compile_s']:.{compile_digits}f} s / {raw['compile_s']:.{compile_digits}f} s"])
        cols = ["task", "num_envs", "env steps/s", "raw mjx.step, env-step equivalent/s", "env / raw",
                "compile env / raw"]
        return _table(cols, rows) + "\n\n" + cite(paths, link_from)

    return render


# ----------------------------------------------------------------------------------- bench_truncation_mask.py
def truncation_mask(path: str, link_from: str) -> Callable[[Mapping[str, Any]], str]:
    """`bench_truncation_mask.py`: per batch, updates/s with d as a slice and as a mask, the mask's time over the
    slice's, and five masked runs vmapped (time per run over the slice's)."""

    def render(files: Mapping[str, Any]) -> str:
        by = {(r["batch"], r["variant"]): r for r in files[path]["rows"]}
        rows = []
        for batch in dict.fromkeys(r["batch"] for r in files[path]["rows"]):
            s, m, v = by[batch, "slice"], by[batch, "mask"], by[batch, "mask_vmap5"]
            rows.append([str(batch), rate(s["updates_per_s"]), rate(m["updates_per_s"]),
                         f"{m['time_vs_slice']:.2f}", f"{v['time_vs_slice']:.2f}"])
        cols = ["batch", "slice updates/s", "mask updates/s", "mask time / slice time",
                "mask x5 vmapped, time per run / slice"]
        return _table(cols, rows) + "\n\n" + cite([path], link_from)

    return render


# ----------------------------------------------------------------------------------- benchmarks/dump_hlo.py
def compile_g(path: str, link_from: str) -> Callable[[Mapping[str, Any]], str]:
    """`dump_hlo.py` at several G: StableHLO ops (whiles), optimised HLO instructions, fusions, HLO whiles, whether
    the G-update scan's while was kept (its trip count G), compile seconds."""

    def render(files: Mapping[str, Any]) -> str:
        rows = []
        for r in files[path]["rows"]:
            g = r["grad_updates_per_step"]
            kept = f"kept ({g})" if r["g_scan_while_kept"] and g in r["hlo_trip_counts"] else "not found"
            rows.append([str(g), f"{r['stablehlo_ops']:,} ({r['stablehlo_whiles']})", f"{r['hlo_instructions']:,}",
                         str(r["hlo_fusions"]), str(r["hlo_whiles"]), kept, f"{r['compile_seconds']:.1f}"])
        cols = ["G", "StableHLO ops (whiles)", "optimised HLO instructions", "fusions", "HLO whiles",
                "the G-update scan's while (trip count)", "compile s"]
        return _table(cols, rows) + "\n\n" + cite([path], link_from)

    return render


# ----------------------------------------------------------------------------------- compile cache (gpu_campaign.sh)
FIRST_CHUNK = re.compile(r"first chunk done ([0-9.]+) s after the run started")


def compile_cache(runs: Sequence[Tuple[str, str]], link_from: str) -> Callable[[Mapping[str, Any]], str]:
    """The compile-cache runs, each (summary JSON, its log): the chunk's and the evaluation's compile seconds (the
    mean over the seeds, which share one program) and the log's "first chunk done X s after the run started"."""

    def render(files: Mapping[str, Any]) -> str:
        rows = []
        for summary, log in runs:
            s = files[summary]
            first = FIRST_CHUNK.search(files[log])
            rows.append([s["call"], f"{s['compile_chunk_s']['mean']:.1f} s", f"{s['compile_evaluate_s']['mean']:.1f} s",
                         f"{float(first.group(1)):.1f} s" if first else "not in the log"])
        cols = ["run", "training chunk", "evaluation (background)", "first chunk done after the run started"]
        return _table(cols, rows) + "\n\n" + cite([p for run in runs for p in run], link_from)

    return render


__all__ = ["cite", "rate", "sized", "core_updates", "core_loop", "millions", "point_maze",
           "fetch_env", "truncation_mask", "compile_g", "FIRST_CHUNK", "compile_cache"]
