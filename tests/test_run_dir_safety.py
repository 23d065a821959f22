"""A run directory is safe when two things happen at once (issue 31): files written whole-or-nothing with the
modes the user's umask gives."""

import os
import stat

import pytest

from tqc_jax.run import files


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture(params=[0o022, 0o077, 0o002])
def umask(request):
    old = os.umask(request.param)
    try:
        yield request.param
    finally:
        os.umask(old)


def test_the_umask_is_read_without_changing_it(umask):
    assert files.current_umask() == umask
    assert files.current_umask() == umask  # still the same after the read
    assert files.file_mode() == 0o666 & ~umask and files.dir_mode() == 0o777 & ~umask


def test_atomic_files_and_temp_dirs_get_the_umask_modes(umask, tmp_path):
    plain = tmp_path / "plain.txt"
    plain.write_text("x")  # what any ordinary file of the user gets
    files.atomic_write_text(tmp_path / "a.json", "{}")
    files.atomic_write_bytes(tmp_path / "b.bin", b"\0")
    with files.atomic_path(tmp_path / "c.npz", suffix=".npz") as tmp:
        tmp.write_bytes(b"1")
    d = files.make_temp_dir(tmp_path, ".policy.tmp-")
    assert mode(tmp_path / "a.json") == mode(tmp_path / "b.bin") == mode(tmp_path / "c.npz") == mode(plain)
    assert mode(plain) == 0o666 & ~umask
    (tmp_path / "plain_dir").mkdir()
    assert mode(d) == mode(tmp_path / "plain_dir") == 0o777 & ~umask
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".") and p != d) == []  # no temp left


def test_a_failed_atomic_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "f.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with files.atomic_path(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("killed")
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["f.txt"]
