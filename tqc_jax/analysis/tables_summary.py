"""docs/RESULTS.md's Summary table (`results_summary`), built row by row from the runs' own files; only the rows
that no kept file holds (the group headings, the rows not measured yet, a run whose output was not kept) come from
the record `docs/results/records/results_summary.json`, in their places (`RECORDED` in `ROWS`).

A `Row` names the files it reads, a function of them to named values (every number of the row) and one
`str.format` template per column: the words are the template's, the numbers the files'. The value functions, and
the file and field behind each value:

* `run_folder(folder, gym, reach)`, a single run's folder (`docs/results/<Env>_<machine>/`): `summary.json`
  (`summary.env`, `summary.wall_time_s` as `end_s`, `summary.device` as `card`); `metrics.csv` (`env_steps`,
  `wall_time` and `eval_success` of each evaluation: `first` and `to_s` at the first one at or above `reach`,
  `peak`/`peak` steps the best, `total` the last row's steps, `compile` the estimate of `compile_estimate`);
  `eval_mjx_1000.json` and the original-env evaluation `gym` (`success_rate`, `success_stderr`, `episodes`).
* `curves_run(name)`, a 2026-12-15 H200 run: `curves.json` (the run's `final`, `steps_to_threshold`,
  `wall_time_to_threshold_s`, `clock_at_end_s`, `env_steps`, its curve), the eval episodes from the one config
  kept (`FetchPush_h200_config.json`, `train.loop.num_eval_envs`: the three ran the same preset) and the
  original-env cell from the record `fetch_h200_2026-12-15_original_env.json` (not kept as a file).
* `campaign_task(call, name)`, a task of the 2026-12-17 campaign: `<call>/campaign.json` (`final`, each seed's
  `final`, `reached`, `steps_to_threshold`, `since_launch_to_threshold_s`, `env_steps`, `original_env`,
  `original_over_mjx`, `best_seed_index`, `device`) and `<call>/<name>/config.json` (`train.loop.num_eval_envs`,
  `train.loop.total_steps`: the preset's budget).
* `slide_run(folder, original)`, a single-seed FetchSlide campaign call: `FetchSlide_campaign.json` (as above,
  one seed) and the original-env evaluation from the campaign's `original_env` or, where the campaign did not
  run it, from the policy's `provenance.json` (`original_env`).

Step counts come as `X_k` and `X_m` (thousands, millions) for the templates to format; `at` maps an evaluation's
steps, written '2.05M', to its success. Imports nothing of `tqc_jax` but `tqc_jax.analysis.records`.
"""

from __future__ import annotations

import csv
import io
import json
import re
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

from tqc_jax.analysis.records import problems as record_problems
from tqc_jax.analysis.records import link, table_lines

RECORD = "docs/results/records/results_summary.json"
H200_1215 = "docs/results/gpu/2026-12-15_h200"
ORIGINAL_1215 = "docs/results/records/fetch_h200_2026-12-15_original_env.json"
CAMPAIGN = "docs/results/campaign/2026-12-17_h100"

Values = Dict[str, Any]
Reader = Tuple[Tuple[str, ...], Callable[[Mapping[str, Any]], Values]]


@dataclass(frozen=True)
class Row:
    """One row built from files: `sources` (relative to the root), `values(files)` and one template per column."""

    sources: Tuple[str, ...]
    values: Callable[[Mapping[str, Any]], Values]
    cells: Tuple[str, ...]

    def render(self, files: Mapping[str, Any]) -> List[str]:
        values = self.values(files)
        return [template.format(**values) for template in self.cells]


RECORDED = None
"""In `ROWS`: the record's next row."""


def row(reader: Reader, *cells: str) -> Row:
    return Row(reader[0], reader[1], cells)


# ------------------------------------------------------------------------------------------------- values
def steps(name: str, n: float) -> Values:
    """{'NAME_k': n / 1e3, 'NAME_m': n / 1e6}."""
    return {f"{name}_k": n / 1e3, f"{name}_m": n / 1e6}


def evaluations(steps_: Sequence[int], values: Sequence[float]) -> Dict[str, float]:
    """An evaluation's success by its steps written in millions with two decimals ('2.05M')."""
    return {f"{s / 1e6:.2f}M": v for s, v in zip(steps_, values)}


def metrics_rows(text: str) -> List[Dict[str, str]]:
    return list(csv.DictReader(io.StringIO(text)))


