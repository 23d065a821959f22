"""Pictures of the return distribution a TQC run learned (`scripts/evaluate.py --run RUN_DIR --plot-distribution OUT.png`).

From the run's newest checkpoint (RUN_DIR/checkpoints, restored as `tqc_jax.cli.main` resumes: `Checkpointer.restore`
with the abstract carry of `jax.eval_shape(trainer.init)`):

* **Along one evaluation episode** (deterministic policy, the run's eval env reset with `seed`): at a few steps
  t, the pooled atoms of the current critics at (s_t, a_t), sorted, against the quantile level
  (i + 1/2) / (C N): the critics' quantile function of the return. The largest d * C atoms, those the
  critic target drops (`losses.truncated_target_atoms`), are marked.
* **Calibration at the start state** s_0 of that episode: the same atoms at (s_0, a_0) against the empirical
  quantile function of `episodes` discounted Monte-Carlo returns from that same start state. Each MC episode
  starts from s_0 itself, takes a_0 (the deterministic action the atoms are drawn for), then follows the
  **stochastic policy** (a_t ~ pi, as in the critic's target); the env's own randomness is drawn afresh per
  episode: a pure `step` can only draw it from PRNG keys in its state, and every such key is redrawn wherever
  it lives (`env_key_paths`: typed key arrays, and uint32 key data in a field whose name contains "key" or
  "rng", e.g. RiskyPointMaze's gusts in `data.key`, a Playground task's `info["rng"]`); the paths redrawn are
  reported as `env_keys_redrawn` (empty: the env's steps are deterministic given the state). Two MC returns:
  G = sum_t gamma^t r_t, and the soft return the critics estimate, G_soft = G - alpha sum_{t>=1} gamma^t
  log pi(a_t | s_t) (alpha the run's temperature). An episode cut by the time limit ends its sum there, while
  the critics bootstrap through the limit; the fraction of such episodes is reported.

`distribution_data` computes the numbers (returned, and written next to the figure as JSON); `plot_distribution`
draws them; `plot_run_distribution` does both for a run directory. Bad input raises `DistributionError`
(one line).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from tqc_jax.training.evaluation import rollout
from tqc_jax.run.logger import save_png_atomic
from tqc_platform.errors import InputValueError


class DistributionError(InputValueError):
    """A run that cannot be pictured (no checkpoint, not TQC, ...). The message is one line naming it."""


# ------------------------------------------------------------------------------------------------ loading
def load_run(run_dir) -> Tuple[Any, Any, Dict[str, Any]]:
    """(program, agent state, stored config.json) of a single-device TQC run's newest checkpoint (of a K-seed
    run: its first seed)."""
    from tqc_jax.run.checkpoint import CheckpointError, Checkpointer
    from tqc_jax.config import ConfigError, from_dict

    run_dir = Path(run_dir)
    path = run_dir / "config.json"
    if not path.is_file():
        raise DistributionError(f"--run {run_dir}: no config.json there, so it is not a tqc-jax run directory")
    try:
        stored = json.loads(path.read_text())
        cfg = from_dict(stored["train"])
    except (ValueError, KeyError, TypeError, ConfigError) as e:
        raise DistributionError(f"--run {run_dir}: config.json is unreadable ({type(e).__name__}: {e})") from None
    if cfg.algo != "tqc":
        raise DistributionError(f"--run {run_dir}: a {cfg.algo} run has no quantile critics; "
                                "--plot-distribution needs a TQC run")
    if stored.get("host_env") or int(stored.get("devices", 1)) != 1:
        raise DistributionError(f"--run {run_dir}: --plot-distribution supports single-device MJX-env runs only "
                                f"(this one: host_env={stored.get('host_env')!r}, devices={stored.get('devices', 1)})")
    ckpt = Checkpointer(run_dir / "checkpoints", algo=cfg.algo)
    if ckpt.latest_step() is None:
        raise DistributionError(f"--run {run_dir}: no checkpoint under {run_dir / 'checkpoints'}; the critics are "
                                "only saved in checkpoints")
    from tqc_jax.training.programs import SeedTrainer, Trainer

    k = int(stored.get("num_seeds", 1))
    trainer = Trainer(cfg) if k == 1 else SeedTrainer(cfg, k)  # a K-seed run's checkpoint holds every seed
    try:
        try:
            carry, _ = ckpt.restore(trainer.restore_template())
        except CheckpointError as e:
            if "no replay buffer" not in str(e):
                raise
            carry, _ = ckpt.restore(trainer.init())  # saved without its buffer: needs a concrete one
    except CheckpointError as e:
        raise DistributionError(str(e)) from None
    finally:
        ckpt.close()
    return trainer, trainer.agent_state(carry, 0), stored  # with K seeds: the first seed


# ------------------------------------------------------------------------------------------------ numbers
def _episode(loop, agent_state, key):
    """One deterministic evaluation episode: per step the flat obs, the action, the atoms (C, N), the reward
    and whether the step belongs to the episode; plus the reset state."""
    from tqc_jax.core.obs import flat_obs

    env, tqc = loop.eval_env, loop.agent
    s0 = env.reset(key)

    def act(s, t, x):
        return tqc.act(agent_state, flat_obs(s.obs)[None], deterministic=True)[0], None

    def record(acc, step):
        atoms = tqc.critic_atoms(agent_state, flat_obs(step.state.obs)[None], step.action[None])[:, 0]
        return acc, {"atoms": atoms, "alive": step.alive, "reward": step.next.reward, "action": step.action}

    _, out, _ = rollout(env.step, s0, act, record, None, env.episode_length)
    return s0, out


def _path_name(entry) -> str:
    for attr in ("key", "name", "idx"):
        if hasattr(entry, attr):
            return str(getattr(entry, attr))
    return str(entry)


def _raw_key_size() -> int:
    return int(jax.random.key_data(jax.random.key(0)).shape[-1])


def env_key_paths(state) -> list:
    """The paths ("data/key", "info/rng", ...) of the PRNG keys in an env state: typed key arrays anywhere,
    and uint32 arrays of the default key size in their last axis under a name containing "key" or "rng"."""
    size = _raw_key_size()
    out = []
    for path, x in jax.tree_util.tree_flatten_with_path(state)[0]:
        name = _path_name(path[-1]).lower() if path else ""
        dtype = x.dtype if hasattr(x, "dtype") else jnp.result_type(x)
        typed = jnp.issubdtype(dtype, jax.dtypes.prng_key)
        raw = dtype == jnp.uint32 and jnp.ndim(x) >= 1 and jnp.shape(x)[-1] == size and ("key" in name or "rng" in name)
        if typed or raw:
            out.append("/".join(_path_name(p) for p in path))
    return out


def redraw_env_keys(states, key: jax.Array, batch_dims: int = 1):
    """`states` (leading `batch_dims` axes) with every key of `env_key_paths` replaced by a fresh one per
    element: fold_in(old key, random bits from `key`), so copies of one state get independent streams."""
    paths = set(env_key_paths(jax.tree_util.tree_map(lambda x: x[(0,) * batch_dims], states)))
    flat, treedef = jax.tree_util.tree_flatten_with_path(states)
    keys = jax.random.split(key, len(flat))
    leaves = []
    for (path, x), k in zip(flat, keys):
        if "/".join(_path_name(p) for p in path) in paths:
            typed = jnp.issubdtype(x.dtype, jax.dtypes.prng_key)
            lead = x.shape if typed else x.shape[:-1]
            flat_keys = x.reshape((-1,) if typed else (-1, x.shape[-1]))
            bits = jax.random.bits(k, (flat_keys.shape[0],), jnp.uint32)
            x = jax.vmap(jax.random.fold_in)(flat_keys, bits).reshape(lead + (() if typed else x.shape[-1:]))
        leaves.append(x)
    return jax.tree_util.tree_unflatten(treedef, leaves)


def mc_returns(loop, agent_state, s0, a0, key, n: int):
    """`n` episodes from the env state s0 (un-batched): first action a0, then a ~ pi; every env key redrawn
    per episode (`redraw_env_keys`). Returns G, G_soft (per episode) and whether each ended by the time limit."""
    from tqc_jax.core.obs import flat_obs

    env, tqc = loop.eval_env, loop.agent
    gamma = float(tqc.cfg.gamma)
    alpha = jnp.exp(agent_state.log_alpha)
    k_env, k_act = jax.random.split(key)
    states = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), s0)
    states = redraw_env_keys(states, k_env)
    zeros = jnp.zeros((n,), jnp.float32)

    def act(s, t, k):  # aux: log pi(a | s)
        a, log_prob = tqc.sample(agent_state, flat_obs(s.obs), k)
        return jnp.where(t == 0, jnp.broadcast_to(a0, a.shape), a), log_prob

    def record(acc, step):
        disc, g, g_soft, truncated = acc
        r, first = step.next.reward, step.t == 0
        g = g + step.alive * disc * r
        g_soft = g_soft + step.alive * disc * (r - jnp.where(first, 0.0, alpha * step.aux))
        truncated = jnp.where(step.ending, (step.next.terminated == 0).astype(jnp.float32), truncated)
        return (disc * gamma, g, g_soft, truncated), None

    init = (jnp.ones((), jnp.float32), zeros, zeros, zeros)
    (_, g, g_soft, truncated), _, alive = rollout(jax.vmap(env.step), states, act, record, init, env.episode_length,
                                                  xs=jax.random.split(k_act, env.episode_length))
    return g, g_soft, jnp.maximum(truncated, alive)


def distribution_data(loop, agent_state, episodes: int = 1000, seed: int = 0, n_steps: int = 5) -> Dict[str, Any]:
    """The numbers behind the figure (NumPy arrays and floats; see the module docstring)."""
    if not isinstance(episodes, int) or episodes <= 0:
        raise DistributionError(f"the number of Monte-Carlo episodes must be a positive integer, got {episodes!r}")
    cfg = loop.agent.cfg
    key_ep, key_mc = jax.random.split(jax.random.PRNGKey(seed))
    s0, ep = jax.jit(lambda k: _episode(loop, agent_state, k))(key_ep)
    ep = jax.device_get(ep)
    a0 = ep["action"][0]
    g, g_soft, truncated = jax.device_get(jax.jit(lambda k: mc_returns(loop, agent_state, s0, a0, k, episodes))(key_mc))
    c, n = cfg.n_critics, cfg.n_quantiles
    pooled = np.sort(np.asarray(ep["atoms"]).reshape(-1, c * n), axis=-1)  # (T, C N)
    length = int(np.sum(ep["alive"]))
    steps = sorted({int(round(x)) for x in np.linspace(0, length - 1, min(n_steps, length))})
    gamma = float(cfg.gamma)
    rewards = np.asarray(ep["reward"])[:length]
    return {
        "env": loop.cfg.env,
        "n_critics": c,
        "n_quantiles": n,
        "drop_per_critic": cfg.drop_per_critic,
        "n_truncated": cfg.drop_per_critic * c,
        "levels": (np.arange(c * n) + 0.5) / (c * n),
        "steps": steps,
        "atoms": pooled[steps],
        "episode_length": length,
        "episode_return": float(np.sum(rewards)),
        "episode_discounted_return": float(np.sum(rewards * gamma ** np.arange(length))),
        "gamma": gamma,
        "alpha": float(np.exp(jax.device_get(agent_state.log_alpha))),
        "start_atoms": pooled[0],
        "mc_returns": np.asarray(g, np.float64),
        "mc_soft_returns": np.asarray(g_soft, np.float64),
        "mc_truncated_fraction": float(np.mean(truncated)),
        "mc_episodes": episodes,
        "env_keys_redrawn": env_key_paths(s0),
        "seed": seed,
    }


def summary(data: Dict[str, Any]) -> Dict[str, float]:
    """Means of the start-state atoms (all, and without the truncated ones) and of the MC returns."""
    kept = data["start_atoms"][: len(data["start_atoms"]) - data["n_truncated"]]
    return {"atoms_mean": float(np.mean(data["start_atoms"])), "kept_atoms_mean": float(np.mean(kept)),
            "mc_mean": float(np.mean(data["mc_returns"])), "mc_soft_mean": float(np.mean(data["mc_soft_returns"])),
            "mc_truncated_fraction": data["mc_truncated_fraction"]}


# ------------------------------------------------------------------------------------------------ figure
def _label(ax, title: str, xlabel: str, ylabel: str, legend_size: int) -> None:
    ax.set_title(title, fontsize=9)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=legend_size)
    ax.grid(alpha=0.3)


def plot_distribution(data: Dict[str, Any], path, title: str = "") -> Path:
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.4), dpi=100)
    FigureCanvasAgg(fig)
    ax_ep, ax_cal = fig.subplots(1, 2)
    levels, cut = data["levels"], len(data["levels"]) - data["n_truncated"]
    cmap = matplotlib.colormaps["viridis"]
    for i, (t, atoms) in enumerate(zip(data["steps"], data["atoms"])):
        colour = cmap(i / max(1, len(data["steps"]) - 1))
        ax_ep.plot(levels[:cut], atoms[:cut], marker="o", markersize=3, linewidth=1, color=colour, label=f"step {t}")
        if cut < len(levels):
            ax_ep.plot(levels[cut - 1:], atoms[cut - 1:], linestyle=":", linewidth=1, color=colour)
            ax_ep.plot(levels[cut:], atoms[cut:], marker="x", markersize=6, linestyle="none", color=colour)
    _label(ax_ep, f"pooled atoms along one episode (return {data['episode_return']:.2f}, {data['episode_length']} "
           f"steps)\nx: the top {data['n_truncated']}, which the critic target drops",
           "quantile level (i + 1/2) / (C N)", "return (atom value)", legend_size=8)

    start = data["start_atoms"]
    ax_cal.plot(levels[:cut], start[:cut], marker="o", markersize=4, linestyle="none", color="tab:blue",
                label=f"atoms at (s0, a0), kept (mean {np.mean(start[:cut]):.2f})")
    if cut < len(levels):
        ax_cal.plot(levels[cut:], start[cut:], marker="x", markersize=7, linestyle="none", color="tab:red",
                    label=f"atoms, truncated top {data['n_truncated']} (all atoms' mean {np.mean(start):.2f})")
    for key, colour, name in (("mc_soft_returns", "k", "soft MC return"), ("mc_returns", "tab:orange", "MC return")):
        r = np.sort(data[key])
        ax_cal.step((np.arange(r.size) + 0.5) / r.size, r, where="mid", color=colour, linewidth=1.3,
                    label=f"{name}, {r.size} episodes (mean {np.mean(r):.2f})")
    trunc = data["mc_truncated_fraction"]
    _label(ax_cal, f"start state: critics vs Monte-Carlo returns from it\n(gamma {data['gamma']}, alpha "
           f"{data['alpha']:.3g}, time-limited MC episodes {trunc:.0%})", "quantile level", "discounted return",
           legend_size=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_png_atomic(fig, path)


def _jsonable(data: Dict[str, Any]) -> Dict[str, Any]:
    return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in data.items()}


def plot_run_distribution(run_dir, out, episodes: int = 1000, seed: int = 0) -> Dict[str, Any]:
    """Loads the run, computes `distribution_data`, writes the PNG `out` and its numbers as `out` with .json."""
    out = Path(out)
    if out.suffix.lower() != ".png":
        raise DistributionError(f"--plot-distribution {out}: the figure is written as PNG; give a .png path")
    program, agent_state, stored = load_run(run_dir)
    loop = program.loop
    data = distribution_data(loop, agent_state, episodes=episodes, seed=seed)
    risk = getattr(loop.agent.cfg, "risk_alpha", 1.0)
    title = f"{Path(run_dir).name}: {loop.cfg.env}, TQC N={data['n_quantiles']} C={data['n_critics']} " \
            f"d={data['drop_per_critic']}, risk_alpha={risk}"
    plot_distribution(data, out, title=title)
    record = dict(_jsonable(data), summary=summary(data), run=str(run_dir))
    out.with_suffix(".json").write_text(json.dumps(record, indent=1))
    return data


__all__ = ["DistributionError", "load_run", "distribution_data", "summary", "plot_distribution",
           "plot_run_distribution", "mc_returns", "env_key_paths", "redraw_env_keys"]
