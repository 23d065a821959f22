"""Imports the agent registry and the configs, the agent folders' configs, looks up a config class and prints the registered names, all
without importing JAX (tests/test_agents.py::test_registry_and_config_import_without_jax)."""

import sys

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import tqc_jax.agents  # noqa: F401
import tqc_jax.agents.sac  # noqa: F401
import tqc_jax.agents.td3  # noqa: F401
import tqc_jax.agents.tqc  # noqa: F401
import tqc_jax.config
from tqc_jax.agents import registry
from tqc_jax.agents.tqc.config import TQCConfig

assert tqc_jax.config.TQCConfig is TQCConfig  # the config face hands on the agent folder's class
registry.config_class('td3')
print(registry.names())
assert 'jax' not in sys.modules, 'jax imported'
