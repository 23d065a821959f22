"""Brax's own SAC against our SAC and our TQC on the same Brax MJX env, side by side in one process.

    python benchmarks/brax_sac_compare.py --envs ant halfcheetah --budget-s 80 --out results/brax_compare.json
    python benchmarks/brax_sac_compare.py --envs inverted_pendulum --num-envs 4 --batch-size 32 --updates 1 \\
        --hidden 16 16 --budget-s 15 --eval-every 200 --eval-envs 2 --episode-length 50 --learning-starts 64  # CPU

Per env, each algorithm (`--algos`, default brax_sac sac tqc) trains for `--budget-s` seconds of wall-clock
(counted from just before it builds anything: compilation and evaluations included) with the same

* env: Brax's MJX env (`brax.envs.get_environment(name, backend="mjx")`, the one `envs.make(name)` wraps),
  the same `--episode-length`;
* num_envs, batch size, updates per vector step (G), replay capacity, learning starts, hidden sizes (actor
  and critics), learning rate (actor and critic), gamma, tau, temperature lr 3e-4 and initial alpha 1
  (Brax's fixed values), target entropy -0.5 * dim(A) (Brax's), observation normalisation on;
* evaluation every `--eval-every` env steps on `--eval-envs` deterministic episodes.

Brax SAC is `brax.training.agents.sac.train.train` (brax 0.14.2) with `num_evals` set so that it evaluates
every `--eval-every` env steps, stopped by its progress callback once the budget is spent; its critics are
Brax's default (2 x scalar Q), as are its policy head and its handling of time limits (it drops truncated
transitions from the critic loss; ours bootstrap through them). Ours run through `tqc_jax.run.training_run.train_spec`
(SAC: `--algo sac`; TQC: the env's preset atoms, N_c x N and d). Brax's prefill uses its initial policy,
ours uniform random actions. Current JAX has no `jax.device_put_replicated` (Brax's train uses it): this
script always installs `device_put_replicated` below (stacked copies, `jax.device_put` onto the devices)
before importing brax.training, on every JAX version, so the CPU smoke test runs the same path as a GPU.

Reported per env and algorithm: the evaluation curve (seconds, env steps, eval return), env steps/s over
the run (compilation included) and between the first and last evaluation after training started (steady:
the first is after compilation in both), and at equal wall-clock
(the shortest of the runs' last evaluation times, and half of it) the latest eval return; then the
ratios ours / Brax of steady env steps/s and of those returns.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import sys
import tempfile
import time
from pathlib import Path
from typing import Dict, List, Optional

import common  # sets up XLA flags before jax
import jax
import jax.numpy as jnp
import numpy as np

ALGOS = ("brax_sac", "sac", "tqc")


def device_put_replicated(x, devices):
    """What `jax.device_put_replicated(x, devices)` did: each leaf stacked len(devices) times along a new
    leading axis, one slice per device (the layout `jax.pmap` takes)."""
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    devices = list(devices)
    sharding = NamedSharding(Mesh(np.array(devices), ("replica",)), PartitionSpec("replica"))
    stacked = jax.tree_util.tree_map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)
    return jax.device_put(stacked, sharding)


def install_shim() -> str:
    had = hasattr(jax, "device_put_replicated")
    jax.device_put_replicated = device_put_replicated
    return "shim (replacing jax's own)" if had else "shim (this jax has none)"


class BudgetSpent(Exception):
    """Raised from Brax's progress callback to stop its training loop."""


def curve_point(seconds: float, step: int, value: float) -> dict:
    return {"seconds": round(seconds, 3), "env_steps": int(step), "eval_return": float(value)}


def run_brax_sac(env_name: str, args) -> dict:
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.agents.sac import train as sac_train

    import envs

    t0 = time.time()
    brax_env = envs.make(env_name, episode_length=args.episode_length).brax_env
    # Evaluate every --eval-every env steps: num_evals - 1 epochs over (num_timesteps - prefill) env steps.
    prefill = -(-args.learning_starts // args.num_envs) * args.num_envs
    epochs = max(1, math.ceil(args.max_env_steps / args.eval_every))
    num_timesteps = prefill + epochs * args.eval_every
    curve: List[dict] = []

    def progress(step, metrics):
        now = time.time() - t0
        if "eval/episode_reward" in metrics:
            curve.append(curve_point(now, step, metrics["eval/episode_reward"]))
        if now > args.budget_s:
            raise BudgetSpent

    network_factory = functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=tuple(args.hidden))
    try:
        sac_train.train(
            environment=brax_env, num_timesteps=num_timesteps, episode_length=args.episode_length,
            num_envs=args.num_envs, num_eval_envs=args.eval_envs, learning_rate=args.lr, discounting=args.gamma,
            seed=args.seed, batch_size=args.batch_size, num_evals=epochs + 1, normalize_observations=True,
            reward_scaling=1.0, tau=args.tau, min_replay_size=args.learning_starts, max_replay_size=args.capacity,
            grad_updates_per_step=args.updates, deterministic_eval=True, network_factory=network_factory,
            progress_fn=progress)
        stopped = "finished num_timesteps"
    except BudgetSpent:
        stopped = "budget"
    return {"curve": curve, "seconds": time.time() - t0, "stopped": stopped, "num_timesteps_planned": num_timesteps}


