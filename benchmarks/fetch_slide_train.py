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

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import common  # noqa: E402,F401  (sets the CPU XLA flag before jax starts)


def main(argv=None) -> int:
    own, train_args = common.split_train_args(sys.argv[1:] if argv is None else list(argv))
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--puck-hand", required=True, help="what the hand touches: sphere (the default env) or cylinder")
    args = p.parse_args(own)

    import envs
    from envs.fetch import model as fm
    from tqc_jax.cli.main import CLIError, parse_train_args, setup_compile_cache, spec_from_args
    from tqc_jax.training.programs import Trainer
    from tqc_jax.run.training_run import train_spec

    try:
        fm.check_puck_hand(args.puck_hand)
        targs = parse_train_args(train_args)
        if targs.num_seeds != 1 or str(targs.devices) != "1" or targs.host_env or targs.resume:
            raise CLIError("this script trains one seed on one device from scratch (no --num-seeds, --devices, "
                           "--host-env or --resume)")
        if targs.env not in ("FetchSlide", "FetchSlideDense"):
            raise CLIError(f"--env {targs.env}: puck_hand is an override of FetchSlide only")
        setup_compile_cache(targs.compile_cache)
        spec = spec_from_args(targs, train_args)
        env = envs.make(spec.cfg.env, puck_hand=args.puck_hand)
    except (CLIError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    result = train_spec(spec, program=Trainer(spec.cfg, env=env))
    (result.run_dir / "puck_hand.json").write_text(json.dumps({"env": spec.cfg.env, "puck_hand": args.puck_hand}) + "\n")
    print(f"trained {spec.cfg.env} with puck_hand={args.puck_hand}: {result.run_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
