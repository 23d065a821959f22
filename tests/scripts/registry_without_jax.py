"""Imports the agent registry and the configs, looks up a config class and prints the registered names, all
without importing JAX (tests/test_agents.py::test_registry_and_config_import_without_jax)."""

import sys

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import tqc_jax.agents  # noqa: F401
import tqc_jax.config  # noqa: F401
from tqc_jax.agents import registry

registry.config_class('td3')
print(registry.names())
assert 'jax' not in sys.modules, 'jax imported'