def our_config(env_name: str, algo: str, args, action_size: int):
    from tqc_jax.config import BufferConfig, agent_config_for
    from tqc_jax.config.presets import preset

    cfg = preset(env_name)
    hidden = tuple(args.hidden)
    agent = dataclasses.replace(cfg.agent, actor_hidden=hidden, critic_hidden=hidden, actor_lr=args.lr,
                                critic_lr=args.lr, alpha_lr=3e-4, init_alpha=1.0, gamma=args.gamma, tau=args.tau,
                                target_entropy=-0.5 * action_size)
    loop = dataclasses.replace(cfg.loop, num_envs=args.num_envs, batch_size=args.batch_size,
                               grad_updates_per_step=args.updates, learning_starts=args.learning_starts,
                               total_steps=args.max_env_steps, eval_every=args.eval_every,
                               num_eval_envs=args.eval_envs, seed=args.seed)
    cfg = cfg.replace(agent=agent, loop=loop, buffer=BufferConfig(capacity=args.capacity),
                      normalizer=dataclasses.replace(cfg.normalizer, enabled=True), episode_length=args.episode_length)
    if algo != "tqc":
        cfg = cfg.replace(algo=algo, agent=agent_config_for(algo, cfg.agent))
    return cfg


def run_ours(env_name: str, algo: str, args, action_size: int) -> dict:
    from tqc_jax.config import CheckpointConfig, LogConfig, to_dict
    from tqc_jax.run.spec import RunSpec
    from tqc_jax.run.training_run import train_spec

    t0 = time.time()
    cfg = our_config(env_name, algo, args, action_size)
    curve: List[dict] = []

    def hook(carry, step, ms):
        if "eval_return" in ms[0]:
            curve.append(curve_point(time.time() - t0, step, ms[0]["eval_return"]))
        return time.time() - t0 > args.budget_s

    with tempfile.TemporaryDirectory() as tmp:
        spec = RunSpec(cfg, run_dir=Path(tmp) / "run", checkpoint=CheckpointConfig(save_buffer=False),
                       log=LogConfig(tensorboard=False, progress_bar=False, export_policy=False), handle_sigint=False)
        result = train_spec(spec, hooks=[hook], say=lambda line: None)
    return {"curve": curve, "seconds": time.time() - t0, "compile_s": dict(result.program.compile_times),
            "config": to_dict(cfg)}


def latest_at(curve: List[dict], seconds: float) -> Optional[float]:
    before = [c for c in curve if c["seconds"] <= seconds]
    return before[-1]["eval_return"] if before else None


def summarize(runs: Dict[str, dict]) -> dict:
    for r in runs.values():
        c = [x for x in r["curve"] if x["env_steps"] > 0]  # Brax also evaluates at step 0, before any training
        r["env_steps_per_s"] = c[-1]["env_steps"] / c[-1]["seconds"] if c else None
        r["steady_env_steps_per_s"] = ((c[-1]["env_steps"] - c[0]["env_steps"]) / (c[-1]["seconds"] - c[0]["seconds"])
                                       if len(c) > 1 and c[-1]["seconds"] > c[0]["seconds"] else None)
    ends = [r["curve"][-1]["seconds"] for r in runs.values() if r["curve"]]
    t_equal = min(ends) if ends else None
    out = {"equal_seconds": t_equal, "at_equal": {}, "at_half": {}, "ratios_vs_brax": {}}
    if t_equal is None:
        return out
    for name, r in runs.items():
        out["at_equal"][name] = latest_at(r["curve"], t_equal)
        out["at_half"][name] = latest_at(r["curve"], t_equal / 2)
    base = runs.get("brax_sac")
    for name, r in runs.items():
        if name == "brax_sac" or base is None:
            continue
        ratio = {}
        if r["steady_env_steps_per_s"] and base["steady_env_steps_per_s"]:
            ratio["steady_env_steps_per_s"] = r["steady_env_steps_per_s"] / base["steady_env_steps_per_s"]
        for where in ("at_equal", "at_half"):
            a, b = out[where][name], out[where]["brax_sac"]
            if a is not None and b is not None and b != 0:
                ratio[f"eval_return_{where}"] = a / b
        out["ratios_vs_brax"][name] = ratio
    return out


