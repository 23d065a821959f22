"""Imports `envs` in a fresh process and prints XLA_FLAGS as it is then
(tests/test_platform.py::test_import_in_fresh_process_respects_user_flags)."""

import os

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import envs  # noqa: F401

print(os.environ.get('XLA_FLAGS'))
