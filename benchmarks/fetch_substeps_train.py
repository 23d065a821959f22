"""Trains a Fetch task with the env's ``substeps`` override: `scripts/train.py`, with the MJX env built as
``envs.make(ENV, substeps=N)`` (the training config has no env overrides; this is the only difference).

    python benchmarks/fetch_substeps_train.py --substeps 10 -- --env FetchReach --seed 0 --run-dir runs/reach_s10
    python scripts/evaluate.py --policy runs/reach_s10/policy --backend gym --episodes 200

Everything after ``--`` is `scripts/train.py`'s (preset, flags, run directory, compile cache). One seed on one
device (the MJX path); RUN_DIR/substeps.json records N. The exported policy is evaluated in the original env
(``--backend gym``) the usual way: that is the measure docs/ENV_FETCH.md ("Fewer substeps") reports.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import common  # noqa: E402,F401  (sets the CPU XLA flag before jax starts)


def main(argv=None) -> int:
    own, train_args = common.split_train_args(sys.argv[1:] if argv is None else list(argv))
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--substeps", type=int, required=True, help="physics substeps per env step (20: the default)")
    args = p.parse_args(own)

    from envs.fetch import model as fm

    try:
        fm.check_substeps(args.substeps)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return common.train_with_env_override(train_args, "substeps", args.substeps, lambda env: env.startswith("Fetch"),
                                          "the Fetch envs")


if __name__ == "__main__":
    sys.exit(main())
