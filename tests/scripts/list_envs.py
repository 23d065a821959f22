"""Imports `envs` and lists the envs in a fresh process, then prints whether MuJoCo Playground was imported
(tests/test_playground.py::test_import_envs_and_list_envs_do_not_import_playground)."""

import sys

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import envs

envs.list_envs()
print('mujoco_playground' in sys.modules)
