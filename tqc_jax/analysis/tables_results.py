"""The generated tables of README.md, docs/RESULTS.md and docs/EXPERIMENTS.md: each a spec that
`tqc_jax.analysis.tables` registers (`TABLES`: dicts of a `tables.Table`'s fields), and the tables there that hold
no results (`DESCRIPTIVE`).

Each renderer is a pure function of its parsed files (`files[path]`): the grid runner's `results.json`
(`python -m tqc_jax.experiments.grid`), `benchmarks/paper_table.py`'s `paper_table.json`, a run's `metrics.jsonl`,
`benchmarks/gpu/campaign.py curves`' `curves.json`, a script's Markdown output (`markdown_table`), or a record
(`tqc_jax.analysis.records`) where the measurement's raw output was not kept. Means and standard deviations over
seeds are population ones, as the runs' own summaries (`tqc_jax.run.stats.mean_std`).

`DESCRIPTIVE` maps (target file, the table's header line as written) to why the table is not a results or benchmark
table (a list of files, options or envs): `tables.hand_typed` lists every other table outside a generated block.
RESULTS' Summary is built by `tqc_jax.analysis.tables_summary` (each row from its run's files). Imports nothing of
`tqc_jax` but `tqc_jax.analysis.records` and `tqc_jax.analysis.tables_summary`.
"""

from __future__ import annotations

import json
import math
import os
import statistics
from decimal import ROUND_HALF_UP, Decimal
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Sequence, Tuple

from tqc_jax.analysis import tables_summary
from tqc_jax.analysis.records import link, record_spec, record_table, table_lines, table_row

EXP = "docs/results/experiments"
IP = f"{EXP}/inverted_pendulum/results.json"
IP_ATOMS = f"{EXP}/inverted_pendulum_atoms_critics/results.json"
GPU_GRID = f"{EXP}/gpu_2026-12-22_h200"
PAPER_TABLE = f"{GPU_GRID}/paper_table.json"
ANT = f"{GPU_GRID}/ant/results.json"
ANT_D0 = f"{GPU_GRID}/ant/cells/tqc_N=25_d=0_Nc=3"
RISK = "docs/results/risk"
FETCH_H200 = "docs/results/gpu/2026-12-15_h200/curves.json"
FETCH_H200_ORIGINAL = "docs/results/records/fetch_h200_2026-12-15_original_env.json"
MINUS = "\u2212"


# ------------------------------------------------------------------------------------------------ cells
def mean_std(values: Sequence[float]) -> Tuple[float, float]:
    """(mean, population std) of `values`."""
    return statistics.fmean(values), statistics.pstdev(values)


def fixed(x: float, digits: int = 1, sep: str = ",") -> str:
    """`x` with `digits` decimals, halves rounded up (558.5 -> '559', as the tables were first written), and `sep`
    between thousands ('' for none)."""
    d = Decimal(repr(x)).quantize(Decimal(1).scaleb(-digits), rounding=ROUND_HALF_UP)
    return f"{d:,}".replace(",", sep)


def pm(mean: float, std: float, digits: int = 1, minus: str = "-", plus: str = "", sep: str = ",") -> str:
    """'mean ± std' with `digits` decimals (`fixed`); `minus` for a negative mean's sign, `plus` for a positive
    one's."""
    m = fixed(abs(mean), digits, sep)
    sign = minus if mean < 0 and float(m.replace(sep or ",", "")) > 0 else (plus if mean > 0 else "")
    return f"{sign}{m} ± {fixed(std, digits, sep)}"


def steps_k(step: int) -> str:
    """Env steps in thousands: 12000 -> '12k'."""
    return f"{step // 1000}k" if step % 1000 == 0 else f"{step / 1000:g}k"


# -------------------------------------------------------------------------- the grid runner's results.json
def _tqc_d(cell: Mapping[str, Any]) -> int:
    return cell["agent"]["drop_per_critic"]


