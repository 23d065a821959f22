"""Overestimation of the critic: Q(s_t, a_t) vs the discounted return actually obtained from step t.

On deterministic evaluation rollouts (one episode per eval env, the policy's deterministic action), each
step's critic estimate is compared with the Monte-Carlo return G_t = sum_{k >= t} gamma^(k - t) r_k to the
episode's end. Two biases of this comparison, both stated in docs/EXPERIMENTS.md:

* truncation: the critic bootstraps through the time limit, G_t stops at it, so G_t misses
  gamma^(T - t) V(s_T). Steps of truncated episodes count only when T - t >= H with gamma^H <= `tail_tol`
  (so the missing tail is at most tail_tol * |V|); every step of a terminated episode counts (G_t exact).
* soft values: SAC/TQC critics estimate the soft value of the *stochastic* policy, which includes the
  entropy bonus -alpha log pi(a_k | s_k) of every future step k > t, while G_t is the plain return of the
  deterministic policy. With the usual target entropy -dim(A) that bonus is negative at convergence
  (about -alpha dim(A) gamma / (1 - gamma)), so a critic that is exact for its own target looks
  *under*-estimating against G_t. For agents with a temperature, the rollouts also draw one action
  a~ ~ pi(.|s_k) per visited state and report `soft_bias` against the soft return
  G_t + sum_{k > t} gamma^(k - t) alpha (-log pi(a~_k | s_k)): the entropy bonus estimated on the states
  the deterministic policy visits (the stochastic policy's states differ a little).

TQC's estimate is the mean over all atoms of all critics; SAC/TD3/DDPG report the mean and the min of
their critics (the agents' `q_estimates`).
"""

from __future__ import annotations

import math
from typing import Dict, List

import jax
import jax.numpy as jnp
import numpy as np

from tqc_jax.training.evaluation import rollout
from tqc_jax.core.networks import sample_action
from tqc_jax.core.obs import flat_obs


def mc_returns(rewards: np.ndarray, alive: np.ndarray, gamma: float) -> np.ndarray:
    """Discounted returns to the episode end, (T, n) -> (T, n). Column j holds one episode: `alive[t, j]` is 1
    for its steps and 0 after it ended, so G_t = alive_t (r_t + gamma G_{t+1}) with G_T = 0."""
    rewards = np.asarray(rewards, np.float64)
    alive = np.asarray(alive, np.float64)
    out = np.zeros_like(rewards)
    g = np.zeros(rewards.shape[1:], np.float64)
    for t in range(rewards.shape[0] - 1, -1, -1):
        g = alive[t] * (rewards[t] + gamma * g)
        out[t] = g
    return out


def tail_horizon(gamma: float, tail_tol: float) -> int:
    """The smallest H with gamma^H <= tail_tol (0 when gamma is 0)."""
    if not 0.0 < tail_tol < 1.0:
        raise ValueError(f"tail_tol must be in (0, 1), got {tail_tol!r}")
    if gamma <= 0.0:
        return 0
    if gamma >= 1.0:
        raise ValueError(f"gamma must be < 1 for a finite tail horizon, got {gamma!r}")
    return int(math.ceil(math.log(tail_tol) / math.log(gamma)))


def valid_steps(alive: np.ndarray, terminated: np.ndarray, horizon: int) -> np.ndarray:
    """(T, n) bool: the steps whose G_t is usable. All steps of an episode that ended by termination; steps
    of other episodes with at least `horizon` steps left, counting step t itself."""
    alive = np.asarray(alive) > 0
    remaining = np.cumsum(alive[::-1], axis=0)[::-1]  # steps t .. end
    ended_by_termination = np.any(alive & (np.asarray(terminated) > 0), axis=0)
    return alive & (ended_by_termination[None, :] | (remaining >= horizon))