def compile_estimate(rows: Sequence[Mapping[str, str]]) -> float:
    """The seconds of a run's clock that were compilation, estimated from its `metrics.csv` as RESULTS.md does for
    FetchPush: the first chunk less the median later training chunk, plus the first evaluating chunk less the
    median later one; rounded to 10 s (it is an estimate)."""
    clock = [float(r["wall_time"]) for r in rows]
    took = [clock[0]] + [b - a for a, b in zip(clock, clock[1:])]
    evaluating = [bool(r["eval_success"]) for r in rows]
    train = [t for t, e in zip(took[1:], evaluating[1:]) if not e]
    evals = [t for t, e in zip(took, evaluating) if e]
    return round((took[0] - statistics.median(train)) + (evals[0] - statistics.median(evals[1:])), -1)


def evaluation(prefix: str, result: Mapping[str, Any]) -> Values:
    """An evaluation file's success, its standard error and its episodes as PREFIX, PREFIX_se, PREFIX_n."""
    return {prefix: result["success_rate"], f"{prefix}_se": result["success_stderr"], f"{prefix}_n": result["episodes"]}


def card(device: str) -> str:
    """'H100' from 'gpu x1 (NVIDIA H100 80GB HBM3)'."""
    found = re.search(r"\b[A-Z]\d{3}\b", device)
    return found.group(0) if found else device


def run_folder(folder: str, gym: str, target: float, reach: float) -> Reader:
    """A single run's folder (the module's docstring); `target` the task's success threshold (`thr`), `reach` the
    level whose first evaluation the row names."""
    paths = tuple(f"{folder}/{name}" for name in ("summary.json", "metrics.csv", "eval_mjx_1000.json", gym))

    def values(files: Mapping[str, Any]) -> Values:
        summary = files[paths[0]]["summary"]
        rows = metrics_rows(files[paths[1]])
        evals = [r for r in rows if r["eval_success"]]
        out = dict(task=summary["env"], end_s=summary["wall_time_s"], card=card(summary["device"]), thr=target,
                   reach=reach,
                   compile=compile_estimate(rows), **evaluation("mjx", files[paths[2]]),
                   **evaluation("gym", files[paths[3]]), **steps("total", int(rows[-1]["env_steps"])))
        out["ratio"] = out["gym"] / out["mjx"]
        first = next((r for r in evals if float(r["eval_success"]) >= reach), None)
        if first is not None:
            out.update(to_s=float(first["wall_time"]), **steps("first", int(first["env_steps"])))
        best = max(evals, key=lambda r: float(r["eval_success"]))
        out.update(peak=float(best["eval_success"]), **steps("peak", int(best["env_steps"])))
        return out

    return paths, values


def threshold_values(seed: Mapping[str, Any], threshold: float) -> Values:
    """What a campaign or curves seed holds of its threshold: `thr`, `first_*` and `at_thr` where it got there."""
    out: Values = dict(thr=threshold, final=seed["final"], **steps("total", seed["env_steps"]),
                       at=evaluations(seed["curve"]["steps"], seed["curve"]["values"]))
    if seed.get("reached"):
        i = seed["curve"]["steps"].index(seed["steps_to_threshold"])
        out.update(at_thr=seed["curve"]["values"][i], **steps("first", seed["steps_to_threshold"]))
    return out


def curves_run(name: str) -> Reader:
    """A 2026-12-15 H200 run (the module's docstring); `name` as curves.json names it."""
    paths = (f"{H200_1215}/curves.json", f"{H200_1215}/FetchPush_h200_config.json", ORIGINAL_1215)

    def values(files: Mapping[str, Any]) -> Values:
        result = next(r for r in files[paths[0]]["results"] if r["name"] == name)
        seed = result["seeds"][0]
        config = files[paths[1]]
        out = dict(threshold_values(seed, result["threshold"]), task=name.partition(" (")[0],
                   n=config["train"]["loop"]["num_eval_envs"], card=card(config["device"]),
                   end_s=seed["clock_at_end_s"])
        if seed["reached"]:
            out["to_s"] = seed["wall_time_to_threshold_s"]
        original = files[paths[2]]
        cells = {r[0]: r[1] for r in original["rows"]}
        if out["task"] in cells:
            held = cells[out["task"]]
            episodes = re.search(r"\((\d+) episodes\)", original["columns"][1]).group(1)
            out.update(orig_cell=f"{held} ({episodes})", ratio=float(held.strip("*")) / out["final"])
        return out

    return paths, values