def render_ip_returns(files: Mapping[str, Any]) -> str:
    """The first inverted_pendulum grid: per cell the final and AUC eval return (mean ± std over seeds) and, per
    seed, the first evaluation at the task's maximum 1000 (with the evaluation before it where that was >= 900)."""
    cells = files[IP]["cells"]
    lines = table_lines(["cell", "final eval return", "AUC eval return", "first eval at 1000 (per seed)"], [])
    for c in cells:
        steps, firsts = c["curve"]["steps"], []
        for values in c["curve"]["values"]:
            i = next((i for i, v in enumerate(values) if v >= 1000.0), None)
            if i is None:
                firsts.append("not reached")
                continue
            near = ""
            if i > 0 and values[i - 1] >= 900:
                near = f" ({fixed(values[i - 1], 0, '')} at {steps_k(steps[i - 1])})"
            firsts.append(steps_k(steps[i]) + near)
        lines.append(table_row([c["label"], pm(c["final"]["mean"], c["final"]["std"], sep=""),
                          pm(c["auc"]["mean"], c["auc"]["std"], sep=""),
                          ", ".join(firsts)]))
    return "\n".join(lines) + f"\n\nFrom {link(IP, 'docs')} (the grid's `final` and `auc`, and each seed's curve)."


def _cell_name(cell: Mapping[str, Any]) -> str:
    return f"tqc d={_tqc_d(cell)}" if cell["algo"] == "tqc" else f"{cell['algo']} (mean of 2)"


def render_ip_bias(files: Mapping[str, Any]) -> str:
    """The first inverted_pendulum grid: the critics' mean Q - MC return at every evaluation, mean ± std over
    seeds (SAC: the mean of its two critics)."""
    cells = files[IP]["cells"]
    steps = cells[0]["bias"]["steps"]
    lines = table_lines(["env steps"] + [_cell_name(c) for c in cells], [])
    for i, step in enumerate(steps):
        lines.append(table_row([f"{step:,}"] + [pm(*mean_std([s[i] for s in c["bias"]["bias_mean"]])) for c in cells]))
    return "\n".join(lines) + f"\n\nFrom {link(IP, 'docs')} (each seed's `bias_mean`)."


def _atoms_name(cell: Mapping[str, Any]) -> str:
    if cell["algo"] != "tqc":
        return cell["algo"]
    agent = cell["agent"]
    return f"tqc N_c={agent['n_critics']}" if agent["n_critics"] != 3 else f"tqc N={agent['n_quantiles']}"


def render_ip_atoms(files: Mapping[str, Any]) -> str:
    """The second inverted_pendulum grid (atoms N, critics N_c, TD3, DDPG): final eval return (each seed's where
    they differ), AUC (the largest in bold), the final mean Q - MC return (an overestimation, > 0, with its sign and
    in bold) and the cell's wall-clock."""
    cells = files[IP_ATOMS]["cells"]
    best = max(c["auc"]["mean"] for c in cells)
    lines = table_lines(["cell", "final eval return (per seed)", "AUC eval return", "final Q − MC", "wall-clock"], [])
    for c in cells:
        final = pm(c["final"]["mean"], c["final"]["std"], 0, sep="")
        if c["final"]["std"] > 0:
            final += " (" + ", ".join(fixed(v, 0, "") for v in c["final"]["per_seed"]) + ")"
        auc = pm(c["auc"]["mean"], c["auc"]["std"])
        bias = c["final_bias"]["mean"]
        b = pm(bias["mean"], bias["std"], plus="+")
        lines.append(table_row([_atoms_name(c), final, f"**{auc}**" if c["auc"]["mean"] == best else auc,
                          f"**{b}**" if bias["mean"] > 0 else b, f"{fixed(c['wall_time_s'], 0)} s"]))
    return "\n".join(lines) + (f"\n\nFrom {link(IP_ATOMS, 'docs')} (the grid's `final`, `auc`, `final_bias` and "
                               "`wall_time_s`).")


