#!/usr/bin/env python
"""Evaluate an exported policy in MJX or in the original Gymnasium env, optionally with a video (see --help)."""

import sys

from tqc_jax.cli.main import evaluate_main

if __name__ == "__main__":
    sys.exit(evaluate_main())
