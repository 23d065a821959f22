"""Tuned starting configurations per env. `--env NAME` picks one; every field can still be overridden.

Each preset records why it departs from the brief's defaults (`TQCConfig()`/`LoopConfig()`).
"""

from __future__ import annotations

import dataclasses

from tqc_jax.config import HerConfig, LoopConfig, NormalizerConfig, TQCConfig, TrainConfig

# Locomotion on a GPU: thousands of envs, big batches, few updates per collected transition
# (FastTD3/PQL lessons in shared/anchors.md). Paper setting for the networks is 256x256 here.
_LOCOMOTION = TrainConfig(
    agent=TQCConfig(),
    normalizer=NormalizerConfig(enabled=True),
    loop=LoopConfig(num_envs=1024, total_steps=20_000_000, learning_starts=100_000, batch_size=4096,
                    grad_updates_per_step=8, steps_per_chunk=100, eval_every=1_000_000, num_eval_envs=128),
)

PRESETS: dict[str, TrainConfig] = {
    # Runs on a 2-core CPU in a few minutes (measured: eval return 1000 after ~10k env steps).
    # 64x64 networks are enough for a 4-dim state and 3x cheaper on a CPU; tau 0.02 and lr 1e-3 let the
    # critic's value (about 1 / (1 - gamma) = 100) build up in ~10k updates instead of ~50k.
    "inverted_pendulum": TrainConfig(
        env="inverted_pendulum",
        agent=TQCConfig(actor_hidden=(64, 64), critic_hidden=(64, 64), tau=0.02, actor_lr=1e-3,
                        critic_lr=1e-3, alpha_lr=1e-3),
        buffer=dataclasses.replace(TrainConfig().buffer, capacity=200_000),
        loop=LoopConfig(num_envs=16, total_steps=20_000, learning_starts=1_000, batch_size=256,
                        grad_updates_per_step=8, steps_per_chunk=125, eval_every=2_000, num_eval_envs=16),
    ),
    "inverted_double_pendulum": dataclasses.replace(_LOCOMOTION, env="inverted_double_pendulum"),
    "reacher": dataclasses.replace(_LOCOMOTION, env="reacher"),
    "halfcheetah": dataclasses.replace(_LOCOMOTION, env="halfcheetah", agent=TQCConfig(drop_per_critic=0)),
    "hopper": dataclasses.replace(_LOCOMOTION, env="hopper", agent=TQCConfig(drop_per_critic=5)),
    "walker2d": dataclasses.replace(_LOCOMOTION, env="walker2d"),
    "ant": dataclasses.replace(_LOCOMOTION, env="ant"),
    "humanoid": dataclasses.replace(_LOCOMOTION, env="humanoid"),
    "pusher": dataclasses.replace(_LOCOMOTION, env="pusher"),
    "swimmer": dataclasses.replace(_LOCOMOTION, env="swimmer"),
}


def preset(env: str) -> TrainConfig:
    """The preset for `env`, or the brief's defaults with `env` set when there is none."""
    if env in PRESETS:
        return PRESETS[env]
    return TrainConfig(env=env)


def has_preset(env: str) -> bool:
    return env in PRESETS


__all__ = ["PRESETS", "preset", "has_preset", "HerConfig"]
