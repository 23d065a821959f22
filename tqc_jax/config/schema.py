"""Typed, frozen configuration, one dataclass per concern. `tyro` parses them in the scripts.

Every field is used by the code; invalid values raise `ConfigError` naming the field and the value.
`TrainConfig.algo` names an algorithm of `tqc_jax.agents.registry`, whose entry gives the class `agent`
must be. Each built-in algorithm's config lives in its agent's folder (`tqc_jax.agents.tqc.config.TQCConfig`,
`sac.config.SACConfig`, `td3.config.TD3Config` / `DDPGConfig`), their bases and the validators in
`tqc_jax.agents.config_base`; `tqc_jax.config` re-exports them all.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal, Optional, get_args

from tqc_jax.agents import registry
from tqc_jax.agents.config_base import AgentCommon, ConfigError, in_range, nonneg_int, positive_float, positive_int
from tqc_jax.agents.tqc.config import TQCConfig

Physics = Literal["default", "playground", "cheap"]
"""The MJX solver options of hopper, walker2d and halfcheetah (`envs.locomotion.PHYSICS`, which a test holds equal)."""

MAX_SEED = 2**32 - 1
"""The largest seed: jax's PRNGKey keeps only a seed's low 32 bits (without jax_enable_x64), so seeds s and
s + 2**32 would train the same run, and seeds of 2**63 or more overflow."""


def algo_config_class(algo: str, what: str = "algo") -> type:
    """The config class of registered algorithm `algo`; `ConfigError` (naming `what`) if there is none."""
    try:
        return registry.config_class(algo)
    except registry.UnknownAlgoError:
        raise ConfigError(f"{what} must be one of {', '.join(registry.names())}, got {algo!r}") from None


def agent_config_for(algo: str, like: Optional[AgentCommon] = None) -> AgentCommon:
    """The default config of `algo`, taking the fields it shares with `like` (network sizes, activation,
    learning rates, gamma, tau, ...) so that a preset tuned for TQC gives comparable baselines."""
    cls = algo_config_class(algo)
    if like is None:
        return cls()
    if isinstance(like, cls):
        return like
    names = {f.name for f in dataclasses.fields(cls)} & {f.name for f in dataclasses.fields(like)}
    names.discard("n_critics")  # the baselines' critic counts are part of their definition
    return cls(**{n: getattr(like, n) for n in names})


@dataclass(frozen=True)
class BufferConfig:
    """The replay buffer."""

    capacity: int = 1_000_000
    """Transitions kept, over all envs (rounded down to a multiple of num_envs)."""
    max_memory_fraction: float = 0.5
    """Refuse to allocate a buffer larger than this fraction of the device memory that is free."""
    n_step: int = 1
    """n-step returns: a sampled transition's critic target sums the rewards of up to n steps of its episode
    (stopping at the episode's end or the newest stored step; HER's recomputed for a relabelled goal) and
    bootstraps with gamma**k, k the steps taken (no bootstrap after a termination). 1: one-step targets."""

    def __post_init__(self):
        positive_int(self, "capacity", "n_step")
        in_range(self, "max_memory_fraction", 0.0, 1.0, lo_open=True)


@dataclass(frozen=True)
class HerConfig:
    """Hindsight experience replay (goal-conditioned envs only)."""

    strategy: Literal["future", "final", "episode", "none"] = "future"
    n_sampled_goal: int = 4
    """k: a fraction k / (k + 1) of every batch gets a relabeled goal."""
    episodes: Literal["all", "finished"] = "all"
    """Which stored entries batches are drawn from: all (an entry of a still-running episode is relabeled with
    the newest step as that episode's end), or only those of finished episodes (SB3's HER buffer)."""

    def __post_init__(self):
        if self.strategy not in ("future", "final", "episode", "none"):
            raise ConfigError(f"HerConfig.strategy must be one of future, final, episode, none; got {self.strategy!r}")
        if self.episodes not in ("all", "finished"):
            raise ConfigError(f"HerConfig.episodes must be all or finished; got {self.episodes!r}")
        nonneg_int(self, "n_sampled_goal")

    @property
    def relabel_fraction(self) -> float:
        return 0.0 if self.strategy == "none" else self.n_sampled_goal / (self.n_sampled_goal + 1)


@dataclass(frozen=True)
class NormalizerConfig:
    """Running mean/std normalisation of the policy and critic inputs (observation and goal)."""

    enabled: bool = False
    clip: float = 5.0
    """Normalised inputs are clipped to [-clip, clip]."""
    eps: float = 1e-2
    """Floor of the standard deviation (HER baselines use 1e-2)."""

    def __post_init__(self):
        positive_float(self, "clip", "eps")


@dataclass(frozen=True)
class LoopConfig:
    """The on-device training loop."""

    num_envs: int = 16
    total_steps: int = 40_000
    """Environment steps (transitions, summed over envs) to train for."""
    learning_starts: int = 1_000
    """Environment steps with uniform random actions before the first update."""
    batch_size: int = 256
    grad_updates_per_step: int = 16
    """G: gradient updates after every vector env step (each step adds num_envs transitions)."""
    steps_per_chunk: int = 250
    """K: vector env steps per jitted chunk (its evaluation, when due, inside); the host only acts between chunks."""
    eval_every: int = 10_000
    """Environment steps between evaluations (rounded up to whole chunks); 0 disables periodic eval."""
    num_eval_envs: int = 16
    """Episodes per evaluation (one per eval env, deterministic policy)."""
    seed: int = 0

    def __post_init__(self):
        positive_int(self, "num_envs", "total_steps", "batch_size", "grad_updates_per_step", "steps_per_chunk", "num_eval_envs")
        nonneg_int(self, "learning_starts", "eval_every")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or not 0 <= self.seed <= MAX_SEED:
            raise ConfigError(f"LoopConfig.seed must be an integer in [0, {MAX_SEED}] (jax keys hold 32 bits of "
                              f"it), got {self.seed!r}")


@dataclass(frozen=True)
class CheckpointConfig:
    """Checkpoints of the full training state."""

    every: int = 0
    """Environment steps between checkpoints (0: only at the end). Rounded up to whole chunks."""
    keep: int = 3
    """How many of the newest checkpoints to keep."""
    save_buffer: bool = True
    """Include the replay buffer, so that a resumed run continues exactly as an uninterrupted one (on the
    host-env path, where the Gymnasium simulators are not saved, with new episodes: `tqc_jax.training.host_loop`)."""

    def __post_init__(self):
        nonneg_int(self, "every")
        positive_int(self, "keep")


@dataclass(frozen=True)
class LogConfig:
    """Where metrics go."""

    tensorboard: bool = True
    wandb_project: Optional[str] = None
    """Also log to this Weights & Biases project (needs `pip install wandb`)."""
    progress_bar: bool = True
    export_policy: bool = True
    """Write the final actor to RUN_DIR/policy (see `tqc_jax.load_policy`)."""


@dataclass(frozen=True)
class TrainConfig:
    """Everything one training run needs."""

    env: str = "inverted_pendulum"
    algo: str = "tqc"
    """A registered algorithm (`tqc_jax.agents.registry.names()`)."""
    agent: AgentCommon = field(default_factory=TQCConfig)
    """The algorithm's config: an instance of its registry entry's config class."""
    buffer: BufferConfig = field(default_factory=BufferConfig)
    her: HerConfig = field(default_factory=HerConfig)
    normalizer: NormalizerConfig = field(default_factory=NormalizerConfig)
    loop: LoopConfig = field(default_factory=LoopConfig)
    episode_length: Optional[int] = None
    """Time limit override; None uses the env's own."""
    physics: Physics = "default"
    """MJX solver options of hopper, walker2d and halfcheetah (envs/locomotion.py, docs/ENV_LOCOMOTION.md); the
    timestep and frames per env step never change. default: Brax's (Newton, 4 iterations, 50 line-search iterations,
    Euler damping on); playground: MuJoCo Playground's per-task values, Euler damping off (hopper 4 iterations and 10
    line-search, walker2d 2 and 5, halfcheetah 4 and 8); cheap: Brax's ant choice (1 iteration, 4 line-search, Euler
    damping off). Other envs: default only."""

    def __post_init__(self):
        if self.episode_length is not None:
            positive_int(self, "episode_length")
        if self.physics not in get_args(Physics):
            raise ConfigError(f"TrainConfig.physics must be one of {', '.join(get_args(Physics))}, got {self.physics!r}")
        cls = algo_config_class(self.algo, "TrainConfig.algo")
        if not isinstance(self.agent, cls):
            raise ConfigError(
                f"TrainConfig.agent is a {type(self.agent).__name__} but algo={self.algo!r} needs a {cls.__name__}"
            )
        loop, capacity = self.loop, self.buffer.capacity
        stored = capacity - capacity % loop.num_envs  # the buffer keeps whole vector steps
        if loop.batch_size > stored:
            raise ConfigError(f"loop.batch_size={loop.batch_size} is larger than the replay buffer "
                              f"(buffer.capacity={capacity} holds {stored} transitions of {loop.num_envs} envs): every "
                              "batch would draw the same transitions several times; lower --loop.batch-size or raise "
                              "--buffer.capacity")

    def replace(self, **changes) -> "TrainConfig":
        return dataclasses.replace(self, **changes)


def to_dict(cfg) -> dict:
    return dataclasses.asdict(cfg)


def from_dict(d: dict) -> TrainConfig:
    """Inverse of `to_dict` (for checkpoints and exported policies)."""
    sub = {
        "agent": algo_config_class(d.get("algo", "tqc"), "the stored config's algo"),
        "buffer": BufferConfig,
        "her": HerConfig,
        "normalizer": NormalizerConfig,
        "loop": LoopConfig,
    }
    kwargs = {}
    for k, v in d.items():
        if k in sub:
            cls = sub[k]
            fields = {f.name: f for f in dataclasses.fields(cls)}
            vv = {}
            for fk, fv in v.items():
                if fk not in fields:
                    raise ConfigError(f"unknown field {k}.{fk} in stored config")
                vv[fk] = tuple(fv) if isinstance(fv, list) else fv
            kwargs[k] = cls(**vv)
        else:
            kwargs[k] = v
    return TrainConfig(**kwargs)
