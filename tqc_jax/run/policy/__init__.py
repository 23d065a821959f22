"""Exported policies, one concern a module:

* `numpy_policy`: the format and its NumPy loader (`load_policy`, `Policy`, `read_export`, `read_actor_params`);
  standard library and NumPy only, so the file can be copied beside an export and run where neither JAX nor
  this package is installed;
* `export`: writing one from a run's agent state (`export_policy`), or any folder of the format (`write_export`,
  `copy_export`), whole or absent to every reader (`tqc_platform.files`);
* `running`: a loaded policy in an env: Gymnasium's spaces checked, actions rescaled (`check_spaces`,
  `rescale_action`, `PolicyActionWrapper`, `run_episode`), and as a JAX function for MJX (`jax_policy`).

The names a user needs are also here (`from tqc_jax.run.policy import load_policy, run_episode`). Importing
this package needs neither JAX nor gymnasium (`PolicyActionWrapper` imports gymnasium when first asked for).
"""

from tqc_jax.run.policy.export import copy_export, export_policy, write_export
from tqc_jax.run.policy.numpy_policy import (
    EXPORT_FORMAT,
    NUMPY_ACTIVATIONS,
    NUMPY_ACTOR_KINDS,
    Policy,
    PolicyError,
    PolicyTypeError,
    load_policy,
    read_actor_params,
    read_export,
)
from tqc_jax.run.policy.running import check_spaces, jax_policy, rescale_action, run_episode

__all__ = ["load_policy", "Policy", "PolicyError", "PolicyTypeError", "read_export", "read_actor_params",
           "EXPORT_FORMAT", "NUMPY_ACTIVATIONS", "NUMPY_ACTOR_KINDS", "export_policy", "write_export", "copy_export",
           "check_spaces", "rescale_action", "run_episode", "jax_policy", "PolicyActionWrapper"]


def __getattr__(name: str):
    """`PolicyActionWrapper`, made (with gymnasium imported) on first use: `running.PolicyActionWrapper`."""
    if name == "PolicyActionWrapper":
        from tqc_jax.run.policy import running

        return running.PolicyActionWrapper
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
