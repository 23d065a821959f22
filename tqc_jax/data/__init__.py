"""The replay data: the ring buffer over `[time, num_envs, ...]` (`buffer`) and hindsight relabelling as index
arithmetic on it (`her`).

May import: `tqc_jax.config` (the buffer's and HER's settings) and `tqc_platform`; never the loop, the run or the CLI.
"""
