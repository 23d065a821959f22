"""Why the training chunk's compile grows with G: the chunk lowered and compiled at several values of one flag
(default G, `--loop.grad-updates-per-step`), with what XLA made of it, in one process.

    python benchmarks/dump_hlo.py --env FetchPush --values 8 32 --dump /tmp/hlo --out /tmp/hlo/g.json
    python benchmarks/dump_hlo.py --env inverted_pendulum --values 8 32 -- --num-envs 16 --loop.batch-size 64
    python benchmarks/dump_hlo.py --env FetchPush --flag=--loop.steps-per-chunk --values 25 50 100
    XLA_EXTRA="--xla_gpu_autotune_level=0" python benchmarks/dump_hlo.py ...   # a compiler lever (XLA_FLAGS)

Per value, the env built once and shared (`Trainer(cfg, env=env)`), the chunk lowered from the carry's
shapes (`restore_template`: nothing is allocated) and compiled cold (no persistent cache), after one small
warm-up compile so that the first value does not pay XLA's one-time start:

* StableHLO: ops (`program_size.count_ops`, nested regions included), `stablehlo.while` loops;
* the optimised HLO (`compiled.as_text()`): instructions, computations, fusions, `while` loops with their
  known trip counts (XLA's `known_trip_count` backend config; a trip count equal to the value is the G-update
  scan), gathers and scatters with their result shapes (those whose element count grows with the value
  are listed: the (G*B)-row buffer gather, HER's relabel gathers vmapped over G);
* compile seconds;
* with `--dump DIR`: XLA's own dump of the chunk module (``--xla_dump_to``, module names matching `chunk`):
  before and after optimisation, and after every pass matching `--pass-re` (default: the unrolling passes,
  ``while-loop-unroller``, ``double-buffer-loop-unrolling``, ...), one `.tar.xz` per value; for each pass dump
  the while count and instruction count are reported, so an unrolled loop shows as a pass that removed a
  while and added instructions.

The verdict per value ("unrolled?") compares the while loops before and after optimisation and looks for one
whose trip count is the value. XLA flags: `XLA_EXTRA` (added to what this process would set: the CPU flag
of `tqc_platform` where it applies, the dump flags) picks compiler levers; an unknown flag aborts XLA, so
the GPU script checks each in a small process first (benchmarks/gpu/gpu_compile_g.sh).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]


def xla_flags(dump: str | None, pass_re: str, extra: str) -> str:
    """XLA_FLAGS for this process: the CPU flag where `tqc_platform` would set it, the dump flags, `extra`."""
    from tqc_platform import configure_cpu_xla_flags

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    base = os.environ.get("XLA_FLAGS")
    if base is None:
        configure_cpu_xla_flags(env)
        base = env.get("XLA_FLAGS", "")
    parts = [base] if base else []
    if dump:
        parts += [f"--xla_dump_to={dump}", "--xla_dump_hlo_as_text", "--xla_dump_hlo_module_re=chunk"]
        if pass_re:
            parts.append(f"--xla_dump_hlo_pass_re={pass_re}")
    if extra:
        parts.append(extra)
    return " ".join(parts)


def _own_args(argv):
    import argparse

    own, train_args = (argv[:argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (argv, [])
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="FetchPush")
    p.add_argument("--flag", default="--loop.grad-updates-per-step", help="the train.py flag to vary")
    p.add_argument("--values", nargs="+", default=["8", "32"])
    p.add_argument("--dump", default=None, help="XLA's dump of the chunk module goes here (one .tar.xz per value)")
    p.add_argument("--pass-re", default="unroll", help="--xla_dump_hlo_pass_re: passes dumped after (with --dump)")
    p.add_argument("--keep-dumps", nargs="+", default=None,
                   help="with --dump: archive the dumps of these values only (default: every value); the others' "
                        "files are analysed and removed")
    p.add_argument("--no-compile", action="store_true", help="StableHLO only")
    p.add_argument("--out", default=None, help="JSON results (and OUT with .md: the table)")
    args = p.parse_args(own)
    args.train_args = train_args
    return args


if __name__ == "__main__":
    ARGS = _own_args(sys.argv[1:])
    if ARGS.dump:
        Path(ARGS.dump).mkdir(parents=True, exist_ok=True)
    os.environ["XLA_FLAGS"] = xla_flags(ARGS.dump, ARGS.pass_re, os.environ.get("XLA_EXTRA", ""))

import json  # noqa: E402
import re  # noqa: E402
import shutil  # noqa: E402
import tarfile  # noqa: E402
import time  # noqa: E402
from typing import Dict, List, Optional  # noqa: E402

NAME = re.compile(r"^\s*(?:ROOT\s+)?%?[\w.\-]+\s*=\s*")
OPCODE = re.compile(r"\s*([\w\-]+)\(")
TRIP = re.compile(r'"known_trip_count":\{"n":"(\d+)"\}')
COMPUTATION = re.compile(r"^(?:ENTRY\s+)?%?[\w.\-]+\s.*\{\s*$")


def elements(shape: str) -> int:
    """Elements of an HLO result shape like f32[8,4096,31]{2,1,0} (a tuple: the largest member)."""
    best = 0
    for dims in re.findall(r"\[([\d,]*)\]", shape):
        n = 1
        for d in filter(None, dims.split(",")):
            n *= int(d)
        best = max(best, n)
    return best


def instruction(line: str):
    """(result shape, opcode) of an HLO instruction line, or None. A tuple shape "(s32[], /*index=5*/f32[2])"
    holds spaces and parentheses: it ends at its matching parenthesis."""
    m = NAME.match(line)
    if m is None:
        return None
    rest = line[m.end():]
    if rest.startswith("("):
        depth = 0
        for i, c in enumerate(rest):
            depth += c == "("
            depth -= c == ")"
            if depth == 0:
                break
        shape, rest = rest[:i + 1], rest[i + 1:]
    else:
        shape, _, rest = rest.partition(" ")
        rest = " " + rest
    op = OPCODE.match(rest)
    return (shape, op.group(1)) if op else None


def analyze_hlo(text: str) -> dict:
    """Counts of an optimised HLO module's text (see the module docstring)."""
    n, ops, trips, gathers, computations = 0, {}, [], [], 0
    for line in text.splitlines():
        if COMPUTATION.match(line) and "=" not in line.split("{")[0]:
            computations += 1
            continue
        parsed = instruction(line)
        if parsed is None:
            continue
        n += 1
        shape, op = parsed
        ops[op] = ops.get(op, 0) + 1
        if op == "while":
            t = TRIP.search(line)
            trips.append(int(t.group(1)) if t else None)
        elif op in ("gather", "scatter"):
            gathers.append((op, shape, elements(shape)))
    return {"instructions": n, "computations": computations, "fusions": ops.get("fusion", 0),
            "whiles": ops.get("while", 0), "trip_counts": trips, "gathers": ops.get("gather", 0),
            "scatters": ops.get("scatter", 0), "gather_shapes": gathers,
            "top_ops": dict(sorted(ops.items(), key=lambda kv: -kv[1])[:12])}


