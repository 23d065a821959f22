"""The named options of the networks and losses, as tuples (what the code implements) and `Literal`s (what
`tyro` offers). Plain Python: the configs (`tqc_jax.config`) validate against these without importing JAX."""

from typing import Literal

ACTIVATIONS = ("relu", "elu", "gelu", "silu", "tanh")
"""The activation names of every actor and critic (`tqc_jax.core.networks` and the NumPy policy loader
`tqc_jax.run.policy.numpy_policy` implement each of them)."""
Activation = Literal["relu", "elu", "gelu", "silu", "tanh"]
COMPUTE_DTYPES = ("float32", "bfloat16")
ComputeDtype = Literal["float32", "bfloat16"]
TRUNCATIONS = ("sort", "top_k")
Truncation = Literal["sort", "top_k"]