def seed_list(values: Sequence[float]) -> str:
    return ", ".join(f"{v:.3f}" for v in values)


def campaign_task(call: str, name: str) -> Reader:
    """A task of the 2026-12-17 campaign (the module's docstring)."""
    paths = (f"{CAMPAIGN}/{call}/campaign.json", f"{CAMPAIGN}/{call}/{name}/config.json")

    def values(files: Mapping[str, Any]) -> Values:
        result = next(r for r in files[paths[0]]["results"] if r["name"] == name)
        seeds, loop = result["seeds"], files[paths[1]]["train"]["loop"]
        out: Values = dict(task=name, thr=result["threshold"], final=result["final"]["mean"],
                           final_sd=result["final"]["std"], per_seed=seed_list([s["final"] for s in seeds]),
                           seeds=len(seeds),
                           reached=result["reached"], n=loop["num_eval_envs"], card=card(result["device"]),
                           best_seed=seeds[result["best_seed_index"]]["seed"], ratio=result["original_over_mjx"],
                           reached_seeds=", ".join(str(s["seed"]) for s in seeds if s["reached"]),
                           **evaluation("orig", result["original_env"]), **steps("preset", loop["total_steps"]),
                           **steps("total", result["env_steps"]["mean"]))
        if result["steps_to_threshold"]:
            out.update(to_s=result["since_launch_to_threshold_s"]["mean"],
                       **steps("first", result["steps_to_threshold"]["mean"]))
        return out

    return paths, values


def slide_run(folder: str, original: Optional[str] = None) -> Reader:
    """A single-seed FetchSlide call (the module's docstring); `original`: the provenance.json that holds its
    original-env evaluation where the campaign's file does not."""
    paths = (f"{folder}/FetchSlide_campaign.json",) + ((original,) if original else ())

    def values(files: Mapping[str, Any]) -> Values:
        result = files[paths[0]]["results"][0]
        seed = result["seeds"][0]
        out = dict(threshold_values(seed, result["threshold"]), card=card(result["device"]),
                   end_s=seed["end_since_launch_s"])
        if seed["reached"]:
            out["to_s"] = seed["since_launch_to_threshold_s"]
        if original:
            held = files[original]["original_env"]
            out.update(orig=held["success"], orig_se=held["stderr"], orig_n=held["episodes"])
        else:
            out.update(evaluation("orig", result["original_env"]))
        out["ratio"] = out["orig"] / out["final"]
        return out

    return paths, values


# ---------------------------------------------------------------------------------------------------- rows
SINGLE = ("{task}", ">= {thr:.2f}")
CPU, CARD = "2-core CPU", "{card}"
H200_MJX = "**{final:.3f}** ({n}), final eval; {at_thr:.3f} at {first_m:.2f}M"
STEPS_TO = "{first_m:.2f}M to reach {thr:.2f} ({total_m:.2f}M run)"
SEEDS = ("{task}, {seeds} seeds", ">= {thr:.2f}")
MJX_SEEDS = "**{final:.3f} ± {final_sd:.3f}** ({per_seed}), {reached}/{seeds} reached"
ORIG_SEEDS = "{orig:.3f} ± {orig_se:.3f} ({orig_n}, best seed {best_seed})"
ORIG_SEEDS_BOLD = "**{orig:.3f} ± {orig_se:.3f}** ({orig_n}, best seed {best_seed})"
SLIDE = ("FetchSlide, seed 0 only", ">= {thr:.2f}")
MAZE_SEEDS = "{final:.3f} ± {final_sd:.3f} ({per_seed}) **partial**: {total_m:.0f}M of "

