"""Data-parallel training over several devices (one host, or several through `jax.distributed`).

`DataParallelTrainer` is the compile mode (`tqc_jax.training.programs.Program`) that runs the loop's chunk
(`tqc_jax.training.loop.Loop.chunk`, built for one device's share of the run with `axis_name="data"`) under
`shard_map` on a 1-D mesh (axis "data") over the chosen devices:

* **sharded along the env axis**: the vector env state (leading axis `num_envs`), the replay buffer
  (`[rows, num_envs, ...]`, axis 1) and the Monte-Carlo return tracker where the agent asks for one (leading axis
  `num_envs`; `tqc_jax.training.returns`). Device i owns envs `[i * E, (i + 1) * E)`, E = num_envs / n, and the
  buffer entries those envs wrote; it samples its share `batch_size / n` of every batch from them (HER
  relabels within its own envs' episodes, which never cross devices).
* **replicated**: the agent (params, target params, optimiser states, log-alpha, the observation
  normaliser, step counter), the buffer's insert counter and the vector step. Every gradient (critic, actor,
  temperature; the baselines' too) is `lax.pmean`-ed over the axis inside the agent's `update`
  (`axis_name`), so every device applies the same Adam step to the same params; the normaliser merges the
  whole batch of observations (count/mean/M2 reduced with `psum`). The params therefore stay identical on
  all devices without ever being broadcast; tests check that bit for bit.
* **per device**: the PRNG keys (the carry's and the vector env's reset key) carry a leading device axis
  `(n, 2)`, sharded. Device 0 keeps the single-device key and device i > 0 uses `fold_in(key, i)`, so
  with one device this is exactly `Trainer` (same keys, same numbers; tested).

What matches the single-device run: with one device, everything, bit for bit (there the collectives are
left out: a pmean over one device is the identity, but XLA fuses around it differently and the params
would differ in the last bits). With n devices the update
is the single-device update on a global batch of the same size drawn as n equal per-device shares (each
uniform over its own envs' entries, instead of uniform over all entries), and the env streams use other
keys, so results agree in distribution, not in the bits.

Checkpoints hold the whole carry (gathered to the host; in a multi-process run each process writes its own
shards) and are restored sharded (`restore_template`); the per-device keys have a leading device axis, so a
run resumes only on as many devices as it was trained on.

Metrics: update metrics are averaged over devices; episode metrics are gathered over all envs before the
chunk summary (inside `Loop.chunk`), so the host driver (`tqc_jax.training.driver`) is the same as for one device.
Evaluation (inside the chunk's program) runs the replicated agent on every device's env rows: episode e
of an evaluation is global row e mod num_envs of round e // num_envs, on the device that owns that row,
with the same key as on one device; the episodes' statistics are gathered before they are reduced.

Seeds x devices: with `num_seeds=K` every leaf of the carry but `vec_step` gets a leading seed axis (not
sharded) and each device runs `vmap` of its local chunk over the K seeds; seed i uses the keys of the
single-seed data-parallel run with seed base + i.

Multi-process (multi-host): after `jax.distributed.initialize` (`tqc_jax.training.processes.initialize`, the CLI's
`--distributed`) `jax.devices()` lists every process's devices and the same program runs on the global mesh,
every process running it and holding its own devices' shards: its envs and buffer slice, and a copy of the
replicated agent. Host reads of replicated values (metrics, the step counter, the agent to export) use this
process's copy; only checkpoints touch the sharded env and buffer state (each process writes and checks its
own shards: `tqc_jax.run.checkpoint`). The env is built with this process's devices first
(`distributed.local_devices_first`: MJX puts a model on `jax.devices()[0]`, another process's device), and
`device()` is this process's first device of the mesh. The numbers are those of one process with as many
devices (same mesh, same programs); tested bit for bit with two CPU processes against one process with two
fake CPU devices (`tests/test_multihost.py`).

Communication: every update all-reduces the gradients of the actor, the critics and the temperature plus
the update metrics; every vector step the normaliser's statistics (`allreduce_volume` counts them from the
agent's param shapes; the CLI prints it at the start of a multi-device run; docs/BENCHMARKS.md turns it
into an updates/s ceiling per interconnect).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Optional, Sequence, Union

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from envs import VecState
from tqc_jax.data.replay import ReplayBuffer
from tqc_jax.training import processes as distributed
from tqc_jax.config import TrainConfig
from tqc_jax.training.loop import Loop, TrainCarry
from tqc_jax.training.programs import SEED_AXIS, Program, seed_axes, seed_list
from tqc_platform.errors import InputValueError

AXIS = "data"


def shard_map(f, mesh: Mesh, in_specs, out_specs):
    """`jax.shard_map` (jax >= 0.6) or `jax.experimental.shard_map.shard_map`, with replication checks off:
    the agents average their gradients explicitly with `pmean`, pmap-style."""
    if hasattr(jax, "shard_map"):
        return jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)
    from jax.experimental.shard_map import shard_map as sm  # pragma: no cover - older jax

    return sm(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_rep=False)


def parse_devices(value: Union[int, str]) -> Union[int, str]:
    """A `--devices` value: a positive int, or "all". Raises `InputValueError` otherwise."""
    if isinstance(value, str) and value.strip().lower() == "all":
        return "all"
    try:
        n = int(value)
    except (TypeError, ValueError):
        n = 0
    if n < 1 or isinstance(value, bool) or (isinstance(value, float) and value != n):
        raise InputValueError(f"--devices must be a positive integer or 'all', got {value!r}")
    return n


def resolve_devices(devices: Union[None, int, str, Sequence] = None) -> list:
    """The devices to train on: None or "all" -> `jax.devices()`; N -> the first N; or an explicit list."""
    visible = jax.devices()
    if devices is None or isinstance(devices, (int, str)):
        n = parse_devices("all" if devices is None else devices)
        if n == "all":
            return list(visible)
        if n > len(visible):
            raise InputValueError(f"--devices {n}: only {len(visible)} {jax.default_backend()} device(s) are visible")
        return list(visible[:n])
    devices = list(devices)
    if not devices:
        raise InputValueError("DataParallelTrainer needs at least one device")
    return devices


def check_divisible(cfg: TrainConfig, n_devices: int) -> None:
    loop = cfg.loop
    for name, value in (("num_envs", loop.num_envs), ("batch_size", loop.batch_size)):
        if value % n_devices:
            raise InputValueError(
                f"loop.{name}={value} is not divisible by the {n_devices} devices: each device takes "
                f"{name} / {n_devices} of it; use a multiple of {n_devices}"
            )


def device_keys(key: jax.Array, n: int) -> jax.Array:
    """(n, 2): device 0 keeps `key` (so one device is the single-device run), device i > 0 `fold_in(key, i)`."""
    return jnp.stack([key] + [jax.random.fold_in(key, i) for i in range(1, n)])


def carry_specs(batched: bool = False) -> TrainCarry:
    """PartitionSpecs of a data-parallel carry (a pytree prefix of `TrainCarry`); `batched`: with a leading
    (unsharded) seed axis on every leaf but `vec_step`."""
    s = (None,) if batched else ()
    env_axis0, env_axis1, rep = P(*s, AXIS), P(*s, None, AXIS), P()
    buffer = ReplayBuffer.specs(per_entry=env_axis1, per_env=env_axis0, whole=rep)
    return TrainCarry(agent=rep, env=VecState(env=env_axis0, key=env_axis0), buffer=buffer, key=env_axis0,
                      vec_step=rep, returns=env_axis0)


def _is_spec(x) -> bool:
    return isinstance(x, P)


class DataParallelTrainer(Program):
    """The loop over `devices` (default: all of `jax.devices()`), optionally with K vmapped seeds.
    `cfg.loop.num_envs`, `batch_size` and `buffer.capacity` are global; each device holds num_envs / n envs,
    the matching buffer slice (same number of rows), and samples batch_size / n per batch. A custom
    `agent_factory` must accept `axis_name=`."""

    def __init__(self, cfg: TrainConfig, env=None, agent_factory=None, devices=None, num_seeds: int = 1,
                 base_seed: Optional[int] = None):
        self.devices = resolve_devices(devices)
        self.n_devices = n = len(self.devices)
        check_divisible(cfg, n)
        # A pmean over one device is the identity, but XLA fuses around it differently (last-bit differences in
        # the params), so with one device the collectives are left out: that run is bit-identical to `Trainer`.
        self.axis_name = AXIS if n > 1 else None
        with distributed.local_devices_first():  # the env's model on this process's device (multi-process)
            self.loop = Loop(cfg, env=env, agent_factory=agent_factory, axis_name=self.axis_name, num_shards=n)
        self.seeds = seed_list(cfg.loop.seed if base_seed is None else base_seed, num_seeds)
        self.batched = num_seeds > 1
        self.mesh = Mesh(np.asarray(self.devices), (AXIS,))
        self.local_num_envs = self.loop.num_envs
        self.batch_size = self.loop.batch_size
        self.specs = carry_specs(self.batched)
        self.shardings = jax.tree_util.tree_map(lambda s: NamedSharding(self.mesh, s), self.specs, is_leaf=_is_spec)
        self.replicated = NamedSharding(self.mesh, P())
        local_chunk = self._local_chunk
        if self.batched:
            local_chunk = jax.vmap(functools.partial(local_chunk, seed_axis=SEED_AXIS),
                                   in_axes=(seed_axes(), None, None, 0), out_axes=(seed_axes(), 0, 0),
                                   axis_name=SEED_AXIS)
        rep = self.replicated
        # The carry's shardings spelled out for jit too: XLA would give zero-size leaves (MJX's empty per-env
        # arrays, e.g. act [num_envs, 0]) a replicated output sharding, which the next call then refuses.
        self.chunk_program = jax.jit(
            shard_map(local_chunk, self.mesh, (self.specs, P(), P(), P()), (self.specs, P(), P())),
            in_shardings=(self.shardings, rep, rep, rep), out_shardings=(self.shardings, rep, rep), donate_argnums=0)
        one = carry_specs(False)
        self._local_init_fn = shard_map(self._local_init, self.mesh, (P(AXIS),), (one.env, one.buffer, one.returns))
        init = jax.vmap(self._init_one, out_axes=seed_axes()) if self.batched else self._init_one
        self._init = jax.jit(init, out_shardings=self.shardings)

    @property
    def num_devices(self) -> int:
        return self.n_devices

    def device(self):
        """This process's first device of the mesh (whose memory `check_fits` reads)."""
        me = jax.process_index()
        return next(d for d in self.devices if d.process_index == me)

    def communication(self) -> "AllReduceVolume":
        return allreduce_volume(self.loop)

    def describe(self) -> str:
        seeds = f", {self.num_runs} seeds vmapped on each" if self.batched else ""
        return (f"data parallel over {self.n_devices} {self.devices[0].platform} devices{seeds}: "
                f"{self.local_num_envs} envs, batch {self.batch_size} and {self.loop.plan.describe()} per device"
                f"{' per seed' if self.batched else ''}")

    # ------------------------------------------------------------------------------------ init
    def _local_init(self, env_key):
        # The envs (reset by the first chunk), the buffer slice and the return tracker of this device's envs.
        return self.loop.unreset_env(env_key), self.loop.replay.init(), self.loop.init_returns()

    def _init_one(self, key: jax.Array) -> TrainCarry:
        """The carry of the run started from `key`: the same keys as `Loop.init`; the agent replicated, env
        (not reset yet: `Loop.unreset_env`, with per-device keys) and buffer created sharded on device,
        per-device loop keys (`device_keys`)."""
        n = self.n_devices
        key, k_agent, k_env = self.loop.split_init_key(key)
        env, buffer, returns = self._local_init_fn(device_keys(k_env, n))
        return TrainCarry(agent=self.loop.init_agent(k_agent), env=env, buffer=buffer, key=device_keys(key, n),
                          vec_step=jnp.zeros((), jnp.int32), returns=returns)

    def init(self, seed: Optional[int] = None) -> TrainCarry:
        if seed is not None and not self.batched:
            return self._init(jax.random.PRNGKey(seed))
        return self._init(self.keys())

    def restore_template(self) -> TrainCarry:
        """The carry's shapes, dtypes and shardings, allocating nothing: the template `Checkpointer.restore`
        needs to put a restored carry back sharded (a checkpoint holds the whole, gathered carry)."""
        shapes = jax.eval_shape(self.init)
        return jax.tree_util.tree_map(
            lambda sh, sub: jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sh), sub),
            self.shardings, shapes, is_leaf=lambda x: isinstance(x, NamedSharding))

    # ----------------------------------------------------------------------------------- chunk
    def _local_chunk(self, carry: TrainCarry, do_train, do_eval, eval_key, seed_axis: Optional[str] = None):
        """One device's chunk: its envs, its buffer slice, its keys; collectives inside the agent's update and
        the loop's gathers of episode outputs and evaluation episodes."""
        carry = carry.replace(key=carry.key[0], env=carry.env.replace(key=carry.env.key[0]))
        carry, metrics, ev = self.loop.chunk(carry, do_train, do_eval, eval_key, seed_axis=seed_axis)
        carry = carry.replace(key=carry.key[None], env=carry.env.replace(key=carry.env.key[None]))
        return carry, metrics, ev


