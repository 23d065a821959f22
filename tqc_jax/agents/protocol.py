"""What the loop, evaluation, checkpoints and the policy export need from an agent: the `Agent` protocol.

An agent object holds only static things (its config, modules, optimisers, sizes); everything that
changes while training is its *state*, one immutable pytree (a `flax.struct.PyTreeNode`). Every method
is a pure function of its arguments, so the loop can `jit`, `vmap` (seeds) and `shard_map` (devices)
them; none may keep Python-side state between calls.

Shapes: B batch, D flat observation size (`obs_size`: the observation, or [observation, desired_goal]
of a goal env, concatenated), A action size, G updates per call of `update_many`. Actions are in [-1, 1].

The state must have these fields (the loop and the export read them):

* ``obs_norm``: the `tqc_jax.core.normalizer.RunningNorm` of the inputs; the loop replaces it
  (`state.replace(obs_norm=...)`) after every vector step, the agent normalises raw observations with it;
* ``step``: () int32, the number of `update` calls so far;
* ``actor_params``: the params of the actor, which `tqc_jax.run.policy.export_policy` writes out as the agent's
  ``networks`` (what its network factory made, `tqc_jax.agents.networks.Networks`) declare through
  ``networks.export_actor``; ``networks.inference(actor_params, normalised obs)`` is the deterministic action.
  The built-in factory's `TanhGaussianActor` runs in the NumPy loader (`tqc_jax.load_policy`); another kind of
  actor is exported with its kind named, and its params read back with `tqc_jax.run.policy.read_actor_params`.
  An agent without ``networks`` trains and evaluates, but cannot be exported: pass `--log.no-export-policy`.

Everything else in the state is the agent's own; checkpoints store every array leaf by its path and
check names, shapes, dtypes and the static fields (`tqc_jax.run.checkpoint`).

Optional: Monte-Carlo returns of the agent's own training episodes (TQC's adaptive d). An agent whose
``return_request()`` gives a `ReturnRequest` (not None) gets, after every vector step's insert and before its
updates, the state-action pairs whose tracked returns finished at that step (`tqc_jax.training.returns`: the
loop tracks them on device) through ``calibrate(state, finished, key, learning, env_steps)``, which returns the
new value of the state's ``calibration`` field (what it learns from them; the loop sets it); ``learning``: the
updates have started (after warm-up), ``env_steps``: the run's env steps after this vector step (all devices).
Agents without ``return_request`` (or returning None) get nothing and the loop tracks nothing.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Dict, NamedTuple, Optional, Protocol, runtime_checkable

if TYPE_CHECKING:  # this module is read without JAX (the registry and config import nothing heavy)
    import jax

    from tqc_jax.agents.common import Batch
    from tqc_jax.core.normalizer import RunningNorm


class ReturnRequest(NamedTuple):
    """What an agent asks the loop to track (see the module docstring): `pairs` state-action pairs in flight per
    env, each finished after `horizon` rewards at most (its tail bootstrapped by the agent), discounted by `gamma`
    (a number, or a traced value of a vmapped hyperparameter)."""

    pairs: int
    horizon: int
    gamma: Any


@runtime_checkable
class Agent(Protocol):
    """The agent interface. Construct as ``Agent(cfg, obs_size, action_size, axis_name=None)``.

    `axis_name` is the data-parallel mesh axis when the agent runs under `shard_map` (`tqc_jax.training.parallel`):
    `update` then averages its gradients and metrics over it (`tqc_jax.agents.common.mean_over_devices`),
    so every device keeps identical params. None on one device."""

    cfg: Any
    """The agent's config dataclass (the `config` class of its registry entry)."""
    obs_size: int
    action_size: int
    axis_name: Optional[str]

    def init(self, key: "jax.Array", obs_norm: "Optional[RunningNorm]" = None) -> Any:
        """The initial state from a PRNG key. Pure. `obs_norm` (the loop's, from the normaliser config) is
        stored in the state; None means a disabled normaliser of size `obs_size`."""

    def act(self, state: Any, obs: "jax.Array", key: "Optional[jax.Array]" = None,
            deterministic: bool = False) -> "jax.Array":
        """Actions (..., A) in [-1, 1] for raw (un-normalised) flat observations (..., D). Pure.
        Stochastic (the exploration policy, drawn with `key`) unless `deterministic` (then `key` is unused);
        the deterministic action must be what `export_policy` exports: tanh(mean) of the actor."""

    def update(self, state: Any, batch: "Batch", key: "jax.Array") -> "tuple[Any, Dict[str, jax.Array]]":
        """One gradient step on a batch of raw transitions (`Batch`: obs/next_obs (B, D), action (B, A),
        reward/terminated (B,)). Pure: returns the new state (``step`` + 1) and scalar float32 metrics,
        exactly the names and shapes of `metric_shapes()`."""

    def update_many(self, state: Any, batches: "Batch", key: "jax.Array") -> "tuple[Any, Dict[str, jax.Array]]":
        """G sequential `update`s over batches stacked on a leading axis (G, B, ...), in one `lax.scan`
        (`tqc_jax.agents.common.scan_updates`). Pure: the final state and the metrics averaged over G."""

    def metric_shapes(self) -> "Dict[str, jax.ShapeDtypeStruct]":
        """Name -> () float32 `ShapeDtypeStruct` of every metric `update` returns (the loop fills zeros of
        these shapes during warm-up, and the progress report lays out its columns from them)."""

    def q_estimates(self, state: Any, obs: "jax.Array", action: "jax.Array") -> "Dict[str, jax.Array]":
        """The critics' Q(s, a) estimates for raw observations (B, D) and actions (B, A), each (B,), by
        name (at least "mean"); `tqc_jax.analysis.overestimation` compares them with Monte-Carlo returns.
        Pure."""