def pass_dumps(dump: Path, before: set) -> List[dict]:
    """The chunk module's files XLA wrote since `before` (a set of names), each with its counts."""
    rows = []
    for f in sorted(dump.iterdir()):
        if f.name in before or not f.name.endswith(".txt") or "chunk" not in f.name:
            continue
        text = f.read_text(errors="replace")
        a = analyze_hlo(text)
        rows.append({"file": f.name, "bytes": f.stat().st_size, "instructions": a["instructions"], "whiles": a["whiles"],
                     "trip_counts": a["trip_counts"]})
    return rows


MAX_ARCHIVE = 15 * 2 ** 20  # a device call brings back files of at most 16 MiB


def tar_dump(dump: Path, names: List[str], label: str, keep: bool) -> Optional[str]:
    """The dumped files `names` as one .tar.xz (kept only if `keep`; the pass dumps left out where the archive
    would exceed MAX_ARCHIVE, keeping the module before and after optimisation); the files themselves removed."""
    path = None
    if keep and names:
        path = dump / f"chunk_{label}.tar.xz"
        for chosen in (names, [n for n in names if "optimizations" in n]):
            with tarfile.open(path, "w:xz") as tar:
                for name in chosen:
                    tar.add(dump / name, arcname=name)
            if path.stat().st_size <= MAX_ARCHIVE:
                break
    for name in names:
        (dump / name).unlink()
    return str(path) if path else None


def warm_up() -> None:
    """One small compile, so that XLA's one-time start is not charged to the first value."""
    import jax
    import jax.numpy as jnp

    jax.jit(lambda x: jax.lax.fori_loop(0, 3, lambda i, v: jnp.tanh(v @ v), x)).lower(jnp.ones((8, 8))).compile()


