"""Experiments on top of the training runs (`tqc_jax.runs`) and its vmapped seeds (`tqc_jax.programs`):

* `overestimation`: critic estimate Q(s, a) vs the discounted Monte-Carlo return on evaluation rollouts;
* `table`: results JSON and markdown tables (the statistics over seeds are `tqc_jax.stats`);
* figures: `tqc_jax.plots` (learning curves with mean +- std bands, bias vs env steps);
* `grid`: cells (algorithms and TQC ablations) x K vmapped seeds, each an ordinary run directory, resumable;
  `python -m tqc_jax.experiments.grid --help`;
* `risk`: RiskyPointMaze evaluations (mean and CVaR of the return, gust rate, route) and the route figure, for
  `scripts/risk_experiment.py` (risk-aware actors, `--agent.risk-alpha`).
"""