# ------------------------------------------------------------------------------- the GPU grid of 2026-12-22
def _ratio(x: float) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"**{fixed(x, 2)}**"


def render_paper_table(files: Mapping[str, Any]) -> str:
    """`benchmarks/paper_table.py`'s rows: TQC / SAC at equal env steps (return and AUC) and at equal wall-clock,
    each task followed by the paper's row. A task whose AUC is its one evaluation says so; a cell with no
    evaluation by the wall-clock says so."""
    cols = ["task", "env steps (both)", "TQC (N_c 3, N 25, d 2)", "SAC", "TQC / SAC", "TQC AUC", "SAC AUC",
            "TQC / SAC AUC", "wall-clock (s)", "TQC at it", "SAC at it", "TQC / SAC"]
    lines = table_lines(cols, [])
    for i, r in enumerate(files[PAPER_TABLE]):
        t, s = r["tqc_at_steps"], r["sac_at_steps"]
        ms = lambda x: pm(x["mean"], x["std"], 0)  # noqa: E731
        one_eval = t["auc"] == t["return"] and s["auc"] == s["return"]
        aucs = (["= final (one evaluation)", "", ""] if one_eval
                else [ms(t["auc"]), ms(s["auc"]), _ratio(r["ratio_auc"])])
        tqc_clock = r["tqc_at_clock"]["return"]
        lines.append(table_row([r["task"], f"{r['common_env_steps']:,}", ms(t["return"]), ms(s["return"]),
                          _ratio(r["ratio_final"])] + aucs +
                         [fixed(r["wall_clock_s"], 0), ms(tqc_clock) if tqc_clock["n"] else "no evaluation yet",
                          ms(r["sac_at_clock"]["return"]), _ratio(r["ratio_wall_clock"])]))
        paper = r["paper"]
        regime = " (1 env, 1 update per env step, Gym v3, ~1-3M steps)" if i == 0 else ""
        lines.append(table_row([f"{r['task']}, **the paper's**{regime}", "", f"{paper['tqc']:,}", f"{paper['sac']:,}",
                          fixed(paper["tqc"] / paper["sac"], 2)] + [""] * 7))
    return "\n".join(lines) + f"\n\nFrom {link(PAPER_TABLE, 'docs')} (`benchmarks/paper_table.py`)."


def ant_sources(root: Path) -> List[str]:
    """The ant grid's results.json and the per-seed metrics of its TQC d = 0 cell (stopped before the grid's
    summary took it in)."""
    seeds = sorted(Path(root).glob(f"{ANT_D0}/seed_*/metrics.jsonl"))
    return [ANT] + [p.relative_to(root).as_posix() for p in seeds]


def _evals(text: str) -> List[Dict[str, Any]]:
    """The evaluation lines of a metrics.jsonl."""
    lines = [json.loads(line) for line in text.splitlines() if line.strip()]
    return [m for m in lines if "eval_return" in m]


