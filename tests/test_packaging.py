"""The package installs like a library: its license, citation, type marker and one version (smoke tier); and a
wheel built from the files git tracks (what a clean checkout holds), installed in a fresh venv, trains
inverted_pendulum through its console entry point from outside the source tree, with the installed package
imported and not the checkout (slow tier).

The fresh venv has no packages of its own but the wheel: it finds the running venv's (jax, mujoco, ...) after its
own through a .pth file naming their folders, so nothing is downloaded for the install (building the wheel
fetches setuptools into pip's isolated build env, from the configured index or pip's cache)."""

import json
import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest
import yaml

import tiny
import tqc_jax

ROOT = Path(__file__).resolve().parents[1]


def test_the_version_is_written_once_and_has_a_changelog_entry():
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "version" not in pyproject["project"] and pyproject["project"]["dynamic"] == ["version"]
    assert pyproject["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "tqc_jax.__version__"}
    assert re.fullmatch(r"\d+\.\d+\.\d+", tqc_jax.__version__)
    headings = re.findall(r"^## (\S+)$", (ROOT / "CHANGELOG.md").read_text(), flags=re.M)
    assert headings[0] == tqc_jax.__version__, headings


def test_tests_tools_are_an_extra_and_the_license_is_apache():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert not [d for d in project["dependencies"] if d.startswith("pytest")]
    assert sorted(re.match(r"[\w-]+", d).group() for d in project["optional-dependencies"]["test"]) == [
        "pytest", "pytest-timeout", "pytest-xdist"]
    assert project["license"] == "Apache-2.0" and project["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert text.split()[:4] == ["Apache", "License", "Version", "2.0,"] and "END OF TERMS AND CONDITIONS" in text
    ci = (ROOT / ".ci" / "run").read_text()
    assert 'pip install -e ".[playground,test]"' in ci  # CI installs the test tools it runs


def test_the_citation_names_the_project_and_the_tqc_paper():
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["type"] == "software" and cff["title"].startswith("tqc-jax")
    (paper,) = cff["references"]
    assert paper["title"] == ("Controlling Overestimation Bias with Truncated Mixture of Continuous Distributional "
                              "Quantile Critics")
    assert [a["family-names"] for a in paper["authors"]] == ["Kuznetsov", "Shvechikov", "Grishin", "Vetrov"]
    assert paper["year"] == 2020 and paper["conference"]["name"] == "ICML 2020"
    assert paper["identifiers"][0]["value"] == "arXiv:2005.04269"


def test_every_package_is_typed():
    for package in ("tqc_jax", "envs", "tqc_platform"):
        assert (ROOT / package / "py.typed").is_file(), package


def run(cmd, **kw) -> subprocess.CompletedProcess:
    p = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    assert p.returncode == 0, f"{cmd[:4]} exited {p.returncode}: {(p.stdout + p.stderr)[-3000:]}"
    return p


def tracked_copy(dest: Path) -> Path:
    """The files git tracks, as they are in the work tree, copied to `dest` (no untracked or ignored file)."""
    listed = run(["git", "ls-files", "-z"], cwd=ROOT).stdout.split("\0")
    for name in filter(None, listed):
        if (ROOT / name).is_file():  # a tracked file deleted in the work tree is left out
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dest / name)
    return dest


def fresh_venv(path: Path) -> Path:
    """A venv without pip, whose site-packages names the running venv's package folders in a .pth file: they
    come after its own on sys.path, and their .pth files (an editable install of the checkout) are not read."""
    run([sys.executable, "-m", "venv", "--without-pip", path])
    python = path / "bin" / "python"
    site = run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).stdout.strip()
    ours = sorted({sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]})
    (Path(site) / "running_venv_packages.pth").write_text("".join(f"{p}\n" for p in ours))
    return python


def check_wheel(wheel: Path, version: str) -> None:
    """The typed packages, the license and the loader inside; no tests; pytest only in the `test` extra."""
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {"tqc_jax/py.typed", "envs/py.typed", "tqc_platform/py.typed", "tqc_jax/run/policy/numpy_policy.py",
            f"tqc_jax-{version}.dist-info/licenses/LICENSE"} <= names
    assert not any(n.startswith("tests/") for n in names)
    metadata = zipfile.ZipFile(wheel).read(f"tqc_jax-{version}.dist-info/METADATA").decode()
    pytest_lines = [line for line in metadata.splitlines() if line.startswith("Requires-Dist: pytest")]
    assert len(pytest_lines) == 3 and all(line.endswith('extra == "test"') for line in pytest_lines), pytest_lines
    assert "License-Expression: Apache-2.0" in metadata


@pytest.mark.slow  # builds a wheel (~40 s) and compiles inverted_pendulum's MJX programs in a fresh process
def test_a_wheel_installs_and_trains_from_outside_the_checkout(tmp_path):
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: no tracked files to build from")
    version = tqc_jax.__version__
    src = tracked_copy(tmp_path / "src")
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--wheel-dir", tmp_path / "wheels", src], timeout=900)
    wheel = tmp_path / "wheels" / f"tqc_jax-{version}-py3-none-any.whl"
    assert wheel.is_file(), sorted(p.name for p in (tmp_path / "wheels").iterdir())
    check_wheel(wheel, version)

    venv = tmp_path / "venv"
    python = fresh_venv(venv)
    run([sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "--no-index", wheel], timeout=600)
    elsewhere = tmp_path / "elsewhere"  # the working directory: neither the checkout nor the copy
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    probe = ("import importlib.metadata as md, json, sys, envs, tqc_jax, tqc_platform; print(json.dumps({'files': "
             "[m.__file__ for m in (tqc_jax, envs, tqc_platform)], 'version': md.version('tqc-jax'), 'path': sys.path}))")
    seen = json.loads(run([python, "-c", probe], cwd=elsewhere, env=env).stdout)
    assert all(Path(f).is_relative_to(venv) for f in seen["files"]), seen["files"]
    assert seen["version"] == version
    assert not [p for p in seen["path"] if p and Path(p).resolve().is_relative_to(ROOT)], seen["path"]

    run_dir = elsewhere / "run"
    run([venv / "bin" / "tqc-train", *tiny.args("inverted_pendulum", "--total-steps", "300", "--run-dir", run_dir)],
        cwd=elsewhere, env=env, timeout=1200)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["summary"]["env_steps"] == 300 and summary["summary"]["versions"]["tqc-jax"] == version
    assert (run_dir / "policy" / "config.json").is_file()