def markdown(res: dict) -> str:
    a = res["args"]
    lines = [f"{a['num_envs']} envs, batch {a['batch_size']}, G {a['updates']}, hidden {a['hidden']}, "
             f"{a['budget_s']} s each ({res['device']}, jax {res['versions']['jax']}, brax {res['versions']['brax']}, "
             f"{res['date']})", "",
             "| env | algo | env steps/s (steady) | env steps/s (all) | evals | eval return at half | at equal wall-clock | "
             "steady sps vs Brax | return vs Brax |", "|---|---|---|---|---|---|---|---|---|"]

    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    for env, e in res["envs"].items():
        s = e["summary"]
        for algo, r in e["runs"].items():
            ratio = s["ratios_vs_brax"].get(algo, {})
            lines.append(f"| {env} | {algo} | {f(r.get('steady_env_steps_per_s'), ',.0f')} | "
                         f"{f(r.get('env_steps_per_s'), ',.0f')} | {len(r['curve'])} | {f(s['at_half'].get(algo), '.1f')} | "
                         f"{f(s['at_equal'].get(algo), '.1f')} | {f(ratio.get('steady_env_steps_per_s'), '.2f')} | "
                         f"{f(ratio.get('eval_return_at_equal'), '.2f')} |")
        if s["equal_seconds"] is not None:
            lines.append(f"| {env} | (equal wall-clock = {s['equal_seconds']:.0f} s) | | | | | | | |")
    return "\n".join(lines) + "\n"


def main(argv: Optional[List[str]] = None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["ant", "halfcheetah"])
    p.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    p.add_argument("--num-envs", type=int, default=1024)
    p.add_argument("--batch-size", type=int, default=4096)
    p.add_argument("--updates", type=int, default=8, help="G: gradient updates per vector step")
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256], help="hidden layers of actor and critics")
    p.add_argument("--capacity", type=int, default=1_000_000, help="replay transitions")
    p.add_argument("--learning-starts", type=int, default=8192, help="env steps before the first update")
    p.add_argument("--lr", type=float, default=3e-4, help="actor and critic learning rate")
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--tau", type=float, default=0.005)
    p.add_argument("--episode-length", type=int, default=1000)
    p.add_argument("--eval-every", type=int, default=500_000, help="env steps between evaluations")
    p.add_argument("--eval-envs", type=int, default=128, help="episodes per evaluation")
    p.add_argument("--budget-s", type=float, default=80.0, help="wall-clock seconds per algorithm and env")
    p.add_argument("--max-env-steps", type=int, default=100_000_000, help="a cap the budget should end first")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="JSON results (the markdown table goes next to it, .md)")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    for name in ("num_envs", "batch_size", "updates", "capacity", "episode_length", "eval_every", "eval_envs",
                 "max_env_steps"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be positive, got {getattr(args, name)}")
    if args.learning_starts < 0 or not args.budget_s > 0 or any(h < 1 for h in args.hidden):
        p.error("--learning-starts must be >= 0, --budget-s > 0 and --hidden widths positive")
    if args.capacity < args.batch_size * args.updates:
        p.error(f"--capacity {args.capacity} is smaller than one sampling call of Brax SAC "
                f"(batch x updates = {args.batch_size * args.updates})")
    shim = install_shim()  # before brax.training is imported
    import envs

    res = dict(common.header(), command=common.command_line(), args=vars(args), device_put_replicated=shim, envs={})
    for env_name in args.envs:
        action_size = int(envs.make(env_name).action_size)
        runs = {}
        for algo in args.algos:
            print(f"=== {env_name}: {algo} for {args.budget_s:.0f} s", flush=True)
            try:
                runs[algo] = (run_brax_sac(env_name, args) if algo == "brax_sac"
                              else run_ours(env_name, algo, args, action_size))
            except Exception as e:  # noqa: BLE001 - record it and go on with the other algorithms
                err = f"{type(e).__name__}: {e}"
                print(f"{algo}: failed: {err.splitlines()[0][:300]}", flush=True)
                runs[algo] = {"curve": [], "error": err[:2000]}
            c = runs[algo]["curve"]
            print(f"{algo}: {len(c)} evaluations" + (f", last at {c[-1]['seconds']:.0f} s: {c[-1]['env_steps']:,} env "
                                                   f"steps, eval return {c[-1]['eval_return']:.1f}" if c else ""), flush=True)
        res["envs"][env_name] = {"runs": runs, "summary": summarize(runs)}
        common.write(args.out, res)
    return common.finish(args.out, res, markdown(res))


if __name__ == "__main__":
    main()
