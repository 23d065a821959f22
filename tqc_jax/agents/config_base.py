"""What every agent's config shares, JAX-free: `ConfigError`, the field validators, and the bases
`AgentCommon` (networks, learning rates, gamma, tau), `GaussianActorCommon` (the temperature and log-std of
TQC and SAC) and `DeterministicActorCommon` (the exploration noise of TD3 and DDPG).

Each built-in agent's own config derives from one of them in its folder (`tqc_jax.agents.tqc.config`, ...);
`tqc_jax.config` re-exports all of them. Plain Python: imports only `tqc_jax.core.options` and `tqc_platform`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Tuple

from tqc_jax.core.options import ACTIVATIONS, COMPUTE_DTYPES, Activation, ComputeDtype
from tqc_platform.errors import InputError


class ConfigError(InputError):
    """An invalid configuration value. The message names the field and the value.

    Deliberately not a ValueError: the CLI reports it as one line itself (tyro would turn a ValueError
    raised while it builds the config into a multi-line box)."""


def positive_int(obj, *names: str) -> None:
    """`ConfigError` unless every field `names` of `obj` is a positive int (not a bool)."""
    for n in names:
        v = getattr(obj, n)
        if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
            raise ConfigError(f"{type(obj).__name__}.{n} must be a positive integer, got {v!r}")


def nonneg_int(obj, *names: str) -> None:
    """`ConfigError` unless every field `names` of `obj` is a non-negative int (not a bool)."""
    for n in names:
        v = getattr(obj, n)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise ConfigError(f"{type(obj).__name__}.{n} must be a non-negative integer, got {v!r}")


def positive_float(obj, *names: str) -> None:
    """`ConfigError` unless every field `names` of `obj` is a positive finite number."""
    for n in names:
        v = getattr(obj, n)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
            raise ConfigError(f"{type(obj).__name__}.{n} must be a positive finite number, got {v!r}")


def in_range(obj, name: str, lo: float, hi: float, lo_open=False, hi_open=False) -> None:
    """`ConfigError` unless field `name` of `obj` is a finite number in [lo, hi] (open ends as asked)."""
    v = getattr(obj, name)
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    ok = ok and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        lb, rb = ("(" if lo_open else "["), (")" if hi_open else "]")
        raise ConfigError(f"{type(obj).__name__}.{name} must be in {lb}{lo}, {hi}{rb}, got {v!r}")


def hidden_widths(obj, name: str) -> None:
    """`ConfigError` unless field `name` of `obj` is a non-empty tuple of positive layer widths."""
    v = getattr(obj, name)
    if not isinstance(v, tuple) or not v or any(not isinstance(h, int) or isinstance(h, bool) or h <= 0 for h in v):
        raise ConfigError(f"{type(obj).__name__}.{name} must be a non-empty tuple of positive layer widths, got {v!r}")


def check_common(cfg) -> None:
    """The fields of `AgentCommon`."""
    hidden_widths(cfg, "actor_hidden")
    hidden_widths(cfg, "critic_hidden")
    if cfg.activation not in ACTIVATIONS:
        raise ConfigError(f"{type(cfg).__name__}.activation must be one of {', '.join(ACTIVATIONS)}; got {cfg.activation!r}")
    if cfg.compute_dtype not in COMPUTE_DTYPES:
        raise ConfigError(f"{type(cfg).__name__}.compute_dtype must be one of {', '.join(COMPUTE_DTYPES)}; "
                          f"got {cfg.compute_dtype!r}")
    positive_float(cfg, "actor_lr", "critic_lr")
    in_range(cfg, "gamma", 0.0, 1.0)
    in_range(cfg, "tau", 0.0, 1.0, lo_open=True)


def check_gaussian_actor(cfg) -> None:
    """The temperature and log-std fields shared by the tanh-Gaussian agents (TQC, SAC)."""
    name = type(cfg).__name__
    positive_float(cfg, "alpha_lr", "init_alpha")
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
        check_common(self)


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
        check_gaussian_actor(self)


@dataclass(frozen=True)
class DeterministicActorCommon(AgentCommon):
    """The exploration noise of the deterministic-actor agents (TD3, DDPG)."""

    exploration_noise: float = 0.1
    """Std of the Gaussian noise added to actions while collecting data."""
    log_std_min = -20.0  # not fields: the exported actor's unused log-std head is bounded like TQC's
    log_std_max = 2.0

    def __post_init__(self):
        super().__post_init__()
        in_range(self, "exploration_noise", 0.0, 10.0)
