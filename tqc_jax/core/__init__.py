"""The learning arithmetic, the bottom floor: actor and critic networks (`networks`), TQC's and the baselines'
losses as pure functions (`losses`), the running input normaliser (`normalizer`), network inputs from env
observations (`obs`) and the names of their options (`options`, plain Python).

May import: JAX, flax, numpy and the standard library; nothing else of `tqc_jax`.
"""