def measure(args, env, value: str) -> dict:
    import common
    import program_size
    from tqc_jax.training.programs import Trainer, flags

    cfg = common.train_config(args.env, [*args.train_args, args.flag, value])
    program = Trainer(cfg, env=env)
    template = program.restore_template()
    t = time.perf_counter()
    lowered = program.chunk_program.lower(template, *flags(True, False), program.eval_keys(0))
    lower_s = time.perf_counter() - t
    shlo = program_size.count_ops(lowered.as_text())
    row = {"value": value, "lower_seconds": lower_s, "stablehlo_ops": shlo["ops"], "stablehlo_whiles": shlo["while"],
           "stablehlo_cases": shlo["case"], "batch_size": cfg.loop.batch_size,
           "grad_updates_per_step": cfg.loop.grad_updates_per_step, "steps_per_chunk": cfg.loop.steps_per_chunk}
    if args.no_compile:
        return row
    dump = Path(args.dump) if args.dump else None
    before = set(os.listdir(dump)) if dump else set()
    t = time.perf_counter()
    compiled = lowered.compile()
    row["compile_seconds"] = time.perf_counter() - t
    hlo = analyze_hlo(compiled.as_text())
    g = cfg.loop.grad_updates_per_step
    row.update({f"hlo_{k}": v for k, v in hlo.items() if k != "gather_shapes"})
    row["gather_shapes"] = [f"{op} {shape}" for op, shape, n in hlo["gather_shapes"] if n >= g * cfg.loop.batch_size]
    row["g_scan_while_kept"] = g in [t for t in hlo["trip_counts"] if t is not None]
    row["whiles_removed"] = shlo["while"] - hlo["whiles"]
    if dump:
        row["pass_dumps"] = pass_dumps(dump, before)
        keep = args.keep_dumps is None or value in args.keep_dumps
        row["dump_archive"] = tar_dump(dump, [r["file"] for r in row["pass_dumps"]],
                                       f"{args.flag.strip('-').replace('.', '_')}_{value}", keep)
    return row


def markdown(res: dict) -> str:
    rows = res["rows"]
    lines = [f"Chunk compile vs {res['flag']} on {res['env']} ({res['device']}, jax {res['versions'].get('jax')}, "
             f"{res['date']}; XLA_EXTRA={res['xla_extra'] or '-'})", "",
             "| value | StableHLO ops | StableHLO whiles | HLO instructions | fusions | HLO whiles (trip counts) | "
             "G-scan while kept | gathers / scatters | compile s |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        trips = ", ".join("?" if t is None else str(t) for t in r.get("hlo_trip_counts", []))
        lines.append(f"| {r['value']} | {r['stablehlo_ops']:,} | {r['stablehlo_whiles']} | {r.get('hlo_instructions', 0):,} | "
                     f"{r.get('hlo_fusions', '-')} | {r.get('hlo_whiles', '-')} ({trips}) | {r.get('g_scan_while_kept', '-')} | "
                     f"{r.get('hlo_gathers', '-')} / {r.get('hlo_scatters', '-')} | {r.get('compile_seconds', float('nan')):.1f} |")
    for r in rows:
        if r.get("gather_shapes"):
            lines.append(f"\n{res['flag']} {r['value']}: gathers/scatters with >= G*B elements: " + "; ".join(r["gather_shapes"][:8]))
        for p in r.get("pass_dumps", []):
            if "after_optimizations" in p["file"] or "before_optimizations" in p["file"] or "unroll" in p["file"]:
                lines.append(f"- {p['file']}: {p['instructions']:,} instructions, {p['whiles']} whiles {p['trip_counts']}")
    return "\n".join(lines) + "\n"


def write(out: Optional[str], res: dict) -> None:
    res["markdown"] = markdown(res)
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(json.dumps(res, indent=2, default=str) + "\n")
        Path(out).with_suffix(".md").write_text(res["markdown"])


def main(args) -> dict:
    import common
    import envs
    import jax

    warm_up()
    env = envs.make(args.env)
    res = {"benchmark": "dump_hlo", "env": args.env, "flag": args.flag, "train_args": args.train_args,
           "xla_flags": os.environ.get("XLA_FLAGS", ""), "xla_extra": os.environ.get("XLA_EXTRA", ""),
           "backend": jax.default_backend(), "rows": [], **common.header()}
    for value in args.values:
        row = measure(args, env, value)
        res["rows"].append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "pass_dumps"}), flush=True)
        write(args.out, res)  # after every value: a call cut short keeps the values done
    print(res["markdown"], flush=True)
    if args.dump:
        for f in Path(args.dump).iterdir():  # the other modules' files (warm-up, init), if any were written
            if f.is_file() and not f.name.endswith(".tar.xz"):
                f.unlink()
            elif f.is_dir():
                shutil.rmtree(f, ignore_errors=True)
    return res


if __name__ == "__main__":
    main(ARGS)
