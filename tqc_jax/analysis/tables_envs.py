"""The generated tables of docs/ENV_*.md and the other reference documents (ARCHITECTURE, EXACT_AND_CLOSE, MULTIHOST,
TRAINING, CONTRIBUTING): each a spec that `tqc_jax.analysis.tables` registers (`TABLES`: dicts of a `tables.Table`'s
fields), and the tables there that hold no results (`DESCRIPTIVE`).

A table whose script kept its JSON is rendered from it by a pure function of the parsed file (`render_*` below, in
the document's own layout); one whose measurement kept no file is a record (`tqc_jax.analysis.records`, under
docs/results/records/).

`DESCRIPTIVE` maps (target file, the table's header line as written) to why the table is not a results or benchmark
table (a list of files, options or envs): `tables.hand_typed` lists every other table outside a generated block.
Imports nothing of `tqc_jax` but `tqc_jax.analysis.records`.
"""

from __future__ import annotations

import math
from typing import Any, Callable, Dict, List, Mapping, Sequence, Tuple

from tqc_jax.analysis.records import link, record_spec, table_lines

LINK_FROM = "docs"
FETCH = "docs/results/fetch"
FIDELITY_C = f"{FETCH}/fidelity_c.json"
MJX_ABLATION = f"{FETCH}/mjx_ablation_cpu.json"
RESET = f"{FETCH}/reset_cpu.json"
SUBSTEP_COST = f"{FETCH}/substep_cost_cpu.json"
HAND_SHAPE = f"{FETCH}/slide_transfer/hand_shape_c.json"
SLIDE_FAILURES = f"{FETCH}/slide_failures_cpu/failures.json"
MAZE_HORIZON = "docs/results/point_maze_horizon_medium.json"


# --- number formats ------------------------------------------------------------------------------------------------

def sci(x: float) -> str:
    """Two significant digits in exponent form without the exponent's leading zero: 2.9e-5; 0 is "0"."""
    if x == 0:
        return "0"
    mantissa, exponent = f"{x:.1e}".split("e")
    return f"{mantissa}e{int(exponent)}"


def small(x: float) -> str:
    """`sci` below 0.1, two decimals from there on (0.43): how the Fetch tables write errors in metres."""
    return sci(x) if abs(x) < 0.1 else f"{x:.2f}"


def sig3(x: float) -> str:
    """Three significant digits, trailing zeros kept (0.0104, 0.700); `sci` below 0.001 (7.0e-6)."""
    if x == 0:
        return "0"
    if abs(x) < 1e-3:
        return sci(x)
    rounded = float(f"{x:.3g}")
    return f"{rounded:.{max(0, 2 - math.floor(math.log10(abs(rounded))))}f}"


def thousands(n: float) -> str:
    """An integer with thousands separators: 9,762."""
    return f"{int(round(n)):,}"


def _table(header: Sequence[str], rows: Sequence[Sequence[Any]], indent: str = "") -> str:
    return "\n".join(indent + line for line in table_lines(header, rows))


def _cite(paths: Sequence[str], what: str = "", indent: str = "") -> str:
    """One line citing the files a table was built from, relative to docs/."""
    links = ", ".join(link(p, LINK_FROM) for p in paths)
    return f"{indent}Generated from {links}{what}."


def _from(paths: Sequence[str], render: Callable[[Mapping[str, Any]], str]) -> Tuple[Callable, Callable]:
    """(sources, render) of a table built from fixed files."""
    return (lambda root: list(paths)), render


# --- ENV_FETCH.md --------------------------------------------------------------------------------------------------

FIDELITY_C_ROWS = [("Reach", "random"), ("Reach", "scripted"), ("Push", "random"), ("Push", "scripted"),
                   ("Slide", "scripted"), ("PickAndPlace", "scripted")]


