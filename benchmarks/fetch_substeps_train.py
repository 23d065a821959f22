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
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import common  # noqa: E402,F401  (sets the CPU XLA flag before jax starts)


def main(argv=None) -> int:
    own, train_args = common.split_train_args(sys.argv[1:] if argv is None else list(argv))
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--substeps", type=int, required=True, help="physics substeps per env step (20: the default)")
    args = p.parse_args(own)

    import envs
    from envs.fetch import model as fm
    from tqc_jax.cli.main import CLIError, parse_train_args, setup_compile_cache, spec_from_args
    from tqc_jax.training.programs import Trainer
    from tqc_jax.run.training_run import train_spec

    try:
        fm.check_substeps(args.substeps)
        targs = parse_train_args(train_args)
        if targs.num_seeds != 1 or str(targs.devices) != "1" or targs.host_env or targs.resume:
            raise CLIError("this script trains one seed on one device from scratch (no --num-seeds, --devices, "
                           "--host-env or --resume)")
        if not targs.env.startswith("Fetch"):
            raise CLIError(f"--env {targs.env}: substeps is an override of the Fetch envs only")
        setup_compile_cache(targs.compile_cache)
        spec = spec_from_args(targs, train_args)
        env = envs.make(spec.cfg.env, substeps=args.substeps)
    except (CLIError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    result = train_spec(spec, program=Trainer(spec.cfg, env=env))
    (result.run_dir / "substeps.json").write_text(json.dumps({"env": spec.cfg.env, "substeps": args.substeps}) + "\n")
    print(f"trained {spec.cfg.env} at substeps {args.substeps}: {result.run_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
