"""SAC's config (JAX-free)."""

from __future__ import annotations

from dataclasses import dataclass

from tqc_jax.agents.config_base import GaussianActorCommon, positive_int


@dataclass(frozen=True)
class SACConfig(GaussianActorCommon):
    """SAC: twin (or N) scalar critics, clipped double-Q (min) target, automatic temperature."""

    n_critics: int = 2

    def __post_init__(self):
        positive_int(self, "n_critics")
        super().__post_init__()
