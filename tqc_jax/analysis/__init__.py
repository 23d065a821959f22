"""Evaluating and looking into a trained agent: an exported policy evaluated in MJX or in the original env
(`evaluation`, what `scripts/evaluate.py` and `benchmarks/campaign.py` run), the return distribution a TQC run
learned (`return_distribution`), the critic's overestimation against Monte-Carlo returns (`overestimation`), and
pictures of the episodes a Fetch policy fails in the original env beside MJX's from the same start
(`failures`).

May import: `tqc_jax.run`, `tqc_jax.training` and everything below them; never `tqc_jax.cli` or the experiments.
"""
