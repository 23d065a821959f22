"""The training loop and the ways to compile it, on device:

* `loop`: the loop, once (`Loop`: `init`, `chunk`, evaluation inside the chunk), the one physics call per step;
* `evaluation`: masked rollouts;
* `returns`: Monte-Carlo returns of the training episodes' own state-action pairs, tracked on device for an agent
  that asks for them (TQC's adaptive d);
* `programs`: `Program`, `Trainer` (one run) and `SeedTrainer` (K vmapped seeds);
* `parallel`: `DataParallelTrainer` (devices of one host, or of several processes);
* `processes`: runs of several processes through `jax.distributed`;
* `host_loop`: `HostTrainer`, Gymnasium envs simulated on the host, the rest on device;
* `driver`: the one host driver of chunks (evaluation schedule, non-finite guard, progress, stop);
* `arguments`: the Python API's argument types, checked first (`InputTypeError`);
* `make_train`: read this first, `make_train(cfg) -> train(key)`, the whole run as one pure function.

May import: `tqc_jax.core`, `tqc_jax.agents`, `tqc_jax.config`, `tqc_jax.data`, `envs`, `tqc_platform`;
never `tqc_jax.run`, `tqc_jax.cli` or the experiments.
"""
