"""The training loop, once: a step factory whose pure functions every compile mode and the host driver use.

`Loop(cfg, env, agent)` holds the static parts of one training run (the env, the vector env of this
device's share of the envs, the eval env, the agent, the replay buffer as one bundle of pure functions
(`replay`, `tqc_jax.data.replay`: init / add / sample), the batch size per sampling call) and exposes pure,
jittable functions of the carry:

* `init(key) -> TrainCarry`: agent, vector env (reset by the first chunk), empty replay buffer, loop key, step
  counter;
* `chunk(carry, do_train, do_eval, eval_key) -> (carry, metrics, eval metrics)`: the one program to compile,
  a single loop whose body runs the vectorised physics (`env.step`) and reset once each, on `num_envs`
  rows: the training iterations, then the evaluation episodes (see `chunk_phase` for the phases);
* `act` / `learn` / `summarize`: the pieces of a training iteration, also used by the host-env path
  (`tqc_jax.training.host_loop`), which steps a Gymnasium env on the host between them; `learn` also feeds an
  agent that asks for Monte-Carlo returns of its own episodes (`tqc_jax.agents.protocol.ReturnRequest`, TQC's
  adaptive d) from the on-device tracker of `tqc_jax.training.returns` (`track_returns`, the carry's `returns`);
* `evaluate(agent_state, key)`: the same evaluation as a separate rollout (`tqc_jax.training.evaluation`), the
  reference the in-program evaluation is tested against.

`axis_name` is the data-parallel mesh axis (None on one device): the agent averages its gradients over it,
the normaliser merges its statistics over it, and `chunk` gathers the per-env episode outputs (and the
evaluation episodes) over it before summarising. `seed_axis` names the vmap axis of vmapped seeds, over
which the auto-reset's predicate is reduced (so its `lax.cond` stays a branch). How these functions are
compiled (one run, vmapped seeds, sharded devices, both) is `tqc_jax.training.programs`; the host loop between
chunks is `tqc_jax.training.driver`.
"""

from __future__ import annotations

import math
from typing import Dict, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

import envs as envs_lib
from envs import State, TimeLimit, VectorEnv, VecState
from tqc_jax.data import buffer as rb
from tqc_jax.data.replay import ReplayBuffer, make_replay, uses_her
from tqc_jax.agents import registry
from tqc_jax.config import TrainConfig
from tqc_jax.training.arguments import check_train_arguments
from tqc_jax.training import returns as returns_lib
from tqc_jax.training.evaluation import rollout_episodes
from tqc_jax.core.normalizer import RunningNorm
from tqc_jax.core.obs import flat_obs, flat_size
from tqc_platform.startup import timed_span

# The evaluation key of the run with integer seed s at env step t is fold_in(PRNGKey(s + EVAL_KEY_OFFSET), t)
# (`eval_key`; the host-env path seeds its Gymnasium eval envs with s + EVAL_KEY_OFFSET + t).
EVAL_KEY_OFFSET = 1_000_003
# Metric names the host side relies on.
EVAL_RETURN = "eval_return"
EVAL_SUCCESS = "eval_success"
# Per-step outputs of `learn` laid out (num_envs,): gathered over the data-parallel axis before summarising.
ENV_OUTPUTS = ("done", "episode_return", "episode_length", "is_success", "reward")


def planned_env_steps(cfg: TrainConfig, whole_chunks: bool = True) -> int:
    """The env steps a run of `cfg` takes (per seed): `total_steps` rounded up to whole vector steps, and with
    `whole_chunks` (every compiled program: a chunk has a static length) to whole chunks."""
    loop = cfg.loop
    vec_steps = math.ceil(loop.total_steps / loop.num_envs)
    if whole_chunks:
        vec_steps = math.ceil(vec_steps / loop.steps_per_chunk) * loop.steps_per_chunk
    return vec_steps * loop.num_envs


def main_metric(goal_env: bool) -> str:
    """The evaluation metric that says whether a task is solved: success for goal envs, else return."""
    return EVAL_SUCCESS if goal_env else EVAL_RETURN