def _grip_object(run: Mapping[str, Any], with_max: bool) -> str:
    grip = sci(run["grip_final_err_median"])
    if "obj_final_err_median" not in run:
        return f"{grip} / – m"
    obj = small(run["obj_final_err_median"])
    if with_max:
        obj += f" (max {small(run['obj_final_err_max'])})"
    return f"{grip} / {obj} m"


def render_fidelity_c(files: Mapping[str, Any], rows: Sequence[Tuple[str, str]] = FIDELITY_C_ROWS) -> str:
    """`benchmarks/fetch_fidelity.py`: final errors of C MuJoCo on our edited model (100/50 and 4/8 iterations) and
    of the original with the object moved 1 mm, each against the original, and the three success rates. A random
    policy's row gives the object's maximum too (its median is 0: most random episodes never touch it)."""
    tasks = files[FIDELITY_C]["tasks"]
    out = []
    for task, policy in rows:
        runs = tasks[task][policy]
        shifted = runs.get("original+1mm")
        c_shift = "–"
        if shifted is not None and "obj_final_err_median" in shifted:
            c_shift = small(shifted["obj_final_err_median"])
            if policy == "random":
                c_shift += f" (max {small(shifted['obj_final_err_max'])})"
            c_shift += " m"
        success = " / ".join(f"{runs[k]['success']:.2f}" for k in ("original", "edited-100", "edited"))
        out.append([task, policy, _grip_object(runs["edited-100"], policy == "random"),
                    _grip_object(runs["edited"], policy == "random"), c_shift, success])
    header = ["task", "policy", "edited, 100/50 iterations: grip / object", "edited, 4/8: grip / object",
              "C +1 mm object: object", "success: original / edited-100 / edited-4/8"]
    return _table(header, out) + "\n\n" + _cite([FIDELITY_C])


JDOTV_ROWS = [("ours (with J̇v)", "ours (`mjx.step` + J̇v)"), ("plain mjx.step", "plain `mjx.step`")]


def render_jdotv(files: Mapping[str, Any]) -> str:
    """`benchmarks/fetch_mjx_ablation.py`, the J̇v term: FetchReach gripper error against the original."""
    runs = files[MJX_ABLATION]["reach_jdotv"]
    keys = ("grip_err_after_1_step_median", "grip_err_after_10_steps_median", "grip_err_final_median", "grip_err_max")
    rows = [[label] + [f"{sci(runs[key][k])} m" for k in keys] for key, label in JDOTV_ROWS]
    header = ["substep", "after 1 step", "after 10 steps", "after 50 steps", "max"]
    return _table(header, rows) + "\n\n" + _cite([MJX_ABLATION], " (`reach_jdotv`)")


ITERATION_LABELS = {"4/8": "4 / 8 (default)", "16/16": "16 / 16", "100/50": "100 / 50 (original)"}


def render_push_iterations(files: Mapping[str, Any]) -> str:
    """`benchmarks/fetch_mjx_ablation.py`, the solver iterations: FetchPush scripted final object error and success."""
    runs = files[MJX_ABLATION]["push_iterations"]
    rows = [[ITERATION_LABELS.get(key, key.replace("/", " / ")), f"{100 * r['obj_final_err_median']:.2f} cm",
             f"{100 * r['obj_final_err_max']:.1f} cm", f"{r['success_ours']:.2f} / {r['success_original']:.2f}"]
            for key, r in runs.items()]
    header = ["(solver, line search)", "median", "max", "success, ours / original"]
    return _table(header, rows) + "\n\n" + _cite([MJX_ABLATION], " (`push_iterations`)")


