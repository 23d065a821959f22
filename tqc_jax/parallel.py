"""Data-parallel training over several devices (one host, or several through `jax.distributed`).

`DataParallelTrainer` is a `tqc_jax.train.Trainer` whose chunk runs under `shard_map` on a 1-D mesh
(axis "data") over the chosen devices:

* **sharded along the env axis**: the vector env state (leading axis `num_envs`) and the replay buffer
  (`[rows, num_envs, ...]`, axis 1). Device i owns envs `[i * E, (i + 1) * E)`, E = num_envs / n, and the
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

Checkpoints hold the whole carry (gathered to the host) and are restored sharded (`restore_template`); the
per-device keys have a leading device axis, so a run resumes only on as many devices as it was trained on.

Metrics: update metrics are averaged over devices; episode metrics are gathered over all envs before the
chunk summary, so the host loop (`Trainer.run`, `ChunkReport`, evaluation) is unchanged. Evaluation runs
the replicated agent (each device computes the same small eval batch).

Multi-host: call `jax.distributed.initialize` (`initialize_distributed`, the CLI's `--distributed`) before
anything else touches JAX; `jax.devices()` then lists every host's devices and the same code runs on the
global mesh (every process runs the same program). Not testable on one machine.
"""

from __future__ import annotations

from typing import Optional, Sequence, Union

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from envs import VectorEnv, VecState
from tqc_jax import buffer as rb
from tqc_jax.config import TrainConfig
from tqc_jax.normalizer import RunningNorm
from tqc_jax.train import TrainCarry, Trainer

AXIS = "data"
# Per-step outputs of `Trainer._learn` laid out (num_envs,) per step: gathered over devices before summarising.
_ENV_OUTPUTS = ("done", "episode_return", "episode_length", "is_success", "reward")


def shard_map(f, mesh: Mesh, in_specs, out_specs):
    """`jax.shard_map` (jax >= 0.6) or `jax.experimental.shard_map.shard_map`, with replication checks off:
    the agents average their gradients explicitly with `pmean`, pmap-style."""
    if hasattr(jax, "shard_map"):
        return jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)
    from jax.experimental.shard_map import shard_map as _sm  # pragma: no cover - older jax

    return _sm(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_rep=False)


def parse_devices(value: Union[int, str]) -> Union[int, str]:
    """A `--devices` value: a positive int, or "all". Raises ValueError otherwise."""
    if isinstance(value, str) and value.strip().lower() == "all":
        return "all"
    try:
        n = int(value)
    except (TypeError, ValueError):
        n = 0
    if n < 1 or isinstance(value, bool) or (isinstance(value, float) and value != n):
        raise ValueError(f"--devices must be a positive integer or 'all', got {value!r}")
    return n


def resolve_devices(devices: Union[None, int, str, Sequence] = None) -> list:
    """The devices to train on: None or "all" -> `jax.devices()`; N -> the first N; or an explicit list."""
    visible = jax.devices()
    if devices is None or isinstance(devices, (int, str)):
        n = parse_devices("all" if devices is None else devices)
        if n == "all":
            return list(visible)
        if n > len(visible):
            raise ValueError(f"--devices {n}: only {len(visible)} {jax.default_backend()} device(s) are visible")
        return list(visible[:n])
    devices = list(devices)
    if not devices:
        raise ValueError("DataParallelTrainer needs at least one device")
    return devices


def check_divisible(cfg: TrainConfig, n_devices: int) -> None:
    loop = cfg.loop
    for name, value in (("num_envs", loop.num_envs), ("batch_size", loop.batch_size)):
        if value % n_devices:
            raise ValueError(
                f"loop.{name}={value} is not divisible by the {n_devices} devices: each device takes "
                f"{name} / {n_devices} of it; use a multiple of {n_devices}"
            )


def _put(x, sharding: NamedSharding):
    """Places a host-identical value with `sharding` (also across processes)."""
    if jax.process_count() == 1:
        return jax.device_put(x, sharding)
    x = np.asarray(x)  # pragma: no cover - multi-host only
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def device_keys(key: jax.Array, n: int) -> jax.Array:
    """(n, 2): device 0 keeps `key` (so one device is the single-device run), device i > 0 `fold_in(key, i)`."""
    return jnp.stack([key] + [jax.random.fold_in(key, i) for i in range(1, n)])


def carry_specs() -> TrainCarry:
    """PartitionSpecs of a data-parallel carry (a pytree prefix of `TrainCarry`)."""
    env_axis0, env_axis1, rep = P(AXIS), P(None, AXIS), P()
    buffer = rb.BufferState(data=env_axis1, episode_id=env_axis1, episode_start=env_axis1, episode_end=env_axis1,
                            current_episode=env_axis0, current_start=env_axis0, insert_count=rep)
    return TrainCarry(agent=rep, env=VecState(env=env_axis0, key=env_axis0), buffer=buffer, key=env_axis0,
                      vec_step=rep)


def _is_spec(x) -> bool:
    return isinstance(x, P)