def eval_key(key: jax.Array, step) -> jax.Array:
    """The evaluation key at env step `step` of the run started from `key` (its init key), for every program
    and for `make_train`'s `train(key)` alike (jittable; `step` may be traced).

    It is `fold_in(base, step)`, the base being `key` with EVAL_KEY_OFFSET added to its last 32-bit word (mod
    2**32). A threefry key PRNGKey(s) holds [0, s mod 2**32] and jax keeps the low 32 bits of a seed, so for
    key = PRNGKey(s) the base is PRNGKey(s + EVAL_KEY_OFFSET): the run with integer seed s evaluates with
    `fold_in(PRNGKey(s + EVAL_KEY_OFFSET), step)` (tested for seeds across the 2**32 wrap). A typed key
    (`jax.random.key`) is offset in its key data and comes back typed."""
    typed = jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
    data = jax.random.key_data(key) if typed else key
    base = data.at[..., -1].add(jnp.asarray(EVAL_KEY_OFFSET, data.dtype))  # uint32: wraps mod 2**32
    if typed:
        base = jax.random.wrap_key_data(base, impl=jax.random.key_impl(key))
    return jax.random.fold_in(base, step)


class TrainCarry(struct.PyTreeNode):
    agent: object
    env: VecState
    buffer: rb.BufferState
    key: jax.Array
    vec_step: jax.Array  # () int32, vector env steps taken
    # The Monte-Carlo return tracker (`tqc_jax.training.returns.ReturnTracker`, per env) where the agent asks for
    # returns (`Loop.tracks_returns`), else None (no leaves).
    returns: Optional[object] = None


class EvalCarry(struct.PyTreeNode):
    """The evaluation phase of a chunk: the eval rows' env states and this round's running episode
    statistics (num_envs,), and every round's results (rounds, num_envs)."""

    state: State
    alive: jax.Array
    ret: jax.Array
    length: jax.Array
    success: jax.Array
    returns: jax.Array
    lengths: jax.Array
    successes: jax.Array


class ChunkPhase(NamedTuple):
    """What iteration i of `Loop.chunk` does: see `chunk_phase`. Every field is a traced scalar."""

    first_reset: jax.Array  # bool: the run's first reset of every training row (iteration 0)
    training: jax.Array  # bool: a training iteration
    eval_reset: jax.Array  # bool: the iteration that resets every row for evaluation round 0
    evaluating: jax.Array  # bool: an evaluation step
    rnd: jax.Array  # int: the evaluation step's round (0 outside the evaluation steps)
    t: jax.Array  # int: the evaluation step's index within its round (0 outside them)
    round_ends: jax.Array  # bool: the last step of a round with a successor, which resets the rows for it
    reset_round: jax.Array  # int: whose round's keys an evaluation-row reset uses (the next round's; 0 first)
    out_row: jax.Array  # int: the row of the chunk's per-step outputs this iteration writes (steps: the spare)

    @property
    def on_training_rows(self) -> jax.Array:
        """The iteration steps the training rows (the first reset and the training iterations)."""
        return self.first_reset | self.training


def chunk_phase(i, steps: int, length: int, rounds: int) -> ChunkPhase:
    """The phase of iteration i of a chunk of `steps` training iterations and `rounds` evaluation rounds of
    `length` steps: the one place of the chunk's index arithmetic. The iterations, in order
    (`Loop.chunk_iterations` = 1 + steps + 1 + rounds * length in all):

    * 0, `first_reset`: at vec_step 0 (a new run), resets every training row from the carry's placeholder
      states (`Loop.unreset_env`) with the keys `vec_env.reset` would use (the loop starts at 1 otherwise);
    * 1 .. steps, `training`: stochastic actions (uniform during warm-up), physics, auto-reset of the
      finished envs, buffer insert, updates; iteration i writes output row i - 1;
    * steps + 1, `eval_reset`: resets every row for evaluation round 0;
    * steps + 2 + j, `evaluating`, evaluation step j = rnd * length + t: step t of round rnd on all rows (of
      every shard); the last step of a round with a successor (`round_ends`) resets the rows for round
      rnd + 1: `num_eval_envs` episodes with the keys `split(eval_key, num_eval_envs)` (as
      `evaluation.rollout_episodes`), the rows past the last episode left out. Never written to the buffer.

    The reset iterations discard their physics step. Iterations that do not train write the spare output
    row `steps`. Works on Python ints and on traced ones alike."""
    j = jnp.maximum(i - steps - 2, 0)  # the evaluation step (0 before the evaluation steps)
    rnd, t = j // length, j % length
    eval_reset = i == steps + 1
    training = (i >= 1) & (i <= steps)
    return ChunkPhase(first_reset=i == 0, training=training, eval_reset=eval_reset, evaluating=i >= steps + 2,
                      rnd=rnd, t=t, round_ends=(t == length - 1) & (rnd + 1 < rounds),
                      reset_round=jnp.where(eval_reset, 0, jnp.minimum(rnd + 1, rounds - 1)),
                      out_row=jnp.where(training, i - 1, steps))


