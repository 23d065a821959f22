"""Looking into a trained agent: the return distribution a TQC run learned (`return_distribution`) and the
critic's overestimation against Monte-Carlo returns (`overestimation`), and pictures of the episodes a Fetch
policy fails in the original env beside MJX's from the same start (`failures`).

May import: `tqc_jax.run`, `tqc_jax.training` and everything below them; never `tqc_jax.cli` or the experiments.
"""