class DataParallelTrainer(Trainer):
    """`Trainer` over `devices` (default: all of `jax.devices()`). `cfg.loop.num_envs`, `batch_size` and
    `buffer.capacity` are global; each device holds num_envs / n envs, the matching buffer slice (same
    number of rows), and samples batch_size / n per batch. A custom `agent_factory` must accept
    `axis_name=`. `run`, `env_steps`, `evaluate` and the metrics are `Trainer`'s."""

    def __init__(self, cfg: TrainConfig, env=None, agent_factory=None, devices=None):
        self.devices = resolve_devices(devices)
        self.n_devices = n = len(self.devices)
        check_divisible(cfg, n)
        if agent_factory is None:
            from tqc_jax.baselines import agent_class

            agent_factory = agent_class(cfg.algo)
        base_factory = agent_factory
        # A pmean over one device is the identity, but XLA fuses around it differently (last-bit differences in
        # the params), so with one device the collectives are left out: that run is bit-identical to `Trainer`.
        axis = AXIS if n > 1 else None
        super().__init__(cfg, env=env, agent_factory=lambda c, o, a: base_factory(c, o, a, axis_name=axis))
        loop = cfg.loop
        self.axis_name = axis
        self.mesh = Mesh(np.asarray(self.devices), (AXIS,))
        self.local_num_envs = loop.num_envs // n
        self.batch_size = loop.batch_size // n
        self.vec_env = VectorEnv(self.env, self.local_num_envs, cfg.episode_length)
        self.global_plan = self.plan
        # Per device: the same rows as the single-device buffer, over this device's envs.
        self.plan = rb.plan(self.global_plan.rows * self.local_num_envs, self.local_num_envs, self.obs_example,
                            self.action_size)
        self.specs = carry_specs()
        self.shardings = jax.tree_util.tree_map(lambda s: NamedSharding(self.mesh, s), self.specs, is_leaf=_is_spec)
        self.replicated = NamedSharding(self.mesh, P())
        self.chunk = jax.jit(shard_map(self._local_chunk, self.mesh, (self.specs,), (self.specs, P())),
                             donate_argnums=0)
        self._local_init_fn = jax.jit(
            shard_map(self._local_init, self.mesh, (P(AXIS),), (self.specs.env, self.specs.buffer)))
        self.evaluate = jax.jit(self._evaluate)

    def describe(self) -> str:
        return (f"data parallel over {self.n_devices} {self.devices[0].platform} devices: "
                f"{self.local_num_envs} envs, batch {self.batch_size} and {self.plan.describe()} per device")

    # ------------------------------------------------------------------------------------ init
    def _local_init(self, env_key):
        env = self.vec_env.reset(env_key[0])
        buffer = rb.init(self.plan, self.obs_example, self.action_size)
        return env.replace(key=env.key[None]), buffer

    def init(self, seed: Optional[int] = None, check_memory: bool = False) -> TrainCarry:
        """Like `Trainer.init`: the same keys; the agent replicated, env and buffer created sharded on device."""
        seed = self.cfg.loop.seed if seed is None else seed
        if check_memory:
            rb.check_fits(self.plan, self.cfg.buffer.max_memory_fraction, self.devices[0])
        key = jax.random.PRNGKey(seed)
        key, k_agent, k_env = jax.random.split(key, 3)
        ncfg = self.cfg.normalizer
        norm = RunningNorm.create(self.obs_size, ncfg.clip, ncfg.eps, ncfg.enabled)
        agent = _put(self.agent.init(k_agent, norm), self.replicated)
        keys_sharding = NamedSharding(self.mesh, P(AXIS))
        env, buffer = self._local_init_fn(_put(device_keys(k_env, self.n_devices), keys_sharding))
        return TrainCarry(agent=agent, env=env, buffer=buffer, key=_put(device_keys(key, self.n_devices), keys_sharding),
                          vec_step=_put(jnp.zeros((), jnp.int32), self.replicated))

    def restore_template(self) -> TrainCarry:
        """The carry's shapes, dtypes and shardings, allocating nothing: the template `Checkpointer.restore`
        needs to put a restored carry back sharded (a checkpoint holds the whole, gathered carry)."""
        shapes = jax.eval_shape(self.init)
        return jax.tree_util.tree_map(
            lambda sh, sub: jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sh), sub),
            self.shardings, shapes, is_leaf=lambda x: isinstance(x, NamedSharding))

    # ----------------------------------------------------------------------------------- chunk
    def _local_chunk(self, carry: TrainCarry):
        """One device's chunk: its envs, its buffer slice, its keys; collectives inside the agent's update."""
        carry = carry.replace(key=carry.key[0], env=carry.env.replace(key=carry.env.key[0]))
        carry, out = jax.lax.scan(self._iteration, carry, None, length=self.cfg.loop.steps_per_chunk)
        out = dict(out)
        for k in _ENV_OUTPUTS:  # (steps, local envs) -> (steps, all envs), in global env order
            out[k] = jax.lax.all_gather(out[k], AXIS, axis=1, tiled=True)
        metrics = self.summarize(out)
        carry = carry.replace(key=carry.key[None], env=carry.env.replace(key=carry.env.key[None]))
        return carry, metrics


def initialize_distributed(coordinator_address: Optional[str] = None, num_processes: Optional[int] = None,
                           process_id: Optional[int] = None) -> None:
    """`jax.distributed.initialize` with the given settings; those left None come from the cluster environment
    (SLURM, Open MPI, Kubernetes/GKE, ...) as jax detects it. Must run before anything uses a JAX backend."""
    if num_processes is not None and num_processes < 1:
        raise ValueError(f"--num-processes must be a positive integer, got {num_processes}")
    if process_id is not None and (process_id < 0 or (num_processes is not None and process_id >= num_processes)):
        raise ValueError(f"--process-id must be in [0, {num_processes}), got {process_id}"
                         if num_processes is not None else f"--process-id must be non-negative, got {process_id}")
    kwargs = {k: v for k, v in (("coordinator_address", coordinator_address), ("num_processes", num_processes),
                                ("process_id", process_id)) if v is not None}
    jax.distributed.initialize(**kwargs)