def render_reset(files: Mapping[str, Any]) -> str:
    """`benchmarks/bench_fetch.py --what reset`: program sizes and compile times of the full and the cheap reset."""
    out = []
    for r in files[RESET]["results"]:
        full, cheap = r["variants"]["full"], r["variants"]["cheap"]
        ops = [(full[k]["ops"], cheap[k]["ops"]) for k in ("reset", "batched_reset", "vector_step")]
        compile_s = (full["batched_reset"]["compile_s"], cheap["batched_reset"]["compile_s"])
        out.append([r["task"],
                    f"{thousands(ops[0][0])} → {thousands(ops[0][1])} (×{ops[0][0] / ops[0][1]:.1f})",
                    f"{thousands(ops[1][0])} → {thousands(ops[1][1])}",
                    f"{thousands(ops[2][0])} → {thousands(ops[2][1])} (−{thousands(ops[2][0] - ops[2][1])})",
                    f"{compile_s[0]:.1f} → {compile_s[1]:.1f} s (×{compile_s[0] / compile_s[1]:.1f})"])
    header = ["task", "`jit(env.reset)` ops, full → cheap", f"batched reset ({files[RESET]['results'][0]['num_envs']}) ops",
              "vector env step (step + auto-reset) ops", "batched reset compile, full → cheap"]
    return _table(header, out) + "\n\n" + _cite([RESET])


SUBSTEP_COST_ROWS = [
    ("Reach", "Reach"), ("Push", "Push"), ("PickAndPlace", "PickAndPlace"),
    ("Slide", "**Slide** (E4 geometry, `FootprintGate`, `ObjectIsland`)"),
    ("Slide:no_island", "Slide without `ObjectIsland`"), ("Slide:no_gate", "Slide without `FootprintGate`"),
    ("Slide:no_E4", "Slide without E4 (the puck a plain 16-gon prism mesh on the table box; not Slide's physics, "
                    "only its cost)"),
]


def render_substep_cost(files: Mapping[str, Any]) -> str:
    """`benchmarks/bench_fetch.py --what substep-cost`: one physics substep of each task, and of Slide with each of
    its extras off, against Push's (ops, median time, contacts / constraint rows). Slide's own time is in bold."""
    results = files[SUBSTEP_COST]["results"]
    out = []
    for key, label in SUBSTEP_COST_ROWS:
        r = results[key]
        if key == "Push":
            ops_ratio, time_ratio = "1", f"1 ({thousands(r['substeps_per_s'])} substeps/s)"
        else:
            ops_ratio, time_ratio = f"{r['ops_ratio_to_Push']:.2f}", f"{r['time_ratio_to_Push']:.2f}"
        if key == "Slide":
            time_ratio = f"**{time_ratio}**"
        out.append([label, thousands(r["substep_ops"]), ops_ratio, time_ratio, f"{r['ncon']} / {r['nefc']}"])
    header = ["variant", "ops", "ratio to Push: ops", "time (median of 7)", "contacts / constraint rows"]
    return _table(header, out) + "\n\n" + _cite([SUBSTEP_COST])


HAND_SHAPE_ROWS = [
    ("original", "the original (reference)"),
    ("original+1mm", "the original, puck moved 1 mm (C's own sensitivity)"),
    ("edited, hand meets a sphere", "sphere (our default)"),
    ("edited, hand meets a capsule", "plain capsule (caps 2.5 cm above the top)"),
    ("edited, hand meets a cylinder", "the cylinder itself"),
]


def render_hand_shape(files: Mapping[str, Any], indent: str = "   ") -> str:
    """`benchmarks/fetch_slide_hand_shape.py`: the policy's strikes replayed in C MuJoCo with only the hand-puck geom
    changed, against the original. The reference row is exact (0 and 1). Indented to sit in its list item."""
    rows = files[HAND_SHAPE]["rows"]
    out = []
    for key, label in HAND_SHAPE_ROWS:
        r = rows[key]
        if key == "original":
            direction, ratio, err = "0", "1", "0"
        else:
            p90 = r["direction_diff_deg_p90"]
            direction = f"{r['direction_diff_deg_median']:.2f} / {p90:.0f} deg" if p90 >= 100 else \
                f"{r['direction_diff_deg_median']:.2f} / {p90:.1f} deg"
            ratio = (f"{sig3(r['displacement_ratio_median'])} ({sig3(r['displacement_ratio_p10'])}-"
                     f"{sig3(r['displacement_ratio_p90'])})")
            err = f"{100 * r['final_puck_err_median_m']:.1f} cm"
        out.append([label, direction, ratio, err, f"{r['success_with_these_actions']:.3f}"])
    header = ["hand-puck geom (C MuJoCo, 100/50 iterations)", "direction diff, median / p90",
              "displacement ratio, median (p10-p90)", "final puck error, median", "success with these actions"]
    return _table(header, out, indent) + "\n\n" + _cite([HAND_SHAPE], indent=indent)


