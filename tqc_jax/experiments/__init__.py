"""Experiments on top of the training runs (`tqc_jax.run.training_run`) and their vmapped seeds
(`tqc_jax.training.programs`), the top floor:

* `grid`: cells (algorithms and TQC ablations) x K vmapped seeds, each an ordinary run directory, resumable;
  `python -m tqc_jax.experiments.grid --help` (the critic-bias probe is `tqc_jax.analysis.overestimation`);
  with `--vmap-values`, cells that differ only in hyperparameter values train as one vmapped program;
* `lockstep`: how such a group trains: one program, each cell's own training run on a view of it, in lockstep;
* `utd`: the table of `--utd` values (updates per env step), each one combination of the loop's settings;
* `rates`: the env steps/s measured on GPUs so far (per task, algorithm, card and loop sizes), and the GPU time
  estimate the grid prints before it starts;
* `table`: results JSON and markdown tables (the statistics over seeds are `tqc_jax.run.stats`, the figures
  `tqc_jax.run.plots`);
* `risk`: RiskyPointMaze evaluations (mean and CVaR of the return, gust rate, route) and the route figure, for
  `scripts/risk_experiment.py` (risk-aware actors, `--agent.risk-alpha`).

May import: every package of `tqc_jax`.
"""