def render_ant_bias(files: Mapping[str, Any]) -> str:
    """Ant, 5 seeds: the return and the critics' bias (Q - MC return, mean of critics) of TQC d = 0, d = 2 and SAC
    at the evaluations every cell reached, then at the grid's last common step (where d = 0 never got)."""
    grid = {(c["algo"], c["agent"].get("drop_per_critic")): c for c in files[ANT]["cells"]}
    d2 = next(c for (algo, d), c in grid.items() if algo == "tqc" and d == 2)
    sac = next(c for (algo, _), c in grid.items() if algo == "sac")
    d0_seeds = [_evals(text) for path, text in sorted(files.items()) if path.startswith(ANT_D0)]
    columns: List[Dict[int, Tuple[str, str]]] = []
    d0 = {}
    for i, m in enumerate(d0_seeds[0]):
        step = m["env_steps"]
        ret, bias = zip(*((s[i]["eval_return"], s[i]["probe_bias_mean"]) for s in d0_seeds))
        d0[step] = (pm(*mean_std(ret), 0), pm(*mean_std(bias), minus=MINUS))
    columns.append(d0)
    for c in (d2, sac):
        col = {}
        for i, step in enumerate(c["curve"]["steps"]):
            ret = [v[i] for v in c["curve"]["values"]]
            col[step] = (pm(*mean_std(ret), 0), pm(*mean_std([b[i] for b in c["bias"]["bias_mean"]]), minus=MINUS))
        columns.append(col)
    shared = sorted(set.intersection(*(set(col) for col in columns)))
    last = max(set(columns[1]) & set(columns[2]))
    lines = table_lines(["env steps", "TQC d = 0: return", "bias", "TQC d = 2: return", "bias", "SAC: return", "bias"], [])
    for step in shared + ([last] if last not in shared else []):
        cells = [f"{step:,}"]
        for col in columns:
            cells += list(col[step]) if step in col else ["(not reached)", ""]
        lines.append(table_row(cells))
    return "\n".join(lines) + (f"\n\nFrom {link(ANT, 'docs')} (TQC d = 2 and SAC: each seed's curve and `bias_mean`) "
                               "and "
                               f"the d = 0 cell's per-seed `metrics.jsonl` ([{Path(ANT_D0).name}/]"
                               f"({os.path.relpath(ANT_D0, 'docs')}/): `eval_return`, `probe_bias_mean`).")


# ------------------------------------------------------------------------------- a script's Markdown output
def markdown_table(path: str, link_from: str, what: str) -> Tuple[Callable, Callable]:
    """(sources, render) of a table that is the first Markdown table of a script's Markdown output at `path`, as
    it is (the lines around it left out), then a line citing the file ("Generated by `what` in [name](path)")."""

    def sources(root: Path) -> List[str]:
        return [path]

    def render(files: Mapping[str, Any]) -> str:
        lines, found = [], False
        for line in files[path].splitlines():
            if line.strip().startswith("|"):
                lines.append(line.strip())
                found = True
            elif found:
                break
        return "\n".join(lines) + f"\n\nGenerated by {what} in {link(path, link_from)}."

    return sources, render


# ------------------------------------------------------------------------------ Fetch on the H200, 2026-12-15
def fetch_h200_sources(root: Path) -> List[str]:
    return [FETCH_H200, FETCH_H200_ORIGINAL]


def fetch_h200_validate(root: Path) -> List[str]:
    return record_table(FETCH_H200_ORIGINAL, "docs")[2](root)


def _run_label(name: str) -> Tuple[str, str]:
    """('FetchPush', 'FetchPush, card to itself') from a curves.json name ('X (sharing the card)' for a shared one)."""
    task, _, how = name.partition(" (")
    return task, f"{task}, {how.rstrip(')')}" if how else f"{task}, card to itself"


def render_fetch_h200(files: Mapping[str, Any], evaluations: int = 6) -> str:
    """The 2026-12-15 single-seed Fetch runs: eval success at each of the first `evaluations` evaluations (every
    512k env steps) with the run's clock, the first at or above the threshold in bold; the run's end; the
    original-env success (a record: the evaluations' output was not kept)."""
    original = {r[0]: r[1] for r in files[FETCH_H200_ORIGINAL]["rows"]}
    cols = ["run"] + [f"{0.5 * (i + 1):.1f}M" for i in range(evaluations)] + ["at the end",
                                                                            "original env (200 episodes)"]
    lines = table_lines(cols, [])
    for result in files[FETCH_H200]["results"]:
        seed = result["seeds"][0]
        curve, threshold = seed["curve"], result["threshold"]
        first = next((i for i, v in enumerate(curve["values"]) if v >= threshold), None)
        task, label = _run_label(result["name"])
        cells = [label]
        for i in range(evaluations):
            if i >= len(curve["values"]):
                cells.append("")
                continue
            value = fixed(curve["values"][i], 3)
            cells.append(f"{'**' + value + '**' if i == first else value} ({fixed(curve['clock'][i], 0)} s)")
        end = (f"{fixed(curve['values'][-1], 3)} at {fixed(curve['steps'][-1] / 1e6, 2)}M "
               f"({fixed(curve['clock'][-1], 0)} s)"
               + ("" if seed["reached"] else f": {threshold:g} not reached"))
        lines.append(table_row(cells + [end, original.get(task, "")]))
    return "\n".join(lines) + (f"\n\nFrom {link(FETCH_H200, 'docs')} (the runs' evaluations and clock, by `campaign.py "
                               f"curves`); the original-env column from the record "
                               f"{link(FETCH_H200_ORIGINAL, 'docs')} (the evaluations' output was not kept).")