def render_slide_failures(files: Mapping[str, Any]) -> str:
    """`scripts/evaluate.py --failures` on FetchSlide: success, failures and failures in one env only, per env."""
    d = files[SLIDE_FAILURES]
    orig, mjx = set(d["failed_in_original"]), set(d["failed_in_mjx"])
    rows = [["success", f"{d['original_success']:.3f}",
             f"{d['mjx_success']:.3f} (original / MJX {d['original_success'] / d['mjx_success']:.3f})"],
            ["failed", len(orig), len(mjx)],
            ["failed in this env only", len(orig - mjx), len(mjx - orig)]]
    header = [f"{d['episodes']} start states (seed {d['seed']})", "original", "MJX"]
    return _table(header, rows) + "\n\n" + _cite([SLIDE_FAILURES])


# --- ENV_POINTMAZE.md ----------------------------------------------------------------------------------------------

def render_maze_path_length(files: Mapping[str, Any]) -> str:
    """`benchmarks/maze_horizon.py`: episodes, success and median first-success step per shortest path in cells."""
    by = files[MAZE_HORIZON]["by_path_length"]
    header = ["path (cells)"] + [str(b["path_cells"]) for b in by]
    rows = [["episodes"] + [b["episodes"] for b in by],
            ["success"] + [f"{b['success']:.2f}" for b in by],
            ["median first-success step"] + [f"{b['median_first_success_step']:.0f}" for b in by]]
    return _table(header, rows) + "\n\n" + _cite([MAZE_HORIZON], " (`by_path_length`)")


HORIZON_GAMMAS = [("0.95", "γ^k at the p90, γ = 0.95"), ("0.98", "0.98 (preset)"), ("0.99", "0.99"),
                  ("0.995", "0.995")]


def render_maze_horizon(files: Mapping[str, Any], bold: Tuple[str, str] = ("Large", "0.98")) -> str:
    """`benchmarks/maze_horizon.py`: each map's path lengths and env steps to the goal over its reset distribution,
    and γ^k at the 90th percentile for each discount; the Large maze at the preset's γ in bold."""
    out = []
    for h in files[MAZE_HORIZON]["horizon"]:
        gammas = [sig3(h[f"gamma_{g}_p90"]) for g, _ in HORIZON_GAMMAS]
        gammas = [f"**{v}**" if (h["maze"], g) == bold else v for v, (g, _) in zip(gammas, HORIZON_GAMMAS)]
        out.append([h["maze"], h["episode_length"],
                    f"{h['median_path_cells']:.0f} / {h['p90_path_cells']:.0f} / {h['max_path_cells']:.0f}",
                    f"{h['median_steps']:.0f} / {h['p90_steps']:.0f}"] + gammas)
    header = ["maze", "episode steps", "path cells: median / p90 / max",
              "env steps to the goal: median / p90"] + [label for _, label in HORIZON_GAMMAS]
    return _table(header, out) + "\n\n" + _cite([MAZE_HORIZON], " (`horizon`)")


# --- the specs -----------------------------------------------------------------------------------------------------

