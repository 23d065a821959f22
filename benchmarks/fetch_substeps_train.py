"""Trains a Fetch task with the env's ``substeps`` override: `scripts/train.py`, with the MJX env built as
``envs.make(ENV, substeps=N)`` (the training config has no env overrides; this is the only difference).

    python benchmarks/fetch_substeps_train.py --substeps 10 -- --env FetchReach --seed 0 --run-dir runs/reach_s10
    python scripts/evaluate.py --policy runs/reach_s10/policy --backend gym --episodes 200

Everything after ``--`` is `scripts/train.py`'s (preset, flags, run directory, compile cache). One seed on one
device (the MJX path); RUN_DIR/substeps.json records N. The exported policy is evaluated in the original env
(``--backend gym``) the usual way: that is the measure docs/ENV_FETCH.md ("Fewer substeps") reports.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import common  # noqa: E402,F401  (sets the CPU XLA flag before jax starts)


def main(argv=None) -> int:
    from envs.fetch import model as fm

    return common.env_override_main(argv, __doc__, "substeps", int, "physics substeps per env step (20: the default)",
                                    fm.check_substeps, lambda env: env.startswith("Fetch"), "the Fetch envs")


if __name__ == "__main__":
    sys.exit(main())
