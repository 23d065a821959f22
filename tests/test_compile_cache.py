"""The persistent compilation cache repairs itself (issue 31 item 6): an entry JAX cannot read (truncated, as a
run under a file-size limit leaves it) is deleted when JAX warns about it, with one warning line, and the
compilation that follows writes it again, so the next run reads it without a warning."""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
COMPILE = Path(__file__).resolve().parent / "scripts" / "compile_once.py"  # the cache on, one small compile


def compile_once(cache: Path) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT)] + os.environ.get("PYTHONPATH", "").split(os.pathsep)))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    p = subprocess.run([sys.executable, str(COMPILE), str(cache)], capture_output=True, text=True, timeout=300, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    return p


def entries(cache: Path):
    return sorted(p for p in cache.iterdir() if p.name.endswith("-cache"))


def test_an_unreadable_cache_entry_is_deleted_and_rebuilt_with_one_line_once(tmp_path):
    cache = tmp_path / "xla"
    first = compile_once(cache)
    written = entries(cache)
    assert written, "the first run wrote no cache entry"
    sizes = {p.name: p.stat().st_size for p in written}
    for p in written:  # what a file-size limit leaves: each entry cut short
        p.write_bytes(p.read_bytes()[: p.stat().st_size // 3])
    second = compile_once(cache)
    assert second.stdout == first.stdout
    lines = [line for line in second.stderr.splitlines() if line.strip()]
    assert len(lines) == len(written), second.stderr  # one line per entry, JAX's own warning not shown
    for line in lines:
        assert line.startswith(f"warning: compilation cache {cache}: could not read ") and "writes it again" in line
    assert "Error reading persistent compilation cache entry" not in second.stderr
    assert {p.name: p.stat().st_size for p in entries(cache)} == sizes  # written again, whole
    third = compile_once(cache)
    assert third.stdout == first.stdout and third.stderr.strip() == ""  # once: the next run reads it silently
