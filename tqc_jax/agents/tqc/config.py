"""TQC's config (JAX-free): atoms, critics, the truncation (fixed, or adapted during training) and the actor's
objective."""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Optional

from tqc_jax.agents.config_base import ConfigError, GaussianActorCommon, in_range, nonneg_int, positive_float, positive_int
from tqc_jax.core.options import TRUNCATIONS, Truncation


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
    adaptive_drop: bool = False
    """Adapt d during training (Dorka et al.'s adaptively calibrated critics, ACC, for TQC;
    `tqc_jax.agents.tqc.adaptive`): a continuous d in [0, drop_max], raised when the critics' Q exceeds the
    discounted Monte-Carlo returns of the training episodes' own state-action pairs and lowered when it falls
    short; the target drops C d of the sorted pooled atoms (the last one fractionally). Off: d = drop_per_critic,
    fixed, the unchanged code path. The drop_* fields below are read only when this is on."""
    drop_init: Optional[float] = None
    """The adaptive d's initial value; None: drop_per_critic. (ACC: 2.5.)"""
    drop_max: float = 5.0
    """The adaptive d's upper bound, below n_quantiles (ACC: 5)."""
    drop_lr: float = 0.1
    """The adaptive d's step size per update of d (ACC: 0.1)."""
    drop_gap_rate: float = 0.05
    """The rate of the running mean of |mean(Q - G)| that normalises the gap, in (0, 1] (ACC: 0.05)."""
    drop_every: int = 1000
    """Env steps (all envs together) between two updates of d (ACC: 1000)."""
    drop_horizon: int = 300
    """Rewards summed per tracked pair before the rest is bootstrapped from the critics (gamma^300 = 0.049 at
    gamma 0.99); a pair whose episode ends sooner ends there. At least the episode length: whole episodes (ACC)."""
    drop_pairs: int = 8
    """Pairs tracked at once per env (one starts every ceil(drop_horizon / drop_pairs) episode steps)."""

    def __post_init__(self):
        positive_int(self, "n_quantiles", "n_critics")
        nonneg_int(self, "drop_per_critic", "actor_drop_per_critic")
        for name in ("drop_per_critic", "actor_drop_per_critic"):
            if getattr(self, name) >= self.n_quantiles:
                raise ConfigError(
                    f"TQCConfig.{name} must be smaller than n_quantiles={self.n_quantiles}, got {getattr(self, name)}"
                )
        if self.truncation not in TRUNCATIONS:
            raise ConfigError(f"TQCConfig.truncation must be one of {', '.join(TRUNCATIONS)}; got {self.truncation!r}")
        super().__post_init__()
        positive_float(self, "kappa")
        in_range(self, "risk_alpha", 0.0, 1.0, lo_open=True)
        if self.risk_alpha != 1.0 and self.actor_drop_per_critic:
            raise ConfigError(f"TQCConfig.risk_alpha={self.risk_alpha} < 1 does not combine with actor_drop_per_critic="
                              f"{self.actor_drop_per_critic}; set one of them (risk_alpha 1 or actor_drop_per_critic 0)")
        check_adaptive_drop(self)


ADAPTIVE_FIELDS = ("drop_init", "drop_max", "drop_lr", "drop_gap_rate", "drop_every", "drop_horizon", "drop_pairs")


def check_adaptive_drop(cfg: TQCConfig) -> None:
    """The adaptive d's fields: set only with adaptive_drop, each in its range."""
    if not isinstance(cfg.adaptive_drop, bool):
        raise ConfigError(f"TQCConfig.adaptive_drop must be true or false, got {cfg.adaptive_drop!r}")
    if not cfg.adaptive_drop:
        defaults = {f.name: f.default for f in fields(cfg)}
        for name in ADAPTIVE_FIELDS:
            if getattr(cfg, name) != defaults[name]:
                raise ConfigError(f"TQCConfig.{name}={getattr(cfg, name)!r} is read only with adaptive_drop=True")
        return
    in_range(cfg, "drop_max", 0.0, cfg.n_quantiles, hi_open=True)
    if cfg.drop_init is not None:
        in_range(cfg, "drop_init", 0.0, cfg.drop_max)
    elif cfg.drop_per_critic > cfg.drop_max:
        raise ConfigError(f"TQCConfig.drop_per_critic={cfg.drop_per_critic} (the adaptive d's initial value) exceeds "
                          f"drop_max={cfg.drop_max}; lower it or set drop_init")
    if cfg.truncation != "sort" and not cfg.actor_drop_per_critic:
        raise ConfigError(f"TQCConfig.truncation={cfg.truncation!r} is unused with adaptive_drop=True (its target "
                          f"weights the sorted pooled atoms) and actor_drop_per_critic=0; leave it 'sort'")
    positive_float(cfg, "drop_lr")
    in_range(cfg, "drop_gap_rate", 0.0, 1.0, lo_open=True)
    positive_int(cfg, "drop_every", "drop_horizon", "drop_pairs")
    if cfg.drop_pairs > cfg.drop_horizon:
        raise ConfigError(f"TQCConfig.drop_pairs={cfg.drop_pairs} exceeds drop_horizon={cfg.drop_horizon}: at most "
                          f"one pair starts per episode step")
