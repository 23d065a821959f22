"""Updates per env step as a grid axis (issue 34): each value names ONE combination of the loop's settings.

    python -m tqc_jax.experiments.grid --env ant --algos tqc sac --utd 0.008 0.03 0.125 0.5 --num-seeds 5

Updates per env step = grad_updates_per_step / num_envs: each vector step adds `num_envs` transitions and is
followed by `grad_updates_per_step` updates of `batch_size` (the paper's TQC takes 1 update of 256 per env step; the
locomotion preset 8 of 4096 per vector step of 1024 envs, 1/128). At 128 envs and batch 1024:

| --utd | num_envs | batch_size | grad_updates_per_step | updates per env step | learning_starts |
|---|---|---|---|---|---|
| 0.008 | 128 | 1024 | 1 | 1/128 = 0.0078 | the task preset's |
| 0.03 | 128 | 1024 | 4 | 4/128 = 0.03125 | the task preset's |
| 0.125 | 128 | 1024 | 16 | 16/128 = 0.125 | the task preset's |
| 0.5 | 128 | 1024 | 64 | 64/128 = 0.5 | the task preset's |

The same table is `benchmarks/gpu/gpu_utd_map.sh`'s (its `case`), whose results are read against this one. Each
value is its own program (the updates per vector step are a scan length: shapes differ), so `--vmap-values` never
puts two values in one program. A value not in the table is refused in one line naming it.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Dict, NamedTuple, Optional, Sequence

from tqc_jax.config import ConfigError, LoopConfig


class Sizes(NamedTuple):
    """The loop sizes a program's shapes and cost depend on (the GPU time estimate's key, `rates.py`)."""

    num_envs: int
    batch_size: int
    grad_updates_per_step: int


@dataclass(frozen=True)
class UtdSetting:
    """One value's loop settings; `learning_starts` None keeps the task preset's."""

    num_envs: int
    batch_size: int
    grad_updates_per_step: int
    learning_starts: Optional[int] = None

    @property
    def updates_per_env_step(self) -> float:
        """The exact rate, grad_updates_per_step / num_envs (the table's value is its label)."""
        return self.grad_updates_per_step / self.num_envs

    @property
    def sizes(self) -> Sizes:
        return Sizes(self.num_envs, self.batch_size, self.grad_updates_per_step)


TABLE: Dict[float, UtdSetting] = {
    0.008: UtdSetting(num_envs=128, batch_size=1024, grad_updates_per_step=1),
    0.03: UtdSetting(num_envs=128, batch_size=1024, grad_updates_per_step=4),
    0.125: UtdSetting(num_envs=128, batch_size=1024, grad_updates_per_step=16),
    0.5: UtdSetting(num_envs=128, batch_size=1024, grad_updates_per_step=64),
}
"""--utd value (its label) -> the loop settings it stands for."""


def label(value: float) -> str:
    """The value as cells, run directories and results name it: 0.125 -> "utd0.125"."""
    return f"utd{value:g}"


def setting(value: float) -> UtdSetting:
    """The table's settings for `value`; `ConfigError` naming it when it is not in the table."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or float(value) not in TABLE:
        raise ConfigError(f"--utd {value!r} is not in the updates-per-env-step table (one of "
                          f"{' '.join(f'{v:g}' for v in TABLE)}; tqc_jax/experiments/utd.py)")
    return TABLE[float(value)]


def check(values: Sequence[float]) -> None:
    """Every value is in the table, and none is given twice."""
    for v in values:
        setting(v)
    if len(set(values)) != len(values):
        raise ConfigError(f"--utd lists a value twice: {' '.join(f'{v:g}' for v in values)}")


def apply(loop: LoopConfig, value: float) -> LoopConfig:
    """`loop` with the settings of `value` (learning_starts the table's, or `loop`'s where the table keeps it)."""
    s = setting(value)
    changes = {"num_envs": s.num_envs, "batch_size": s.batch_size, "grad_updates_per_step": s.grad_updates_per_step}
    if s.learning_starts is not None:
        changes["learning_starts"] = s.learning_starts
    return dataclasses.replace(loop, **changes)


def sizes_of(loop: LoopConfig) -> Sizes:
    return Sizes(loop.num_envs, loop.batch_size, loop.grad_updates_per_step)


__all__ = ["Sizes", "UtdSetting", "TABLE", "label", "setting", "check", "apply", "sizes_of"]