ROWS: Tuple[Optional[Row], ...] = (
    row(run_folder("docs/results/FetchReach_cpu", "eval_gym_1000.json", 0.99, 1.0), *SINGLE,
        "**{mjx:.3f}** ({mjx_n})", "**{gym:.3f}** ({gym_n})", "{ratio:.2f}",
        "{first_k:.0f}k to reach {reach} ({total_k:.0f}k run)", "{to_s:.0f} s to {reach}, ~{compile:.0f} s of it "
        "compilation", CPU),
    row(run_folder("docs/results/PointMaze_UMaze_h100", "eval_gym_1000.json", 0.95, 1.0), *SINGLE,
        "**{mjx:.3f}** ({mjx_n})", "**{gym:.3f}** ({gym_n})", "{ratio:.2f}",
        "{first_m:.1f}M to reach {reach} ({total_m:.0f}M run)",
        "**{to_s:.0f} s** to {reach} (~{compile:.0f} s of it compilation), {end_s:.0f} s in all", CARD),
    row(run_folder("docs/results/PointMaze_UMaze_cpu", "eval_gym_300.json", 0.95, 0.95), *SINGLE,
        "{mjx:.3f} ± {mjx_se:.3f} ({mjx_n})", "{gym:.3f} ± {gym_se:.3f} ({gym_n})", "{ratio:.2f}",
        "{first_k:.0f}k to reach {reach} ({total_k:.0f}k run)", "{to_s:.0f} s to {reach}, {end_s:.0f} s in all", CPU),
    RECORDED,  # PointMaze_UMaze, 3 seeds on the CPU: the run's output was not kept
    row(run_folder("docs/results/PointMaze_Medium_h100", "eval_gym_1000.json", 0.95, 0.95), *SINGLE,
        "{mjx:.3f} ± {mjx_se:.3f} ({mjx_n}) **target missed**", "{gym:.3f} ± {gym_se:.3f} ({gym_n})", "{ratio:.2f}",
        "{total_m:.0f}M (peak {peak:.3f} at {peak_m:.1f}M)", "{end_s:.0f} s", CARD),
    RECORDED,  # the heading of the 2026-12-15 runs
    row(curves_run("FetchPush"), "{task}, seed 0 only", ">= {thr:.2f}", H200_MJX, "{orig_cell}", "{ratio:.2f}",
        STEPS_TO, "{to_s:.0f} s to {thr:.2f} on the run's clock (compilation included, imports and env build not), "
        "{end_s:.0f} s in all", CARD),
    row(curves_run("FetchPickAndPlace (sharing the card)"), "{task}, seed 0 only, sharing the card", ">= {thr:.2f}",
        H200_MJX, "{orig_cell}", "{ratio:.2f}", STEPS_TO,
        "{to_s:.0f} s to {thr:.2f} on the run's clock, sharing the card with the Slide run; {end_s:.0f} s in all",
        CARD),
    row(curves_run("FetchSlide (sharing the card)"), "{task}, seed 0 only, sharing the card", ">= {thr:.2f}",
        "{final:.3f} ({n}) **inconclusive**: too short", "", "", "{total_m:.2f}M", "{end_s:.0f} s, sharing the card",
        CARD),
    RECORDED,  # the heading of the 2026-12-17 campaign
    row(campaign_task("call1", "FetchReach"), *SEEDS,
        "**{final:.3f} ± {final_sd:.3f}** ({n} per seed), {reached}/{seeds} reached", ORIG_SEEDS_BOLD,
        "{ratio:.2f}", "{first_k:.0f}k to reach {thr:.2f} (the first evaluation; {total_m:.2f}M run)",
        "{to_s:.0f} s to {thr:.2f} since launch, compilation included; sharing the card with Push", CARD),
    row(campaign_task("call1", "FetchPush"), *SEEDS, MJX_SEEDS, ORIG_SEEDS_BOLD, "{ratio:.3f}",
        "{first_m:.2f}M to reach {thr:.2f} (seeds {reached_seeds}; the call ended at {total_m:.2f}M)",
        "{to_s:.0f} s to {thr:.2f} since launch; sharing the card with Reach", CARD),
    row(campaign_task("call2", "FetchPickAndPlace"), *SEEDS, MJX_SEEDS, ORIG_SEEDS_BOLD, "{ratio:.3f}",
        STEPS_TO, "{to_s:.0f} s to {thr:.2f} since launch; the card alone", CARD),
    RECORDED,  # FetchSlide, 3 seeds: not measured yet
    RECORDED,  # the heading of the 2026-12-21 run
    row(slide_run("docs/results/gpu/2026-12-21_h200"), *SLIDE,
        "**{final:.3f}** (final in-training eval; {at[2.05M]:.3f} at 2.05M, {at[3.07M]:.3f} at 3.07M, "
        "{at[4.10M]:.3f} at 4.10M)", "{orig:.3f} ± {orig_se:.3f} ({orig_n})",
        "**{ratio:.2f}** (target 0.95: issue 30)",
        "{first_m:.2f}M to reach {thr:.2f}", "{to_s:.0f} s since launch, the card alone", CARD),
    RECORDED,  # the heading of the 2026-12-24 run
    row(slide_run("docs/results/gpu/2026-12-24_h200", "policies/FetchSlide/provenance.json"), *SLIDE,
        "{final:.3f} (final in-training eval, at the call's budget, still rising; {at[3.07M]:.3f} at 3.07M, "
        "{at[4.10M]:.3f} at 4.10M)", "**{orig:.3f} ± {orig_se:.3f}** ({orig_n})", "**{ratio:.3f}**",
        "{total_m:.2f}M ({thr:.2f} not reached)", "{end_s:.0f} s since launch, the card alone", CARD),
    row(campaign_task("call3", "PointMaze_Medium"), *SEEDS, MAZE_SEEDS + "the preset's {preset_m:.0f}M", ORIG_SEEDS,
        "{ratio:.3f}", "{total_m:.1f}M (stopped by the call's budget)",
        "sharing the card with Large; rest: queue item (d2)", CARD),
    row(campaign_task("call3", "PointMaze_Large"), *SEEDS, MAZE_SEEDS + "{preset_m:.0f}M", ORIG_SEEDS,
        "{ratio:.3f}", "{total_m:.1f}M (stopped by the call's budget)",
        "sharing the card with Medium; rest: queue item (d2)", CARD),
    RECORDED,  # the Playground DM Control tasks: not measured yet
)
"""The Summary's rows in order: a `Row` built from its files, or `RECORDED` (the record's next row)."""


