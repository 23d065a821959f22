"""The CPU XLA flag guard: set only for a CPU backend whose jax knows the flag, never over user flags."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tqc_platform import CPU_FUSION_FLAG, configure_cpu_xla_flags, should_set_cpu_flag


@pytest.mark.parametrize(
    "environ,version,plugin,expected",
    [
        ({}, "0.10.2", False, True),  # plain CPU install of jax 0.10
        ({"JAX_PLATFORMS": "cpu"}, "0.10.2", True, True),  # GPU plugin present but CPU forced
        ({}, "0.10.2", True, False),  # GPU plugin present: XLA would pick the GPU
        ({"JAX_PLATFORMS": "cuda"}, "0.10.2", False, False),
        ({"JAX_PLATFORMS": "cpu,cuda"}, "0.10.2", False, False),
        ({}, "0.11.0", False, False),  # jax 0.11 aborts on the unknown flag
        ({}, "0.11.2", True, False),
        ({"JAX_PLATFORMS": "cpu"}, "0.12.0.dev20270101", False, False),
        ({}, "0.4.30", False, False),  # older than the flag
        ({"XLA_FLAGS": "--xla_dump_to=/tmp"}, "0.10.2", False, False),  # never edit the user's flags
        ({"XLA_FLAGS": ""}, "0.10.2", False, False),
        ({}, None, False, False),
    ],
)
def test_decision_rule(environ, version, plugin, expected):
    assert should_set_cpu_flag(environ, version, plugin) is expected


def test_configure_sets_flag_only_when_allowed():
    env = {}
    import importlib.metadata as md

    expect = should_set_cpu_flag({}, md.version("jaxlib"), False)
    configure_cpu_xla_flags(env)
    if expect:
        assert env["XLA_FLAGS"] == CPU_FUSION_FLAG
    user = {"XLA_FLAGS": "--foo"}
    configure_cpu_xla_flags(user)
    assert user["XLA_FLAGS"] == "--foo"


def test_import_in_fresh_process_respects_user_flags():
    script = Path(__file__).parent / "scripts" / "print_xla_flags.py"
    env = dict(os.environ, XLA_FLAGS="--xla_cpu_enable_fast_math=false")
    out = subprocess.run([sys.executable, str(script)], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "--xla_cpu_enable_fast_math=false"
