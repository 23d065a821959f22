"""Typed, frozen configuration, one dataclass per concern. `tyro` parses them in the scripts.

Every field is used by the code; invalid values raise `ConfigError` naming the field and the value.
`TrainConfig.algo` names an algorithm of `tqc_jax.agents.registry`, whose entry gives the class `agent`
must be; the built-in algorithms' configs are defined here (TQCConfig, SACConfig, TD3Config, DDPGConfig).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Literal, Optional, Tuple

from tqc_jax.agents import registry
from tqc_jax.core.options import ACTIVATIONS, COMPUTE_DTYPES, TRUNCATIONS, Activation, ComputeDtype, Truncation
from tqc_platform.errors import InputError



MAX_SEED = 2**32 - 1
"""The largest seed: jax's PRNGKey keeps only a seed's low 32 bits (without jax_enable_x64), so seeds s and
s + 2**32 would train the same run, and seeds of 2**63 or more overflow."""


class ConfigError(InputError):
    """An invalid configuration value. The message names the field and the value.

    Deliberately not a ValueError: the CLI reports it as one line itself (tyro would turn a ValueError
    raised while it builds the config into a multi-line box)."""


def _positive_int(obj, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
            raise ConfigError(f"{type(obj).__name__}.{n} must be a positive integer, got {v!r}")


def _nonneg_int(obj, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise ConfigError(f"{type(obj).__name__}.{n} must be a non-negative integer, got {v!r}")


def _positive_float(obj, *names: str) -> None:
    for n in names:
        v = getattr(obj, n)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
            raise ConfigError(f"{type(obj).__name__}.{n} must be a positive finite number, got {v!r}")


def _in_range(obj, name: str, lo: float, hi: float, lo_open=False, hi_open=False) -> None:
    v = getattr(obj, name)
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    ok = ok and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        lb, rb = ("(" if lo_open else "["), (")" if hi_open else "]")
        raise ConfigError(f"{type(obj).__name__}.{name} must be in {lb}{lo}, {hi}{rb}, got {v!r}")


def _hidden(obj, name: str) -> None:
    v = getattr(obj, name)
    if not isinstance(v, tuple) or not v or any(not isinstance(h, int) or isinstance(h, bool) or h <= 0 for h in v):
        raise ConfigError(f"{type(obj).__name__}.{name} must be a non-empty tuple of positive layer widths, got {v!r}")


def _check_common(cfg) -> None:
    _hidden(cfg, "actor_hidden")
    _hidden(cfg, "critic_hidden")
    if cfg.activation not in ACTIVATIONS:
        raise ConfigError(f"{type(cfg).__name__}.activation must be one of {', '.join(ACTIVATIONS)}; got {cfg.activation!r}")
    if cfg.compute_dtype not in COMPUTE_DTYPES:
        raise ConfigError(f"{type(cfg).__name__}.compute_dtype must be one of {', '.join(COMPUTE_DTYPES)}; "
                          f"got {cfg.compute_dtype!r}")
    _positive_float(cfg, "actor_lr", "critic_lr")
    _in_range(cfg, "gamma", 0.0, 1.0)
    _in_range(cfg, "tau", 0.0, 1.0, lo_open=True)


def _check_gaussian_actor(cfg) -> None:
    """The temperature and log-std fields shared by the tanh-Gaussian agents (TQC, SAC)."""
    name = type(cfg).__name__
    _positive_float(cfg, "alpha_lr", "init_alpha")
    if cfg.target_entropy is not None and not math.isfinite(cfg.target_entropy):
        raise ConfigError(f"{name}.target_entropy must be finite or None, got {cfg.target_entropy!r}")
    if not cfg.log_std_min < cfg.log_std_max:
        raise ConfigError(f"{name}.log_std_min ({cfg.log_std_min}) must be smaller than log_std_max ({cfg.log_std_max})")


@dataclass(frozen=True)
class AgentCommon:
    """The fields every agent has: networks, learning rates, discount and target rate."""

    actor_hidden: Tuple[int, ...] = (256, 256)
    critic_hidden: Tuple[int, ...] = (256, 256)
    activation: Activation = "relu"
    critic_layer_norm: bool = False
    """LayerNorm after each critic hidden layer (helps at large batch / high update ratios)."""
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    """Polyak rate of the target critics."""
    compute_dtype: ComputeDtype = "float32"
    """The networks' matmuls and activations: float32, or bfloat16 with float32 params (flax dtype /
    param_dtype); network outputs are cast back to float32, so losses, targets and optimiser steps stay float32."""

    def __post_init__(self):
        _check_common(self)


@dataclass(frozen=True)
class GaussianActorCommon(AgentCommon):
    """The temperature and log-std fields of the tanh-Gaussian agents (TQC, SAC)."""

    alpha_lr: float = 3e-4
    init_alpha: float = 1.0
    target_entropy: Optional[float] = None
    """Entropy target of the temperature loss; None means -dim(A)."""
    log_std_min: float = -20.0
    log_std_max: float = 2.0

    def __post_init__(self):
        super().__post_init__()
        _check_gaussian_actor(self)


@dataclass(frozen=True)
class TQCConfig(GaussianActorCommon):
    """The TQC agent: networks, losses and optimisers."""

    n_quantiles: int = 25
    """N: atoms per critic."""
    n_critics: int = 3
    """N_c: critics in the ensemble."""
    drop_per_critic: int = 2
    """d: the largest d * N_c atoms of the pooled target are dropped."""
    actor_drop_per_critic: int = 0
    """Atoms per critic dropped from the actor's Q estimate (0 = mean of all atoms, the authors' code)."""
    risk_alpha: float = 1.0
    """CVaR level of the actor's objective, in (0, 1]: the actor maximises the mean of the lowest risk_alpha
    fraction of the current critics' pooled atoms (`losses.cvar`) instead of their mean (risk-averse; the
    entropy term is unchanged). 1.0 = the mean, the authors' code, bit-identical to it. Values below 1 need
    actor_drop_per_critic = 0 (both select which atoms the actor sees)."""
    kappa: float = 1.0
    """Huber threshold of the quantile loss."""
    truncation: Truncation = "sort"
    """How the largest atoms are dropped (target and, with actor_drop_per_critic, actor): "sort" sorts the
    pooled atoms and slices; "top_k" takes the smallest with jax.lax.top_k of the negated atoms (same values)."""

    def __post_init__(self):
        _positive_int(self, "n_quantiles", "n_critics")
        _nonneg_int(self, "drop_per_critic", "actor_drop_per_critic")
        for name in ("drop_per_critic", "actor_drop_per_critic"):
            if getattr(self, name) >= self.n_quantiles:
                raise ConfigError(
                    f"TQCConfig.{name} must be smaller than n_quantiles={self.n_quantiles}, got {getattr(self, name)}"
                )
        if self.truncation not in TRUNCATIONS:
            raise ConfigError(f"TQCConfig.truncation must be one of {', '.join(TRUNCATIONS)}; got {self.truncation!r}")
        super().__post_init__()
        _positive_float(self, "kappa")
        _in_range(self, "risk_alpha", 0.0, 1.0, lo_open=True)
        if self.risk_alpha != 1.0 and self.actor_drop_per_critic:
            raise ConfigError(f"TQCConfig.risk_alpha={self.risk_alpha} < 1 does not combine with actor_drop_per_critic="
                              f"{self.actor_drop_per_critic}; set one of them (risk_alpha 1 or actor_drop_per_critic 0)")


@dataclass(frozen=True)
class SACConfig(GaussianActorCommon):
    """SAC: twin (or N) scalar critics, clipped double-Q (min) target, automatic temperature."""

    n_critics: int = 2

    def __post_init__(self):
        _positive_int(self, "n_critics")
        super().__post_init__()


@dataclass(frozen=True)
class DeterministicActorCommon(AgentCommon):
    """The exploration noise of the deterministic-actor agents (TD3, DDPG)."""

    exploration_noise: float = 0.1
    """Std of the Gaussian noise added to actions while collecting data."""
    log_std_min = -20.0  # not fields: the exported actor's unused log-std head is bounded like TQC's
    log_std_max = 2.0

    def __post_init__(self):
        super().__post_init__()
        _in_range(self, "exploration_noise", 0.0, 10.0)


@dataclass(frozen=True)
class DDPGConfig(DeterministicActorCommon):
    """DDPG: deterministic actor, one scalar critic, Gaussian exploration noise, Polyak targets."""


@dataclass(frozen=True)
class TD3Config(DeterministicActorCommon):
    """TD3: deterministic actor, twin critics with a min target, target policy smoothing, delayed actor."""

    n_critics: int = 2
    target_noise: float = 0.2
    """Std of the target policy smoothing noise."""
    target_noise_clip: float = 0.5
    policy_delay: int = 2
    """The actor and the targets are updated every policy_delay critic updates."""

    def __post_init__(self):
        _positive_int(self, "n_critics", "policy_delay")
        super().__post_init__()
        for name in ("target_noise", "target_noise_clip"):
            _in_range(self, name, 0.0, 10.0)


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
        _positive_int(self, "capacity", "n_step")
        _in_range(self, "max_memory_fraction", 0.0, 1.0, lo_open=True)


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
        _nonneg_int(self, "n_sampled_goal")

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
        _positive_float(self, "clip", "eps")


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
        _positive_int(self, "num_envs", "total_steps", "batch_size", "grad_updates_per_step", "steps_per_chunk", "num_eval_envs")
        _nonneg_int(self, "learning_starts", "eval_every")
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
        _nonneg_int(self, "every")
        _positive_int(self, "keep")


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

    def __post_init__(self):
        if self.episode_length is not None:
            _positive_int(self, "episode_length")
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
