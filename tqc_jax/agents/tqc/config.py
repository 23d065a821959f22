"""TQC's config (JAX-free): atoms, critics, the truncation and the actor's objective."""

from __future__ import annotations

from dataclasses import dataclass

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