def _gen(name: str, target: str, paths: Sequence[str], render: Callable[[Mapping[str, Any]], str]) -> Dict[str, Any]:
    sources, render = _from(paths, render)
    return dict(name=name, target=target, sources=sources, render=render)


def _records(target: str, names: Sequence[str]) -> List[Dict[str, Any]]:
    return [record_spec(name, target) for name in names]


TABLES: List[Dict[str, Any]] = [
    *_records("docs/ENV_FETCH.md", ("fetch_reset_agreement", "fetch_reset_tolerances", "fetch_contact_episodes",
                                    "fetch_contact_tolerances")),
    _gen("fetch_fidelity_c", "docs/ENV_FETCH.md", [FIDELITY_C], render_fidelity_c),
    _gen("fetch_jdotv", "docs/ENV_FETCH.md", [MJX_ABLATION], render_jdotv),
    _gen("fetch_push_iterations", "docs/ENV_FETCH.md", [MJX_ABLATION], render_push_iterations),
    _gen("fetch_reset_cost", "docs/ENV_FETCH.md", [RESET], render_reset),
    *_records("docs/ENV_FETCH.md", ("fetch_substeps",)),
    _gen("fetch_substep_cost", "docs/ENV_FETCH.md", [SUBSTEP_COST], render_substep_cost),
    _gen("fetch_slide_hand_shape", "docs/ENV_FETCH.md", [HAND_SHAPE], render_hand_shape),
    *_records("docs/ENV_FETCH.md", ("fetch_slide_transfer_200",)),
    _gen("fetch_slide_failures", "docs/ENV_FETCH.md", [SLIDE_FAILURES], render_slide_failures),
    *_records("docs/ENV_POINTMAZE.md", ("pointmaze_wall_push", "pointmaze_trajectory_agreement",
                                        "pointmaze_random_policy", "pointmaze_cpu_throughput", "pointmaze_tolerances")),
    _gen("pointmaze_path_length", "docs/ENV_POINTMAZE.md", [MAZE_HORIZON], render_maze_path_length),
    _gen("pointmaze_horizon", "docs/ENV_POINTMAZE.md", [MAZE_HORIZON], render_maze_horizon),
    *_records("docs/ENV_PLAYGROUND.md", ("playground_install_cost",)),
]

DESCRIPTIVE: Dict[Tuple[str, str], str] = {
    ('docs/ARCHITECTURE.md',
     '| floor | package | what it holds |'):
        'the package floors and what each holds',
    ('docs/ARCHITECTURE.md',
     '| piece | where |'):
        'where each piece of the code lives',
    ('docs/ENV_FETCH.md',
     '| # | edit | why |'):
        'the model edits and why',
    ('docs/ENV_FETCH.md',
     '| # | fix (`envs/fetch/physics.py`) | why |'):
        'the simulator fixes and why',
    ('docs/ENV_LOCOMOTION.md',
     '| `physics` | hopper | walker2d | halfcheetah |'):
        'the solver options each --physics value sets',
    ('docs/ENV_PLAYGROUND.md',
     '| | Playground 0.2.0 default | here | why |'):
        "the settings that differ from Playground's defaults and why",
    ('docs/ENV_POINTMAZE.md',
     '| | |'):
        "the env's interface",
    ('docs/ENV_POINTMAZE.md',
     '| override | default | meaning |'):
        "the env's overrides and their defaults",
    ('docs/ENV_POINTMAZE.md',
     '| file | what it holds |'):
        'the files the failure pictures write',
    ('docs/EXACT_AND_CLOSE.md',
     '| Test (file :: test) | Exact assertions on | Why |'):
        'which test asserts what exactly, and why',
    ('docs/EXACT_AND_CLOSE.md',
     '| Test | Two programs | Tolerance |'):
        "which test compares which two programs to which tolerance (the tests' constants, with the values their comments note)",
    ('docs/MULTIHOST.md',
     '| what | when | the line |'):
        'the bad-input errors: when each comes and its line',
}
