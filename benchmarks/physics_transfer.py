"""Do policies trained with cheaper MJX physics keep their return under the current (default) options?

    python benchmarks/physics_transfer.py RUN_DIR [RUN_DIR ...] --episodes 100 --out transfer.json

RUN_DIR is a run of `scripts/train.py` (one seed: RUN_DIR/policy; `--num-seeds K`: RUN_DIR/seed_<s>/policy for
each seed) or an exported policy folder. Each seed's deterministic policy is evaluated in our MJX env for
`--episodes` episodes under the physics it was trained with and under each `--physics` value (default: `default`, the
current options), every seed and physics from the same keys (`--seed`), so they all see the same start states: the
episodes `scripts/evaluate.py --policy P --physics PH --episodes N --batch B --seed S` runs for one policy, here all
seeds at once (one program per physics, vmapped over the seeds). Per run it reports every seed's mean return
under each physics and the transfer ratio = mean over seeds of the return under `default` / the same under the
training physics; issue 34's criterion for making an option the default is a ratio >= 0.95 (3 seeds x 100
episodes). `--out` writes JSON and a markdown table beside it (.md).
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

import common  # noqa: F401  (sets up XLA flags before jax)

from envs.locomotion import PHYSICS
from tqc_jax.run.policy import load_policy

THRESHOLD = 0.95


def policy_dirs(path: Path) -> list:
    """The exported policies of a run dir (RUN_DIR/policy, or RUN_DIR/seed_<s>/policy in seed order), or `path`
    itself when it is an export."""
    path = Path(path)
    if (path / "config.json").is_file() and (path / "actor.npz").is_file():
        return [path]
    if (path / "policy").is_dir():
        return [path / "policy"]
    seeds = sorted((p for p in path.glob("seed_*") if (p / "policy").is_dir()), key=lambda p: int(p.name[5:]))
    if not seeds:
        raise SystemExit(f"error: {path}: no exported policy (policy/ or seed_<s>/policy/)")
    return [p / "policy" for p in seeds]


def transfer(returns: dict, trained: str) -> dict:
    """{physics: [mean return per seed]} -> the means over seeds and the ratio of each physics' mean to the
    training physics' mean (the criterion: `default`'s ratio >= THRESHOLD)."""
    means = {ph: statistics.fmean(r) for ph, r in returns.items()}
    base = means[trained]
    ratios = {ph: (m / base if base != 0 else None) for ph, m in means.items()}
    out = {"trained_physics": trained, "mean_over_seeds": means, "ratio_to_trained": ratios}
    if trained != "default" and "default" in ratios and ratios["default"] is not None:
        out["keeps_0.95"] = ratios["default"] >= THRESHOLD
    return out


def stacked(policies: list) -> tuple:
    """(the actor weights and normaliser statistics of `policies` stacked along a leading seed axis, the settings
    they share); every policy must have the same network and normaliser settings."""
    import numpy as np

    p0 = policies[0]
    shared = (p0.activation, p0.action_size, p0.normalizer["clip"], p0.normalizer["enabled"],
              [w.shape for w, _ in p0.layers])
    for p in policies[1:]:
        if (p.activation, p.action_size, p.normalizer["clip"], p.normalizer["enabled"], [w.shape for w, _ in p.layers]) != shared:
            raise SystemExit(f"error: {p.path}: another network than {p0.path}'s; evaluate them as separate runs")
    layers = [(np.stack([p.layers[i][0] for p in policies]), np.stack([p.layers[i][1] for p in policies]))
              for i in range(len(p0.layers))]
    norm = (np.stack([p.normalizer["mean"] for p in policies]), np.stack([p.normalizer["std"] for p in policies]))
    return layers, norm


def seeds_program(env, template, episodes: int):
    """jit(vmap over seeds) of `episodes` deterministic episodes of `env` per seed: the actor of each seed is
    `tqc_jax.run.policy.jax_policy` of its own weights (as `scripts/evaluate.py` runs one policy)."""
    import jax
    from types import SimpleNamespace

    from tqc_jax.run.policy import jax_policy
    from tqc_jax.training.evaluation import rollout_episodes

    def one(layers, mean, std, key):
        norm = dict(template.normalizer, mean=mean, std=std)
        actor = jax_policy(SimpleNamespace(activation=template.activation, layers=layers, normalizer=norm,
                                           action_size=template.action_size))
        return rollout_episodes(env, actor, key, episodes)

    return jax.jit(jax.vmap(one, in_axes=(0, 0, 0, None)))


def evaluate_seeds(policies: list, env_name: str, physics: str, episodes: int, seed: int, batch: int) -> list:
    """Per policy: mean and std of the return and the mean length over `episodes` episodes under `physics`, in
    batches of at most `batch` episodes (batch i from fold_in(PRNGKey(seed), i), as `evaluate_mjx`), every seed
    from the same keys."""
    import jax
    import numpy as np

    import envs
    from tqc_jax.analysis.evaluation import check_env_spaces

    env = envs.TimeLimit(envs.make(env_name, **({} if physics == "default" else {"physics": physics})))
    check_env_spaces(policies[0], env, env_name)
    (layers, (mean, std)), size = stacked(policies), min(batch, episodes)
    run = seeds_program(env, policies[0], size)
    parts = [jax.device_get(run(layers, mean, std, jax.random.fold_in(jax.random.PRNGKey(seed), i)))
             for i in range(-(-episodes // size))]
    ret = np.concatenate([q["return"] for q in parts], axis=1)[:, :episodes]
    length = np.concatenate([q["length"] for q in parts], axis=1)[:, :episodes]
    return [{"return_mean": float(r.mean()), "return_std": float(r.std()), "length_mean": float(n.mean())}
            for r, n in zip(ret, length)]


def evaluate_run(run: Path, physics: list, episodes: int, seed: int, batch: int) -> dict:
    """Every seed of `run` under its training physics and each of `physics`, with `transfer`'s summary."""
    dirs = policy_dirs(run)
    policies = [load_policy(d) for d in dirs]
    cfgs = [p.config.get("train_config") or {} for p in policies]
    trained = {c.get("physics", "default") for c in cfgs}
    if len(trained) != 1:
        raise SystemExit(f"error: {run}: its seeds were trained with different physics ({sorted(trained)})")
    trained = trained.pop()
    env_name = policies[0].config["env"]
    results = {}
    for ph in dict.fromkeys([trained, *physics]):
        results[ph] = evaluate_seeds(policies, env_name, ph, episodes, seed, batch)
        print(f"  {run}: physics {ph}: returns " + ", ".join(f"{r['return_mean']:.1f}" for r in results[ph])
              + f" ({episodes} episodes per seed)", flush=True)
    rows = [{"policy": str(d), "seed": (c.get("loop") or {}).get("seed"), "agent_step": p.config.get("agent_step"),
             "returns": {ph: results[ph][i] for ph in results}} for i, (d, c, p) in enumerate(zip(dirs, cfgs, policies))]
    per_physics = {ph: [r["return_mean"] for r in results[ph]] for ph in results}
    return {"run": str(run), "env": env_name, "seeds": rows, **transfer(per_physics, trained)}


