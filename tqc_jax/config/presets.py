"""Tuned starting configurations per env. `--env NAME` picks one; every field can still be overridden.

Each preset records why it departs from the defaults (`TQCConfig()`/`LoopConfig()`).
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

# Goal-conditioned tasks. Starting point: RL Zoo's TQC+HER (shared/anchors.md: batch 2048, gamma 0.95,
# lr 1e-3, tau 0.05, [512, 512, 512], 2 critics, HER future k=4, normalised inputs). Changed for thousands of
# envs: the batch is sampled G times per vector step instead of once per env step (RL Zoo's 1 update per
# transition is impossible at 2048 transitions per step); each transition is still reused about
# B * G / num_envs = 16 times, as in RL Zoo's 1M-step runs; targets move faster (tau 0.05 as RL Zoo).
_HER = HerConfig(strategy="future", n_sampled_goal=4)
_NORM = NormalizerConfig(enabled=True, clip=5.0, eps=1e-2)


def _goal_preset(agent: TQCConfig, num_envs: int, total_steps: int, learning_starts: int) -> TrainConfig:
    """A goal task's preset: HER future k=4, the normaliser, a 2M-transition replay, batch 4096 sampled G = 8
    times per vector step, chunks of 50 steps, 1000 evaluation episodes every 500k env steps."""
    return TrainConfig(
        agent=agent,
        her=_HER,
        normalizer=_NORM,
        buffer=dataclasses.replace(TrainConfig().buffer, capacity=2_000_000),
        loop=LoopConfig(num_envs=num_envs, total_steps=total_steps, learning_starts=learning_starts, batch_size=4096,
                        grad_updates_per_step=8, steps_per_chunk=50, eval_every=500_000, num_eval_envs=1000),
    )


_FETCH = _goal_preset(
    TQCConfig(n_critics=2, drop_per_critic=2, actor_hidden=(512, 512, 512), critic_hidden=(512, 512, 512),
              gamma=0.95, tau=0.05, actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3),
    num_envs=2048, total_steps=20_000_000, learning_starts=100_000)
# PointMaze: measured on the 2-core CPU (32 envs, batch 256, G 4, 128x128): UMaze success 0.9 after ~80k env
# steps. Scaled to the GPU with the same reuse per transition (B * G / num_envs = 32). Measured on an H100
# (docs/RESULTS.md): UMaze 1.000 after 3.0M env steps (40 s); Medium 0.93 after 19.5M (139 s) and still
# rising at the end of a 20M run, hence 40M for Medium and 60M for Large.
_MAZE = _goal_preset(
    TQCConfig(actor_hidden=(256, 256), critic_hidden=(256, 256), gamma=0.98, tau=0.02, actor_lr=1e-3,
              critic_lr=1e-3, alpha_lr=1e-3),
    num_envs=1024, total_steps=10_000_000, learning_starts=50_000)

# MuJoCo Playground's DM Control Suite (`playground:<Task>`, envs/playground.py; needs the `playground` extra).
# Every number is Playground 0.2.0's own tuned Brax SAC config for these tasks (brax_sac_config in
# mujoco_playground/config/dm_control_suite_params.py): 128 envs, batch 512, 8 updates per vector step, one
# lr of 1e-3 for actor, critic and temperature, gamma 0.99, LayerNorm in the critics, normalised observations,
# a 4 * 2^20-transition replay, 8192 transitions before learning, 10 evaluations (128 episodes each) over
# 5M env steps (10M for CheetahRun and HopperHop). So `--algo sac` on these presets is Playground's SAC
# setting on our machinery, and TQC differs only in its critics (our defaults: 3 x 25 atoms, d = 2).
_DMC = TrainConfig(
    agent=TQCConfig(critic_layer_norm=True, actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3),
    normalizer=NormalizerConfig(enabled=True),
    buffer=dataclasses.replace(TrainConfig().buffer, capacity=4 * 2**20),
    loop=LoopConfig(num_envs=128, total_steps=5_000_000, learning_starts=8192, batch_size=512,
                    grad_updates_per_step=8, steps_per_chunk=125, eval_every=500_000, num_eval_envs=128),
)


def _dmc(task: str, total_steps: int = 5_000_000) -> TrainConfig:
    loop = dataclasses.replace(_DMC.loop, total_steps=total_steps, eval_every=total_steps // 10)
    return dataclasses.replace(_DMC, env="playground:" + task, loop=loop)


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
    # RiskyPointMaze (envs/risky_maze.py): a plain env with a dense reward, sized for the 2-core CPU like
    # inverted_pendulum (64x64, lr 1e-3, tau 0.02); docs/EXPERIMENTS.md "Risk-aware TQC" has its runs.
    "RiskyPointMaze": TrainConfig(
        env="RiskyPointMaze",
        agent=TQCConfig(actor_hidden=(64, 64), critic_hidden=(64, 64), tau=0.02, actor_lr=1e-3, critic_lr=1e-3,
                        alpha_lr=1e-3),
        buffer=dataclasses.replace(TrainConfig().buffer, capacity=200_000),
        loop=LoopConfig(num_envs=16, total_steps=40_000, learning_starts=2_000, batch_size=256,
                        grad_updates_per_step=8, steps_per_chunk=125, eval_every=4_000, num_eval_envs=16),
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
    # FetchReach: RL Zoo uses [64, 64], one critic, batch 256 and 20k steps; it is easy, so fewer envs.
    "FetchReach": dataclasses.replace(
        _FETCH, env="FetchReach",
        agent=dataclasses.replace(_FETCH.agent, n_critics=2, actor_hidden=(256, 256), critic_hidden=(256, 256)),
        loop=dataclasses.replace(_FETCH.loop, num_envs=256, batch_size=1024, total_steps=1_000_000,
                                 learning_starts=10_000, eval_every=50_000),
    ),
    "FetchPush": dataclasses.replace(_FETCH, env="FetchPush"),
    "FetchPickAndPlace": dataclasses.replace(_FETCH, env="FetchPickAndPlace"),
    "FetchSlide": dataclasses.replace(_FETCH, env="FetchSlide", loop=dataclasses.replace(_FETCH.loop, total_steps=40_000_000)),
    "PointMaze_UMaze": dataclasses.replace(_MAZE, env="PointMaze_UMaze"),
    "PointMaze_Open": dataclasses.replace(_MAZE, env="PointMaze_Open"),
    "PointMaze_Medium": dataclasses.replace(_MAZE, env="PointMaze_Medium", loop=dataclasses.replace(_MAZE.loop, total_steps=40_000_000)),
    "PointMaze_Large": dataclasses.replace(_MAZE, env="PointMaze_Large", loop=dataclasses.replace(_MAZE.loop, total_steps=60_000_000)),
    "playground:CheetahRun": _dmc("CheetahRun", total_steps=10_000_000),
    "playground:WalkerWalk": _dmc("WalkerWalk"),
    "playground:HopperHop": _dmc("HopperHop", total_steps=10_000_000),
    "playground:HumanoidRun": _dmc("HumanoidRun"),
}
# Dense variants share the sparse preset; HER recomputes their dense rewards with the env's compute_reward.
for _name in [n for n in PRESETS if n.startswith(("Fetch", "PointMaze"))]:
    PRESETS[_name + "Dense"] = dataclasses.replace(PRESETS[_name], env=_name + "Dense")


def preset(env: str) -> TrainConfig:
    """The preset for `env`, or the defaults with `env` set when there is none."""
    if env in PRESETS:
        return PRESETS[env]
    return TrainConfig(env=env)


# The host-env path (Gymnasium envs stepped on the CPU): few envs, small batches, about one update per
# transition. Measured on the 2-core CPU: FetchReach-v4 success 1.0 after 3k env steps (29 s).
HOST = TrainConfig(
    agent=TQCConfig(n_critics=2, actor_hidden=(64, 64), critic_hidden=(64, 64), gamma=0.95, tau=0.05,
                    actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3),
    her=_HER,
    normalizer=_NORM,
    buffer=dataclasses.replace(TrainConfig().buffer, capacity=1_000_000),
    loop=LoopConfig(num_envs=4, total_steps=20_000, learning_starts=400, batch_size=256, grad_updates_per_step=4,
                    steps_per_chunk=250, eval_every=1_000, num_eval_envs=10),
)


def host_preset(gym_id: str) -> TrainConfig:
    return dataclasses.replace(HOST, env=gym_id)


SUCCESS_THRESHOLDS = {"FetchReach": 0.99, "FetchPush": 0.95, "FetchPickAndPlace": 0.90, "FetchSlide": 0.80,
                      "PointMaze_UMaze": 0.95, "PointMaze_Open": 0.95, "PointMaze_Medium": 0.95, "PointMaze_Large": 0.90}
"""The eval success each goal task counts as solved at (docs/RESULTS.md's targets): what the campaigns' and the
time-to-solve benchmarks' "reached" means."""


__all__ = ["SUCCESS_THRESHOLDS", "PRESETS", "preset", "host_preset"]
