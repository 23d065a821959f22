"""The program of a `RunSpec`: which compile mode trains it (`tqc_jax.training.programs`: one run, vmapped seeds;
`tqc_jax.training.parallel`: devices, seeds x devices; `tqc_jax.training.host_loop`: a Gymnasium env on the host), with the
checks that choose it (devices, divisibility, what the host-env path supports) and the HER note of an env
without goals. Bad input raises `RunError`/`ConfigError` before anything compiles.
"""

from __future__ import annotations

from typing import Optional

from tqc_jax.config import ConfigError
from tqc_jax.run.spec import RunError, RunSpec


def build_program(spec: RunSpec):
    """The program of `spec`: the host-env path, or one of the compile modes (`tqc_jax.training.programs`)."""
    import jax

    from tqc_jax.training.parallel import DataParallelTrainer, check_divisible, parse_devices, resolve_devices
    from tqc_jax.training.programs import SeedTrainer, Trainer

    cfg = spec.cfg
    try:
        n = parse_devices(spec.devices)
        n_devices = 1 if n == 1 else len(resolve_devices(n))
    except ValueError as e:
        raise RunError(str(e)) from None
    if jax.process_count() > 1 and n_devices != jax.device_count():
        raise RunError(f"--devices {spec.devices} with --distributed: a multi-process run trains on every process's "
                       f"devices; pass --devices all ({jax.device_count()} devices over {jax.process_count()} processes)")
    if spec.host_env:
        if spec.num_seeds > 1:
            raise RunError(f"--host-env is not supported with --num-seeds {spec.num_seeds} > 1 (the host env steps one "
                           "run); train one seed per run instead")
        if n_devices > 1:
            raise RunError(f"--host-env is not supported with --devices {spec.devices} (multi-device runs step MJX "
                           "envs only); use --devices 1 for it")
        from tqc_jax.training.host_loop import HostTrainer

        return HostTrainer(cfg, spec.host_env)
    if n == 1:
        return Trainer(cfg) if spec.num_seeds == 1 else SeedTrainer(cfg, spec.num_seeds)
    try:
        check_divisible(cfg, n_devices)
    except ValueError as e:
        raise RunError(str(e)) from None
    return DataParallelTrainer(cfg, devices=n, num_seeds=spec.num_seeds)


def her_note(spec: RunSpec, program) -> Optional[str]:
    """None, or the line saying that HER is off because the env has no goals. Explicit --her.* flags on such
    an env are refused."""
    her = spec.cfg.her
    if program.loop.goal_env or her.strategy == "none":
        return None
    if spec.her_flags_given:
        raise ConfigError(f"--her.strategy {her.strategy}: {spec.cfg.env} is not a goal-conditioned env (no achieved/"
                          "desired goals to relabel); leave out --her.* for it")
    return f"HER: off ({spec.cfg.env} has no goals)"


__all__ = ["build_program", "her_note"]