@dataclass(frozen=True)
class AllReduceVolume:
    """What a data-parallel run all-reduces over the devices (counts of float32 values, per device)."""

    actor: int
    """Actor gradient values, all-reduced (pmean) every update."""
    critics: int
    """Critic ensemble gradient values (every critic), every update."""
    alpha: int
    """Temperature gradient (1 with a learned alpha, 0 for TD3/DDPG), every update."""
    metrics: int
    """Update metrics (scalars), every update."""
    normaliser: int
    """Normaliser statistics (count, sum, M2 of D values: 2 D + 1; 0 when disabled), every vector step."""
    updates_per_step: int
    itemsize: int = 4

    @property
    def per_update(self) -> int:
        """Values all-reduced per gradient update."""
        return self.actor + self.critics + self.alpha + self.metrics

    @property
    def bytes_per_update(self) -> int:
        return self.per_update * self.itemsize

    @property
    def bytes_per_vector_step(self) -> int:
        return (self.updates_per_step * self.per_update + self.normaliser) * self.itemsize

    def describe(self) -> str:
        alpha = f" + alpha {self.alpha}" if self.alpha else ""
        norm = f" + normaliser {self.normaliser} values" if self.normaliser else ""
        return (f"all-reduce per update: {self.bytes_per_update / 1e6:.3f} MB (gradients of actor {self.actor:,} + "
                f"critics {self.critics:,}{alpha} float32 values, {self.metrics} metrics); per vector step: "
                f"{self.updates_per_step} updates{norm} = {self.bytes_per_vector_step / 1e6:.3f} MB")


def allreduce_volume(loop: Loop) -> AllReduceVolume:
    """The values `loop`'s data-parallel update all-reduces, counted from its agent's param shapes (nothing is
    allocated): the gradients of `actor_params`, `critic_params` and `log_alpha` (where the agent has one)
    and the update metrics every update; the normaliser's count, sum and M2 every vector step."""
    state = jax.eval_shape(loop.init_agent, jax.random.PRNGKey(0))

    def size(tree) -> int:
        return int(sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(tree)))

    log_alpha = getattr(state, "log_alpha", None)
    return AllReduceVolume(actor=size(state.actor_params), critics=size(state.critic_params),
                           alpha=0 if log_alpha is None else size(log_alpha), metrics=len(loop.agent.metric_shapes()),
                           normaliser=2 * loop.obs_size + 1 if loop.cfg.normalizer.enabled else 0,
                           updates_per_step=loop.cfg.loop.grad_updates_per_step)
