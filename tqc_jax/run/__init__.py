"""One training run and its files, on the host:

* `spec`: `RunSpec`, what one run is (config, seeds, devices, run directory), its start checks and its program
  (`build_program`: which program of `tqc_jax.training` trains it; `prepare`: all of it in one call);
* `training_run`: `TrainingRun` / `train_spec`, a run start to end (check, build, restore, train, export);
* `checkpoint`: checkpoints of the whole training state (orbax);
* `logger`, `outputs`, `console`: metrics files and TensorBoard, the run directory's files, the console lines
  (whole-or-nothing writes with the umask's modes: `tqc_platform.files`);
* `lock`: one writer per run directory (`RunLock`, a flock with the holder's pid and host);
* `policy/`: exported policies: the export from a run's agent state (`export`), the loader that needs only NumPy
  (`numpy_policy`, one file that runs alone) and a loaded policy in Gymnasium or JAX (`running`);
* `salvage`: what a resume finds damaged or missing (config files, unfinished checkpoints): set aside, said;
* `stats`, `plots`: statistics over seeds and the figures.

May import: `tqc_jax.training` and everything below it; never `tqc_jax.cli`, `tqc_jax.analysis` or the experiments.
"""