# ------------------------------------------------------------------------------------------------ the table
def sources(root: Path, rows: Sequence[Optional[Row]] = ROWS) -> List[str]:
    """The record, then every file a row reads (each once, in the rows' order)."""
    out = [RECORD]
    for r in rows:
        out += [p for p in (r.sources if r is not RECORDED else ()) if p not in out]
    return out


def validate(root: Path, rows: Sequence[Optional[Row]] = ROWS) -> List[str]:
    """The record's problems, and a count of its rows that is not the number of `RECORDED` places."""
    try:
        record = json.loads((Path(root) / RECORD).read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        return [f"{RECORD}: {e}"]
    out = [f"{RECORD}: {p}" for p in record_problems(record, root)]
    places = sum(r is RECORDED for r in rows)
    if not out and len(record["rows"]) != places:
        out.append(f"{RECORD} holds {len(record['rows'])} rows, the table has {places} places for recorded rows")
    return out


def cited(path: str) -> str:
    """What the table's last line cites for a source: the campaign's folder for its files, a record or a policy's
    provenance as itself, any other file's folder."""
    if path.startswith(CAMPAIGN + "/"):
        return CAMPAIGN
    return path if path.startswith(("docs/results/records/", "policies/")) else str(Path(path).parent)


def links(paths: Sequence[str], link_from: str) -> str:
    """Links to what `cited` names for `paths` (each once, in order), from a file in the folder `link_from`."""
    targets = list(dict.fromkeys(cited(p) for p in paths))
    return ", ".join(link(t, link_from) for t in targets)


def render(files: Mapping[str, Any], rows: Sequence[Optional[Row]] = ROWS, link_from: str = "docs") -> str:
    """The Summary: each row from its files or the record's next row, then the line citing both."""
    record = files[RECORD]
    recorded = iter(record["rows"])
    cells = [next(recorded) if r is RECORDED else r.render(files) for r in rows]
    built = [p for r in rows if r is not RECORDED for p in r.sources]
    prov = record["provenance"]
    where = ", ".join(str(prov[k]) for k in ("machine", "date") if prov.get(k))
    return "\n".join(table_lines(record["columns"], cells)) + (
        "\n\nEach row from its run's files, every number from a field that `tqc_jax/analysis/tables_summary.py` "
        f"names: {links(built, link_from)}. The other rows from the record "
        f"{link(RECORD, link_from)} ({where}): {record['source'].strip()}")


__all__ = ["Row", "RECORDED", "ROWS", "row", "steps", "evaluations", "compile_estimate", "evaluation", "card",
           "run_folder", "curves_run", "campaign_task", "slide_run", "sources", "validate", "render"]
