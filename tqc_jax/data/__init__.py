"""The replay data: the ring buffer over `[time, num_envs, ...]` (`buffer`), hindsight relabelling as index
arithmetic on it (`her`), and the bundle of pure functions the loop takes as one value (`replay`:
`make_her_buffer`, `make_replay`).

May import: `tqc_jax.config` (the buffer's and HER's settings), `tqc_jax.core` (the flat network inputs),
`tqc_jax.agents.common` (the `Batch` it samples) and `tqc_platform`; never the loop, the run or the CLI.
"""