def rollout_with_q(loop, agent_state, key: jax.Array, n: int) -> Dict[str, jax.Array]:
    """n deterministic episodes of the loop's eval env (`tqc_jax.training.loop.Loop`), (T, n) arrays: reward, terminated,
    alive (1 while the episode runs, at the step's start) and q_<name> for each of the agent's `q_estimates`.
    Jittable."""
    env = loop.eval_env
    agent = loop.agent
    k_reset, k_pi = jax.random.split(key)
    state = jax.vmap(env.reset)(jax.random.split(k_reset, n))
    soft = hasattr(agent_state, "log_alpha")  # SAC / TQC: a temperature and a stochastic actor
    # step t's key for a~: the second half of split(k), k = the first half of the previous step's split
    _, step_keys = jax.lax.scan(lambda k, _: tuple(jax.random.split(k)), k_pi, None, length=env.episode_length)

    def act(s, t, k):  # aux: the step's key for a~
        return agent.act(agent_state, flat_obs(s.obs), deterministic=True), k

    def record(acc, step):
        obs = flat_obs(step.state.obs)
        out = {"reward": step.next.reward, "terminated": step.next.terminated, "alive": step.alive}
        out.update({f"q_{k}": v for k, v in agent.q_estimates(agent_state, obs, step.action).items()})
        if soft:
            mean, log_std = agent.actor.apply(agent_state.actor_params, agent_state.obs_norm.normalize(obs))
            _, log_prob = sample_action(mean, log_std, step.aux)
            out["entropy_bonus"] = -jnp.exp(agent_state.log_alpha) * log_prob  # alpha (-log pi(a~|s))
        return acc, out

    _, out, _ = rollout(jax.vmap(env.step), state, act, record, None, env.episode_length, xs=step_keys)
    return out


def soft_returns(rewards: np.ndarray, bonus: np.ndarray, alive: np.ndarray, gamma: float) -> np.ndarray:
    """G_t + sum_{k > t} gamma^(k - t) bonus_k: the Monte-Carlo target of a soft critic (bonus = -alpha log pi)."""
    return mc_returns(np.asarray(rewards) + np.asarray(bonus), alive, gamma) - np.asarray(alive) * np.asarray(bonus)


def bias_stats(rollout: Dict[str, np.ndarray], gamma: float, horizon: int) -> Dict[str, float]:
    """Per-rollout summary: mc_return (mean G_t over valid steps), q_<name>, bias_<name> = mean(Q - G) and
    rel_bias_<name> = bias / mean |G|, n_valid; with an `entropy_bonus` also soft_mc_return and
    soft_bias_<name> / soft_rel_bias_<name> against the soft return. NaN when no step is valid."""
    g = mc_returns(rollout["reward"], rollout["alive"], gamma)
    valid = valid_steps(rollout["alive"], rollout["terminated"], horizon)
    n = int(valid.sum())
    out: Dict[str, float] = {"n_valid": n, "horizon": horizon}
    nan = float("nan")
    out["mc_return"] = float(g[valid].mean()) if n else nan
    scale = float(np.abs(g[valid]).mean()) if n else nan
    targets = {"": g}
    if "entropy_bonus" in rollout:
        gs = soft_returns(rollout["reward"], rollout["entropy_bonus"], rollout["alive"], gamma)
        targets["soft_"] = gs
        out["soft_mc_return"] = float(gs[valid].mean()) if n else nan
    for k, q in rollout.items():
        if not k.startswith("q_"):
            continue
        name = k[2:]
        q = np.asarray(q, np.float64)
        out[f"q_{name}"] = float(q[valid].mean()) if n else nan
        for prefix, target in targets.items():
            bias = float((q - target)[valid].mean()) if n else nan
            out[f"{prefix}bias_{name}"] = bias
            out[f"{prefix}rel_bias_{name}"] = bias / scale if n and scale > 0 else nan
    return out


class BiasProbe:
    """For a program (`tqc_jax.training.programs`: one run or K vmapped seeds): `probe(carry, step)` -> one
    `bias_stats` dict per run (jitted rollouts, vmapped over the seeds)."""

    KEY_OFFSET = 7_000_001  # the probe's rollouts of seed s at step t use fold_in(PRNGKey(s + KEY_OFFSET), t)

    def __init__(self, program, episodes: int, tail_tol: float = 0.01):
        loop = program.loop
        self.program = program
        self.gamma = float(loop.agent.cfg.gamma)
        self.horizon = tail_horizon(self.gamma, tail_tol)
        self.episodes = episodes
        rollout = lambda a, k: rollout_with_q(loop, a, k, episodes)  # noqa: E731
        self._rollout = jax.jit(jax.vmap(rollout) if program.batched else rollout)

    def __call__(self, carry, step: int) -> List[Dict[str, float]]:
        keys = [jax.random.fold_in(jax.random.PRNGKey(s + self.KEY_OFFSET), step) for s in self.program.seeds]
        if not self.program.batched:
            return [bias_stats(jax.device_get(self._rollout(carry.agent, keys[0])), self.gamma, self.horizon)]
        out = jax.device_get(self._rollout(carry.agent, jnp.stack(keys)))
        return [bias_stats({k: v[i] for k, v in out.items()}, self.gamma, self.horizon)
                for i in range(len(self.program.seeds))]
