"""Looking into a trained agent: the return distribution a TQC run learned (`return_distribution`) and the
critic's overestimation against Monte-Carlo returns (`overestimation`), and pictures of the episodes a Fetch
policy fails in the original env beside MJX's from the same start (`failures`); and the tables generated from
result files (`tables`: a registry of tables, each built from its files by a pure renderer and written between
markers, `scripts/make_tables.py`), with the first of them, the index of the committed policies from their
provenance files (`provenance`). `tables` and `provenance` import no JAX.

May import: `tqc_jax.run`, `tqc_jax.training` and everything below them; never `tqc_jax.cli` or the experiments.
"""
