"""Evaluating and looking into a trained agent: an exported policy evaluated in MJX or in the original env
(`evaluation`, what `scripts/evaluate.py` and `benchmarks/gpu/campaign.py` run), the return distribution a TQC run
learned (`return_distribution`), the critic's overestimation against Monte-Carlo returns (`overestimation`),
pictures of the episodes a Fetch policy fails in the original env beside MJX's from the same start
(`failures`), and of a PointMaze policy's, drawn on the map beside our env's from the same start (`maze_failures`,
with the map's distances in cells: `maze_paths`, which `benchmarks/maze_horizon.py` shares); and the tables generated from result files (`tables`: a registry of tables, each built from its
files by a pure renderer and written between markers, `scripts/make_tables.py`), with the index of the committed
policies from their provenance files (`provenance`) and the README's headline (`headline`). `tables`,
`provenance` and `headline` import no JAX.

May import: `tqc_jax.run`, `tqc_jax.training` and everything below them; never `tqc_jax.cli` or the experiments.
"""