def markdown(runs: list, episodes: int) -> str:
    lines = [f"Transfer of the trained physics to the others: deterministic policies, {episodes} episodes per seed, "
             f"the same keys under each physics (ratio = mean return over seeds / the same under the training physics)\n",
             "| run | env | trained with | seeds | evaluated with | return per seed | mean | ratio |", "|---|---|---|---|---|---|---|---|"]
    for r in runs:
        for ph, mean in r["mean_over_seeds"].items():
            per_seed = ", ".join(f"{s['returns'][ph]['return_mean']:.1f}" for s in r["seeds"])
            ratio = r["ratio_to_trained"][ph]
            lines.append(f"| {Path(r['run']).name} | {r['env']} | {r['trained_physics']} | {len(r['seeds'])} | {ph} | "
                         f"{per_seed} | {mean:.1f} | {'n/a' if ratio is None else f'{ratio:.3f}'} |")
    verdicts = [f"{Path(r['run']).name}: {'keeps' if r['keeps_0.95'] else 'does not keep'} >= {THRESHOLD} of its return "
                f"under default physics" for r in runs if "keeps_0.95" in r]
    return "\n".join(lines + [""] + verdicts) + "\n"


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--physics", nargs="+", default=["default"], choices=PHYSICS,
                   help="evaluate under these besides the training physics (default: default)")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--batch", type=int, default=100, help="episodes per parallel batch")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    if args.episodes <= 0 or args.batch <= 0:
        p.error(f"--episodes and --batch must be positive, got {args.episodes} and {args.batch}")
    runs = [evaluate_run(run, args.physics, args.episodes, args.seed, args.batch) for run in args.runs]
    res = dict(common.header(), command=common.command_line(), git_rev=common.git_rev(), args=vars(args), runs=runs,
               threshold=THRESHOLD)
    res["args"]["runs"] = [str(r) for r in args.runs]
    return common.finish(args.out, res, markdown(runs, args.episodes))


if __name__ == "__main__":
    main()
