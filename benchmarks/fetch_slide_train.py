"""Trains FetchSlide with the env's ``puck_hand`` override: `scripts/train.py`, with the MJX env built as
``envs.make("FetchSlide", puck_hand=SHAPE)`` (the training config has no env overrides; this is the only
difference, as in `fetch_substeps_train.py`).

    python benchmarks/fetch_slide_train.py --puck-hand cylinder -- --env FetchSlide --seed 0 --run-dir runs/slide_cyl
    python scripts/evaluate.py --policy runs/slide_cyl/policy --backend gym --episodes 1000

Everything after ``--`` is `scripts/train.py`'s. One seed on one device; RUN_DIR/puck_hand.json records the
shape. The measure is the exported policy's success in the original env against its MJX success
(docs/ENV_FETCH.md, "Slide transfer").
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import common  # noqa: E402,F401  (sets the CPU XLA flag before jax starts)


def main(argv=None) -> int:
    from envs.fetch import model as fm

    return common.env_override_main(argv, __doc__, "puck_hand", str,
                                    "what the hand touches: sphere (the default env) or cylinder", fm.check_puck_hand,
                                    lambda env: env in ("FetchSlide", "FetchSlideDense"), "FetchSlide")


if __name__ == "__main__":
    sys.exit(main())
