#!/usr/bin/env python
"""Train TQC on an MJX env: `python scripts/train.py --env inverted_pendulum` (see --help)."""

import sys

from tqc_jax.cli.main import train_main

if __name__ == "__main__":
    sys.exit(train_main())
