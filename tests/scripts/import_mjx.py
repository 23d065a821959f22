"""Makes an MJX env and imports MuJoCo's MJX in a fresh process; prints ok
(tests/test_cli.py::test_importing_mjx_prints_no_warp_lines checks that nothing mentions warp)."""

import checkout  # noqa: F401 - tests/ and this checkout first on sys.path
import envs

envs.make('inverted_pendulum')
import mujoco.mjx  # noqa: E402,F401

print('ok')