def _from(name: str, target: str, paths: Sequence[str], render: Callable) -> Dict[str, Any]:
    """The spec of a table rendered by `render` from the fixed files `paths`."""
    return dict(name=name, target=target, sources=lambda root: list(paths), render=render)


def _included(name: str, target: str, path: str, what: str) -> Dict[str, Any]:
    """The spec of a table that is the first table of a script's Markdown output (`markdown_table`)."""
    sources, render = markdown_table(path, str(Path(target).parent), what)
    return dict(name=name, target=target, sources=sources, render=render)


RESULTS, EXPERIMENTS = "docs/RESULTS.md", "docs/EXPERIMENTS.md"
TABLES: List[Dict[str, Any]] = [
    dict(name="results_summary", target=RESULTS, sources=tables_summary.sources, render=tables_summary.render,
         validate=tables_summary.validate),
    dict(name="results_fetch_h200", target=RESULTS, sources=fetch_h200_sources, render=render_fetch_h200,
         validate=fetch_h200_validate),
    record_spec("results_her_rule", RESULTS, "her_rule"),
    _from("ip_returns", EXPERIMENTS, [IP], render_ip_returns),
    _from("ip_bias", EXPERIMENTS, [IP], render_ip_bias),
    _from("ip_atoms_critics", EXPERIMENTS, [IP_ATOMS], render_ip_atoms),
    _from("paper_table", EXPERIMENTS, [PAPER_TABLE], render_paper_table),
    dict(name="ant_d_bias", target=EXPERIMENTS, sources=ant_sources, render=render_ant_bias),
    _included("risk_seeds_0_2", EXPERIMENTS, f"{RISK}/results.md", "`scripts/risk_experiment.py`"),
    _included("risk_seeds_3_5", EXPERIMENTS, f"{RISK}/seeds_3_5/results.md", "`scripts/risk_experiment.py`"),
    record_spec("risk_tuning", EXPERIMENTS, "risk_tuning"),
]

DESCRIPTIVE: Dict[Tuple[str, str], str] = {
    ("README.md", "| family | names | notes |"): "the env families and where each is documented",
    ("README.md", "| `--algo` | what | options |"): "the algorithms and their options",
    ("README.md", "| you want | read |"): "a map of the documents",
    ("docs/EXPERIMENTS.md", "| `--utd` | num_envs | batch_size | grad_updates_per_step | updates per env step | "
                            "learning_starts |"): "the option's values and the loop settings each stands for "
                                                  "(`tqc_jax/experiments/utd.py`, TABLE)",
    ("docs/EXPERIMENTS.md", "| rule | |"): "RiskyPointMaze's rules",
    ("docs/EXPERIMENTS.md", "| field (`--agent.X`) | default | ACC | meaning |"): "the adaptive-d options, their "
                                                                                  "defaults and ACC's values",
    ("docs/RESULTS.md", "| task | our budget (= Playground SAC) | Playground PPO budget | Playground paper SAC | "
                        "Playground paper PPO | ours TQC (3 seeds) | ours SAC (3 seeds) |"):
        "the DM Control tasks' step budgets (Playground's configs); no cell is measured yet",
}
