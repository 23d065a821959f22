"""Golden outputs of every loop mode, to check that a restructure changes no number.

    python tests/golden.py record DIR     # metrics histories and final agent states of 8 short runs
    python tests/golden.py check DIR      # the same runs again; exit 1 naming the first leaf that differs

Runs (each for TQC and SAC, on the toy goal env with HER and the normaliser, or the original FetchReach-v4
for the host-env path): one device (`Trainer`), three vmapped seeds (`SeedTrainer`), two fake CPU devices
(`DataParallelTrainer`, in a subprocess started with --xla_force_host_platform_device_count=2) and the
host-env path (`HostTrainer`). Timing metrics (wall_time, sps) are left out; everything else must match
bit for bit (`--rtol` relaxes that for other machines).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]

TIMING = ("wall_time", "sps", "time", "run_time")


def configs():
    from tqc_jax.config import BufferConfig, HerConfig, LoopConfig, NormalizerConfig, SACConfig, TQCConfig, TrainConfig

    tqc = TQCConfig(n_quantiles=5, n_critics=2, drop_per_critic=1, actor_hidden=(16,), critic_hidden=(16,))
    sac = SACConfig(actor_hidden=(16,), critic_hidden=(16,))
    out = {}
    for algo, agent in (("tqc", tqc), ("sac", sac)):
        out[f"toy_{algo}"] = TrainConfig(
            env="toy_point_goal", algo=algo, agent=agent, her=HerConfig("future", 4),
            normalizer=NormalizerConfig(enabled=True), buffer=BufferConfig(capacity=800),
            loop=LoopConfig(num_envs=4, total_steps=400, learning_starts=40, batch_size=32, grad_updates_per_step=2,
                            steps_per_chunk=25, eval_every=200, num_eval_envs=4, seed=3))
        out[f"host_{algo}"] = TrainConfig(
            env="FetchReach-v4", algo=algo, agent=agent, her=HerConfig("future", 4),
            normalizer=NormalizerConfig(enabled=True), buffer=BufferConfig(capacity=1000),
            loop=LoopConfig(num_envs=2, total_steps=240, learning_starts=40, batch_size=32, grad_updates_per_step=2,
                            steps_per_chunk=60, eval_every=120, num_eval_envs=2, seed=5))
    return out


def _register_toys():
    from envs.registry import register

    register("toy_point_goal", "toy_envs", "PointGoalEnv")


def _clean(histories):
    return [[{k: v for k, v in m.items() if k not in TIMING} for m in h] for h in histories]


def _leaves(tree) -> dict:
    import jax
    import numpy as np

    flat = jax.tree_util.tree_flatten_with_path(jax.device_get(tree))[0]
    return {jax.tree_util.keystr(p): np.asarray(x) for p, x in flat}


def run_mode(mode: str, algo: str):
    """(histories, final agent state) of one run."""
    try:
        from tqc_jax.training.programs import SeedTrainer, Trainer
    except ImportError:  # the layout before the one-loop restructure
        from tqc_jax.seeds import SeedTrainer
        from tqc_jax.train import Trainer

    cfgs = configs()
    if mode == "single":
        carry, hist = Trainer(cfgs[f"toy_{algo}"]).train()
        return [hist], carry.agent
    if mode == "seeds":
        carry, hists = SeedTrainer(Trainer(cfgs[f"toy_{algo}"]), 3).train()
        return hists, carry.agent
    if mode == "devices":
        from tqc_jax.training.parallel import DataParallelTrainer

        carry, hist = DataParallelTrainer(cfgs[f"toy_{algo}"], devices=2).train()
        return [hist], carry.agent
    if mode == "host":
        from tqc_jax.training.host_loop import HostTrainer

        ht = HostTrainer(cfgs[f"host_{algo}"], "FetchReach-v4")
        try:
            carry, hist = ht.train()
        finally:
            ht.close()
        return [hist], carry.agent
    raise ValueError(mode)


def record_one(mode: str, algo: str, out: Path) -> None:
    import numpy as np

    hists, agent = run_mode(mode, algo)
    (out / f"{mode}_{algo}.json").write_text(json.dumps(_clean(hists), indent=1, sort_keys=True))
    np.savez(out / f"{mode}_{algo}.npz", **_leaves(agent))


def compare(mode: str, algo: str, ref: Path, rtol: float) -> list:
    import numpy as np

    hists, agent = run_mode(mode, algo)
    problems = []
    want = json.loads((ref / f"{mode}_{algo}.json").read_text())
    got = json.loads(json.dumps(_clean(hists), sort_keys=True))
    if len(want) != len(got) or any(len(a) != len(b) for a, b in zip(want, got)):
        problems.append(f"{mode}/{algo}: history lengths {[len(h) for h in got]} != {[len(h) for h in want]}")
    else:
        for r, (hw, hg) in enumerate(zip(want, got)):
            for c, (mw, mg) in enumerate(zip(hw, hg)):
                if set(mw) != set(mg):
                    problems.append(f"{mode}/{algo} run {r} chunk {c}: keys {sorted(set(mw) ^ set(mg))} differ")
                for k in set(mw) & set(mg):
                    a, b = mw[k], mg[k]
                    if not (a == b or (rtol > 0 and abs(a - b) <= rtol * max(abs(a), abs(b), 1e-12))):
                        problems.append(f"{mode}/{algo} run {r} chunk {c}: {k} = {b!r}, golden {a!r}")
    ref_leaves = dict(np.load(ref / f"{mode}_{algo}.npz"))
    got_leaves = _leaves(agent)
    if set(ref_leaves) != set(got_leaves):
        problems.append(f"{mode}/{algo}: agent leaves differ: {sorted(set(ref_leaves) ^ set(got_leaves))[:6]}")
    for k in sorted(set(ref_leaves) & set(got_leaves)):
        a, b = ref_leaves[k], got_leaves[k]
        same = a.shape == b.shape and (np.array_equal(a, b) if rtol == 0 else np.allclose(a, b, rtol=rtol, atol=rtol))
        if not same:
            problems.append(f"{mode}/{algo}: agent leaf {k} differs (max |diff| "
                            f"{np.max(np.abs(a.astype(float) - b.astype(float))) if a.shape == b.shape else 'shape'})")
    return problems


MODES = ("single", "seeds", "devices", "host")


def main(argv) -> int:
    action, target = argv[0], Path(argv[1])
    rtol = float(argv[argv.index("--rtol") + 1]) if "--rtol" in argv else 0.0
    only = argv[argv.index("--mode") + 1].split(",") if "--mode" in argv else list(MODES)
    if action in ("record", "check") and "--inner" not in argv:
        target.mkdir(parents=True, exist_ok=True)
        failed = []
        for mode in only:
            env = dict(os.environ)
            if mode == "devices":
                try:
                    from tqc_platform import configure_cpu_xla_flags
                except ImportError:  # the layout before the one-loop restructure
                    from tqc_jax._platform import configure_cpu_xla_flags

                if "XLA_FLAGS" not in env:
                    configure_cpu_xla_flags(env)
                env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
            cmd = [sys.executable, __file__, action, str(target), "--inner", "--mode", mode, "--rtol", str(rtol)]
            p = subprocess.run(cmd, env=env, capture_output=True, text=True)
            tail = (p.stdout + p.stderr).strip().splitlines()[-12:]
            print(f"{mode}: exit {p.returncode}\n  " + "\n  ".join(tail), flush=True)
            if p.returncode:
                failed.append(mode)
        print("FAILED: " + ", ".join(failed) if failed else "all modes OK")
        return 1 if failed else 0
    _register_toys()
    problems = []
    for mode in only:
        for algo in ("tqc", "sac"):
            if action == "record":
                record_one(mode, algo, target)
                print(f"recorded {mode}/{algo}")
            else:
                p = compare(mode, algo, target, rtol)
                problems += p
                print(f"{mode}/{algo}: {'OK' if not p else f'{len(p)} differences'}")
    for p in problems[:20]:
        print("  " + p)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