def pick(p, a, b):
    """`a` where the traced bool `p` holds, else `b`, leaf by leaf (a `jnp.where` select, never a branch)."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(p, x, y), a, b)


def masked_mean(x, mask):
    n = jnp.sum(mask)
    return jnp.where(n > 0, jnp.sum(x * mask) / jnp.maximum(n, 1), jnp.nan)


def env_options(cfg: TrainConfig) -> Dict[str, str]:
    """The `envs.make` overrides `cfg` asks for: its `physics`, where not the default (which every env has)."""
    return {} if cfg.physics == "default" else {"physics": cfg.physics}


def make_agent(cfg: TrainConfig, obs_size: int, action_size: int, axis_name: Optional[str] = None):
    """The agent of `cfg.algo` (its `tqc_jax.agents.registry` entry) for these input sizes."""
    return registry.agent_class(cfg.algo)(cfg.agent, obs_size, action_size, axis_name=axis_name)


class Loop:
    """The static parts and pure functions of one training run; see the module docstring.

    `num_shards` > 1: this is one device's share of a data-parallel run (`num_envs / num_shards` envs, that
    share of every batch and of the buffer; `axis_name` names the mesh axis). `agent_factory(cfg.agent,
    obs_size, action_size, axis_name=...)` replaces the agent of `cfg.algo`. `whole_chunks=False` (the host-env
    path, whose chunks are Python loops) lets the last chunk end at `total_steps` (`planned_env_steps`)."""

    def __init__(self, cfg: TrainConfig, env: Optional[envs_lib.Env] = None, agent_factory=None,
                 axis_name: Optional[str] = None, num_shards: int = 1, whole_chunks: bool = True):
        check_train_arguments("Loop", cfg, env, agent_factory)  # a wrong type: one line, not an AttributeError
        self.cfg = cfg
        loop = cfg.loop
        self.axis_name = axis_name
        self.num_shards = int(num_shards)
        self.env = env if env is not None else envs_lib.make(cfg.env, **env_options(cfg))
        self.num_envs = loop.num_envs // self.num_shards  # this shard's envs
        self.batch_size = loop.batch_size // self.num_shards  # per sampling call, this shard's share
        self.vec_env = VectorEnv(self.env, self.num_envs, cfg.episode_length)
        self.eval_env = TimeLimit(self.env, cfg.episode_length)
        self.episode_length = self.eval_env.episode_length
        self.action_size = int(self.env.action_size)
        self.goal_env = bool(self.env.is_goal_env)
        self.use_her = uses_her(cfg, self.env)
        with timed_span("env shapes"):  # one env's State, traced (the key abstract too: no eager PRNGKey op)
            self.state_example = jax.eval_shape(lambda: self.eval_env.reset(jax.random.PRNGKey(0)))
        self.obs_example = self.state_example.obs
        self.obs_size = flat_size(self.obs_example)
        with timed_span("agent"):
            if agent_factory is None:
                self.agent = make_agent(cfg, self.obs_size, self.action_size, axis_name)
            else:
                self.agent = agent_factory(cfg.agent, self.obs_size, self.action_size, axis_name=axis_name)
        with timed_span("buffer plan"):
            # The whole run's buffer (all envs), and this shard's slice of it (the same rows over its envs).
            self.global_plan = rb.plan(cfg.buffer.capacity, loop.num_envs, self.obs_example, self.action_size)
            plan = (self.global_plan if self.num_shards == 1 else
                    rb.plan(self.global_plan.rows * self.num_envs, self.num_envs, self.obs_example, self.action_size))
            # The replay buffer, as one bundle of pure functions (`tqc_jax.data.replay`): this shard's slice.
            self.replay: ReplayBuffer = make_replay(cfg, self.env, plan, self.obs_example, self.action_size,
                                                    self.batch_size)
        self.learning_starts_vec = math.ceil(loop.learning_starts / loop.num_envs)
        self.env_steps_per_chunk = loop.steps_per_chunk * loop.num_envs
        self.total_env_steps = planned_env_steps(cfg, whole_chunks)
        self.num_chunks = math.ceil(self.total_env_steps / self.env_steps_per_chunk)
        # Evaluation inside the chunk: num_eval_envs episodes on the num_envs rows (of all shards), in rounds
        # of episode_length steps, after one iteration that resets the rows for the first round.
        self.eval_rounds = math.ceil(loop.num_eval_envs / loop.num_envs)
        self.eval_steps = 1 + self.eval_rounds * self.episode_length
        self.chunk_iterations = 1 + loop.steps_per_chunk + self.eval_steps  # see `chunk_phase`
        # Monte-Carlo returns for an agent that asks for them (`tqc_jax.agents.protocol.ReturnRequest`).
        request = getattr(self.agent, "return_request", lambda: None)()
        self.tracks_returns = request is not None
        self.return_pairs = request.pairs if self.tracks_returns else 0

    @property
    def plan(self) -> rb.BufferPlan:
        """This shard's buffer plan (`replay.plan`; `global_plan`: the whole run's)."""
        return self.replay.plan

    @property
    def main_metric(self) -> str:
        return main_metric(self.goal_env)

    # ------------------------------------------------------------------------------------ init
    def init_norm(self) -> RunningNorm:
        ncfg = self.cfg.normalizer
        return RunningNorm.create(self.obs_size, ncfg.clip, ncfg.eps, ncfg.enabled)

    def init_agent(self, key: jax.Array):
        return self.agent.init(key, self.init_norm())

    def split_init_key(self, key: jax.Array):
        """(loop key, agent key, env key) of a run's init key: the one split every mode uses."""
        return jax.random.split(key, 3)

    def init(self, key: jax.Array) -> TrainCarry:
        """The carry of a run started from `key` (pure; vmappable). PRNGKey(s) gives the run with seed s.

        Its env states are placeholders until the first chunk resets them, as `vec_env.reset(k_env)` would
        (`unreset_env`): the env's reset is compiled once, in the chunk's program, not here too."""
        key, k_agent, k_env = self.split_init_key(key)
        return TrainCarry(agent=self.init_agent(k_agent), env=self.unreset_env(k_env), buffer=self.replay.init(),
                          key=key, vec_step=jnp.zeros((), jnp.int32), returns=self.init_returns())

    def init_returns(self):
        """This shard's empty return tracker, or None where the agent asks for no returns."""
        if not self.tracks_returns:
            return None
        return returns_lib.init(self.num_envs, self.return_pairs, self.obs_size, self.action_size)

    def unreset_env(self, key: jax.Array) -> VecState:
        """The vector env before its first reset: zeros shaped like its states, and the key `vec_env.reset`
        takes. A chunk starting at vec_step 0 resets every row from it first (`chunk`)."""
        states = jax.tree_util.tree_map(lambda s: jnp.zeros((self.num_envs,) + s.shape, s.dtype), self.state_example)
        return VecState(env=states, key=key)

    # ---------------------------------------------------------------------------------- chunk
    def act(self, carry: TrainCarry, obs, key: jax.Array) -> jax.Array:
        """Uniform random actions during warm-up, the stochastic policy afterwards. obs: flat (num_envs, D)."""
        k_rand, k_pi = jax.random.split(key)
        random_action = jax.random.uniform(k_rand, (obs.shape[0], self.action_size), minval=-1.0, maxval=1.0)
        policy_action = self.agent.act(carry.agent, obs, k_pi)
        # Both computed: a lax.cond would skip the policy's forward pass during warm-up only (a few chunks of a
        # run) and changes how XLA lays out the actor's products (the last bit of the params differs).
        return jnp.where(carry.vec_step < self.learning_starts_vec, random_action, policy_action)

    def learn(self, carry: TrainCarry, tr, key: jax.Array, active=None) -> tuple[TrainCarry, dict]:
        """Insert one vector step's transitions, update the normaliser, step the Monte-Carlo return tracker where
        the agent asks for returns (`track_returns`), then G gradient updates (after warm-up).

        `tr` is an `envs.Transition` (or anything with its fields). Returns the carry with the agent, buffer
        and step advanced (env and key untouched) and the per-step outputs `summarize` reduces. `active` (a
        traced bool; None: always): where it is false nothing changes (buffer, normaliser, agent and step
        stay; the outputs are meaningless): the chunk's iterations that do not train."""
        loop = self.cfg.loop
        k_sample, k_update = jax.random.split(key)
        record = {"obs": tr.obs, "action": tr.action, "reward": tr.reward, "terminated": tr.terminated,
                  "truncated": tr.truncated, "next_obs": tr.next_obs}
        if active is None:
            buffer = self.replay.add(carry.buffer, record, tr.done)
        else:  # a branch that writes the buffer in place, or passes it through
            buffer = jax.lax.cond(active, lambda b: self.replay.add(b, record, tr.done), lambda b: b,
                                  carry.buffer)
        norm = carry.agent.obs_norm.update(flat_obs(tr.obs), self.axis_name)
        if active is not None:
            norm = jax.tree_util.tree_map(lambda new, old: jnp.where(active, new, old), norm, carry.agent.obs_norm)
        agent = carry.agent.replace(obs_norm=norm)
        updating = carry.vec_step + 1 >= self.learning_starts_vec
        tracker = carry.returns
        if self.tracks_returns:  # a key of its own (folded in): the default path's keys stay as they are
            agent, tracker = self.track_returns(carry, agent, tr, jax.random.fold_in(key, 1), active, updating)

        def do_update(a):
            batches = self.replay.sample(buffer, k_sample, loop.grad_updates_per_step)
            return self.agent.update_many(a, batches, k_update)

        def skip(a):
            zeros = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), self.agent.metric_shapes())
            return a, zeros

        if active is not None:
            updating = updating & active
        agent, metrics = jax.lax.cond(updating, do_update, skip, agent)
        out = {
            "updated": updating.astype(jnp.float32),
            "metrics": metrics,
            "done": tr.done,
            "episode_return": tr.episode_return,
            "episode_length": jnp.asarray(tr.episode_length, jnp.float32),
            "is_success": tr.is_success,
            "reward": tr.reward,
        }
        step = carry.vec_step + (1 if active is None else jnp.asarray(active, jnp.int32))
        return carry.replace(agent=agent, buffer=buffer, vec_step=step, returns=tracker), out

    def track_returns(self, carry: TrainCarry, agent, tr, key: jax.Array, active, learning):
        """The return tracker stepped by this vector step's transitions and the agent's `calibrate` given the
        pairs that finished (`tqc_jax.training.returns`), before the updates: (agent, tracker). A branch taken
        only where `active` (None: always), whose outputs are the tracker and the agent's small `calibration`
        field alone (the agent is only read)."""
        request = self.agent.return_request()  # this (possibly value-bound) agent's gamma
        env_steps = (carry.vec_step + 1) * self.cfg.loop.num_envs  # after this vector step, all shards' envs

        def run(tracker):
            tracker, finished = returns_lib.observe(
                tracker, flat_obs(tr.obs), tr.action, tr.reward, tr.terminated, tr.truncated, flat_obs(tr.next_obs),
                tr.episode_length, request.gamma, request.horizon)
            return self.agent.calibrate(agent, finished, key, learning, env_steps), tracker

        if active is None:
            calibration, tracker = run(carry.returns)
        else:
            calibration, tracker = jax.lax.cond(active, run, lambda t: (agent.calibration, t), carry.returns)
        return agent.replace(calibration=calibration), tracker

    def chunk(self, carry: TrainCarry, do_train, do_eval, eval_key: jax.Array, seed_axis: Optional[str] = None):
        """One chunk: `steps_per_chunk` training iterations, then the evaluation of the agent they leave.

        One loop whose body runs the vectorised physics (`env.step`) and then at most one vectorised reset,
        both on `num_envs` rows, so the program holds one copy of each (and the rest of the run none: `init`
        leaves the envs to the first chunk). Every iteration is the same four moves: choose the rows and their
        actions (`iteration_rows`), step the physics, the one reset (`reset_rows`), then the training and the
        evaluation bookkeeping (`training_iteration`, `evaluation_iteration`), each masked to its phase. Which
        phase iteration i is in (the run's first reset, training, an evaluation round's reset, an evaluation
        step) is `chunk_phase`, the only index arithmetic; its docstring lists the iterations.

        `do_train` and `do_eval` (bool scalars, never batched: vmap them with in_axes=None, replicate them
        under shard_map) choose which phases run: the loop's bounds, so a phase that does not run costs
        nothing, and `do_train=False, do_eval=True` is evaluation only, the carry returned as it came. The
        phase of an iteration selects its rows' states and keys (`jnp.where`) and masks what it writes
        (`learn`'s `active`, the evaluation's statistics): no `lax.cond` passes the carry through, which XLA
        would copy (the buffer, the agent) every iteration. `seed_axis`: the vmap axis of vmapped seeds (the
        auto-reset's predicate is reduced over it, so its `lax.cond` stays a branch).

        Returns the carry, the training summary of the training iterations (`summarize`) and the evaluation
        metrics (`eval_metrics`); each is meaningless where its phase did not run."""
        steps, length, rounds = self.cfg.loop.steps_per_chunk, self.episode_length, self.eval_rounds
        round_keys = self.eval_round_keys(eval_key)
        reduce_axes: Sequence[str] = () if seed_axis is None else (seed_axis,)

        def body(i, c):
            tc, ec, outs = c
            ph = chunk_phase(i, steps, length, rounds)
            key, k_act, k_learn = jax.random.split(tc.key, 3)
            env_key, train_keys = self.vec_env.reset_keys(tc.env.key)
            state, action = self.iteration_rows(ph, tc, ec, k_act)
            nxt = jax.vmap(self.vec_env.env.step)(state, action)  # the physics, once in the program
            after = self.reset_rows(ph, nxt, train_keys, round_keys, reduce_axes)
            tc2, out = self.training_iteration(ph, tc, state, action, nxt, after, (key, env_key, k_learn))
            outs = jax.tree_util.tree_map(lambda o, x: jax.lax.dynamic_update_index_in_dim(o, x, ph.out_row, 0),
                                          outs, out)
            return tc2, self.evaluation_iteration(ph, ec, nxt, after), outs

        outs = jax.tree_util.tree_map(lambda z: jnp.zeros((steps + 1,) + z.shape, z.dtype), self.idle_outputs())
        first = jnp.where(do_train, jnp.where(carry.vec_step == 0, 0, 1), steps + 1)
        last = jnp.where(do_eval, self.chunk_iterations, steps + 1)
        carry, ec, out = jax.lax.fori_loop(first, last, body, (carry, self.init_eval(carry.env.env), outs))
        out = jax.tree_util.tree_map(lambda x: x[:steps], out)  # the training iterations' outputs
        return carry, self.summarize(self.gather_env_outputs(out)), self.eval_metrics(ec)

    def iteration_rows(self, ph: ChunkPhase, tc: TrainCarry, ec: EvalCarry, k_act: jax.Array):
        """The states an iteration steps and their actions: the training rows with `act` (stochastic; uniform
        during warm-up), or the evaluation rows with the deterministic policy. At the reset iterations these
        are the placeholders (or the last round's ends) whose step `reset_rows` then discards."""
        state = pick(ph.on_training_rows, tc.env.env, ec.state)
        obs = flat_obs(state.obs)
        action = jax.lax.cond(ph.on_training_rows, lambda: self.act(tc, obs, k_act),
                              lambda: self.agent.act(tc.agent, obs, deterministic=True))
        return state, action

    def reset_rows(self, ph: ChunkPhase, nxt: State, train_keys, round_keys, reduce_axes: Sequence[str]) -> State:
        """The iteration's one vectorised reset of the stepped rows `nxt`: on the training rows, the finished
        envs with the vector env's keys (every row at the run's first reset, whose step is discarded); on the
        evaluation rows, every row with round `ph.reset_round`'s keys at the iteration that starts round 0 and
        at the last step of a round with a successor. Skipped (a real branch) where nothing is reset."""
        vec = self.vec_env
        done = vec.done(nxt)
        pred = jnp.where(ph.on_training_rows, ph.first_reset | vec.any_done(done, reduce_axes),
                         ph.eval_reset | ph.round_ends)
        rows = jnp.where(ph.first_reset | ph.eval_reset, jnp.ones((self.num_envs,), bool), done)
        keys = jnp.where(ph.on_training_rows, train_keys, round_keys[ph.reset_round])
        return vec.reset_where(pred, rows, keys, nxt)

    def training_iteration(self, ph: ChunkPhase, tc: TrainCarry, state: State, action, nxt: State, after: State,
                           keys) -> tuple[TrainCarry, dict]:
        """A training iteration (`ph.training`): the transitions from `state` to `nxt` learned from (`learn`),
        the envs moved on to `after` (reset where finished), the loop key advanced. The run's first reset
        (`ph.first_reset`) only moves the envs to `after`; the evaluation iterations change nothing. `keys`:
        the iteration's (next loop key, next vector-env key, learning key)."""
        key, env_key, k_learn = keys
        tc2, out = self.learn(tc, self.vec_env.transition(state, action, nxt), k_learn, active=ph.training)
        return tc2.replace(env=pick(ph.on_training_rows, VecState(env=after, key=env_key), tc.env),
                           key=jnp.where(ph.training, key, tc.key)), out

    def evaluation_iteration(self, ph: ChunkPhase, ec: EvalCarry, nxt: State, after: State) -> EvalCarry:
        """An evaluation step (`ph.evaluating`): step `ph.t` of round `ph.rnd` recorded (`eval_record`); the
        evaluation rows move on to `after` (reset for the next round after a round's last step) there and at
        the round-0 reset (`ph.eval_reset`). The training iterations change nothing."""
        ec2 = pick(ph.evaluating, self.eval_record(ec, nxt, ph.t, ph.rnd), ec)
        return ec2.replace(state=pick(ph.on_training_rows, ec.state, after))

    def gather_env_outputs(self, out: dict) -> dict:
        """The training iterations' per-env outputs (steps, this shard's envs) gathered over the data-parallel
        axis to (steps, all envs), in global env order; as they are on one device."""
        if self.axis_name is None:
            return out
        out = dict(out)
        for k in ENV_OUTPUTS:
            out[k] = jax.lax.all_gather(out[k], self.axis_name, axis=1, tiled=True)
        return out

    def idle_outputs(self) -> dict:
        """Zeros shaped like `learn`'s per-step outputs (of one iteration)."""
        ex, n = self.state_example, self.num_envs
        zeros = lambda dtype: jnp.zeros((n,), dtype)  # noqa: E731
        return {"updated": jnp.zeros((), jnp.float32),
                "metrics": jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), self.agent.metric_shapes()),
                "done": zeros(jnp.float32), "episode_return": zeros(ex.info["episode_return"].dtype),
                "episode_length": zeros(jnp.float32), "is_success": zeros(ex.info.get("is_success", ex.reward).dtype),
                "reward": zeros(ex.reward.dtype)}

    def summarize(self, out: dict) -> Dict[str, jax.Array]:
        """Chunk metrics from the stacked per-step outputs of `learn`."""
        upd = out["updated"]
        metrics = {k: masked_mean(v, upd) for k, v in out["metrics"].items()}
        done = out["done"]
        metrics.update(
            train_episodes=jnp.sum(done),
            train_return=masked_mean(out["episode_return"], done),
            train_length=masked_mean(out["episode_length"], done),
            train_reward=jnp.mean(out["reward"]),
            updates=jnp.sum(upd) * self.cfg.loop.grad_updates_per_step,
        )
        if self.goal_env:
            metrics["train_success"] = masked_mean(out["is_success"], done)
        return metrics

    # ------------------------------------------------------------------------------------ eval
    def eval_round_keys(self, key: jax.Array) -> jax.Array:
        """This shard's reset keys per round, (rounds, num_envs, 2): episode e = round * (all envs) + global
        row starts from `split(key, num_eval_envs)[e]`, as in `rollout_episodes`; the rows past the last
        episode repeat keys, and `eval_metrics` leaves their episodes out."""
        n_all, n_eval, rounds = self.cfg.loop.num_envs, self.cfg.loop.num_eval_envs, self.eval_rounds
        episode = np.arange(rounds * n_all).reshape(rounds, n_all)
        keys = jax.random.split(key, n_eval)[episode % n_eval]
        if self.axis_name is not None:  # this shard's rows
            first = jax.lax.axis_index(self.axis_name) * self.num_envs
            keys = jax.lax.dynamic_slice_in_dim(keys, first, self.num_envs, axis=1)
        return keys

    def init_eval(self, placeholder: State) -> EvalCarry:
        """An empty evaluation phase; `placeholder` (any batch of num_envs valid env states) fills the states
        until the phase's first iteration resets them."""
        row = jnp.zeros((self.num_envs,), jnp.float32)
        rounds = jnp.zeros((self.eval_rounds, self.num_envs), jnp.float32)
        return EvalCarry(state=placeholder, alive=row, ret=row, length=row, success=row, returns=rounds,
                         lengths=rounds, successes=rounds)

    def eval_record(self, ec: EvalCarry, nxt: State, t, rnd) -> EvalCarry:
        """Step t of round `rnd` done (`nxt`, before any reset): the round's running statistics, as
        `rollout_episodes` keeps them (steps after an episode's end masked out), stored in the round's row of
        the results. The states are the caller's to set."""
        fresh = t == 0
        alive = jnp.where(fresh, 1.0, ec.alive)
        ret, length, success = (jnp.where(fresh, 0.0, x) for x in (ec.ret, ec.length, ec.success))
        done = jnp.maximum(nxt.terminated, nxt.truncated)
        ret = ret + alive * nxt.reward
        length = length + alive
        success = jnp.where((alive > 0) & (done > 0), nxt.info.get("is_success", jnp.zeros_like(ret)), success)
        store = lambda rows, x: jax.lax.dynamic_update_index_in_dim(rows, x, rnd, 0)  # noqa: E731
        return EvalCarry(state=nxt, alive=alive * (1.0 - done), ret=ret, length=length, success=success,
                         returns=store(ec.returns, ret), lengths=store(ec.lengths, length),
                         successes=store(ec.successes, success))

    def eval_metrics(self, ec: EvalCarry) -> Dict[str, jax.Array]:
        """The metrics of a finished evaluation phase: its rounds' rows gathered over the shards, in episode
        order, the first num_eval_envs of them."""
        rows = {"return": ec.returns, "length": ec.lengths, "success": ec.successes}
        if self.axis_name is not None:
            rows = {k: jax.lax.all_gather(v, self.axis_name, axis=1, tiled=True) for k, v in rows.items()}
        n = self.cfg.loop.num_eval_envs
        return self.eval_summary({k: v.reshape(-1)[:n] for k, v in rows.items()})

    def eval_summary(self, ep: Dict[str, jax.Array]) -> Dict[str, jax.Array]:
        """Mean/std return, mean length (and success) of per-episode `return`, `length`, `success`."""
        out = {EVAL_RETURN: jnp.mean(ep["return"]), "eval_return_std": jnp.std(ep["return"]),
               "eval_length": jnp.mean(ep["length"])}
        if self.goal_env:
            out[EVAL_SUCCESS] = jnp.mean(ep["success"])
        return out

    def evaluate(self, agent_state, key: jax.Array) -> Dict[str, jax.Array]:
        """`num_eval_envs` deterministic episodes from `key` as a separate rollout (`rollout_episodes` on all
        of them at once): what `chunk`'s evaluation phase computes, for tests and tools outside training."""
        ep = rollout_episodes(self.eval_env, lambda o: self.agent.act(agent_state, o, deterministic=True), key,
                              self.cfg.loop.num_eval_envs)
        return self.eval_summary(ep)
