"""Masked rollouts: `rollout` steps envs for a fixed number of steps inside one `lax.scan` and keeps, per env,
whether its episode is still running; `rollout_episodes` is the deterministic evaluation built on it (one
episode per env, all envs in parallel). The evaluation, the experiments (`tqc_jax.experiments.risk`,
`tqc_jax.analysis.overestimation`) and the distribution pictures (`tqc_jax.analysis.return_distribution`) all use `rollout`,
each with its own `act` and `record`."""

from __future__ import annotations

from typing import Any, Callable, Dict, NamedTuple, Tuple

import jax
import jax.numpy as jnp

from envs import TimeLimit
from tqc_jax.core.obs import flat_obs


class Step(NamedTuple):
    """One step of `rollout`, as its `record` function sees it."""

    t: jax.Array  # () int32, the step's index
    state: Any  # the env state the action was chosen in
    action: jax.Array
    aux: Any  # what `act` returned next to the action
    next: Any  # the env state after the step: its reward, terminated, truncated, info
    alive: jax.Array  # 1.0 where the episode was still running at the step's start, else 0.0
    ending: jax.Array  # bool: the episode ends with this step (alive, and terminated or truncated)


def rollout(env_step: Callable, state, act: Callable, record: Callable, acc, length: int,
            xs=None) -> Tuple[Any, Any, jax.Array]:
    """`length` steps from `state` in one `lax.scan`, the episodes masked after their end.

    Step t: `action, aux = act(state, t, x_t)` (x_t: row t of `xs`, None without), `next = env_step(state,
    action)`, then `acc, out_t = record(acc, Step(...))`. An episode ends at the first step whose `next` is
    terminated or truncated; `Step.alive` is 0 from the step after on, and `record` masks with it. `env_step`
    is `jax.vmap(env.step)` for a batch of states (alive has the shape of `state.reward`) or `env.step` for
    one. Returns the final `acc`, the per-step outputs stacked (length, ...) and the final alive mask."""

    def body(c, tx):
        s, alive, acc = c
        t, x = tx
        action, aux = act(s, t, x)
        nxt = env_step(s, action)
        done = jnp.maximum(nxt.terminated, nxt.truncated)
        acc, out = record(acc, Step(t, s, action, aux, nxt, alive, (alive > 0) & (done > 0)))
        return (nxt, alive * (1.0 - done), acc), out

    alive = jnp.ones(jnp.shape(state.reward), jnp.float32)
    (_, alive, acc), outs = jax.lax.scan(body, (state, alive, acc), (jnp.arange(length, dtype=jnp.int32), xs),
                                         length=length)
    return acc, outs, alive


def episode_sums(acc, step: Step):
    """A `record` accumulation of (return, length, success): the rewards and steps of the running episode, and
    `is_success` at its last step (zeros for envs that report none)."""
    ret, length, success = acc
    is_success = step.next.info.get("is_success", jnp.zeros_like(ret))
    return (ret + step.alive * step.next.reward, length + step.alive, jnp.where(step.ending, is_success, success))


def rollout_episodes(env: TimeLimit, act: Callable[[jax.Array], jax.Array], key: jax.Array, n: int) -> Dict[str, jax.Array]:
    """Runs `n` episodes of `env` (time-limited) with `act(flat_obs) -> action`.

    Returns per-episode `return`, `length` and `success` (is_success at the episode's last step; zeros for
    envs that report none). Steps after an episode's end are masked out."""
    state = jax.vmap(env.reset)(jax.random.split(key, n))
    zeros = jnp.zeros((n,), jnp.float32)
    (ret, length, success), _, _ = rollout(jax.vmap(env.step), state, lambda s, t, x: (act(flat_obs(s.obs)), None),
                                           lambda acc, step: (episode_sums(acc, step), None),
                                           (zeros, zeros, zeros), env.episode_length)
    return {"return": ret, "length": length, "success": success}
