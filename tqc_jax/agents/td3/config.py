"""The configs of TD3 and DDPG (JAX-free)."""

from __future__ import annotations

from dataclasses import dataclass

from tqc_jax.agents.config_base import DeterministicActorCommon, in_range, positive_int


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
        positive_int(self, "n_critics", "policy_delay")
        super().__post_init__()
        for name in ("target_noise", "target_noise_clip"):
            in_range(self, name, 0.0, 10.0)
