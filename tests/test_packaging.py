"""The package as a user installs it: a wheel built from the sources, installed (not
editable) in a fresh virtual environment, runs ``sandbot status`` from another directory
against an emulator: the DBC ships as package data.

The board runs in this process (the plugin's, served on 127.0.0.1), the installed `sandbot`
in a child.

The venv sees the system site-packages (the dependencies are there: no download); the
wheel is built without isolation and installed without an index, so no network is used.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from host_tools.testing import SandbotBench

pytestmark = pytest.mark.first  # builds and installs a wheel

ROOT = Path(__file__).resolve().parents[1]
SOURCES = ("pyproject.toml", "README.md", "firmware", "host_tools")


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["PIP_NO_INDEX"] = "1"  # never ask a package index
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    return env


def _copy_sources(dest: Path) -> None:
    """The files a build reads, without caches (the build must not write into the checkout)."""
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.nbi", "*.nbc")
    for name in SOURCES:
        src = ROOT / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=ignore)
        else:
            shutil.copy2(src, dest / name)


@pytest.mark.sandbot(serve="ws://127.0.0.1:0/")  # the board in this process, served
def test_wheel_installs_and_runs_status_from_anywhere(
    tmp_path: Path, sandbot_emulator: SandbotBench
) -> None:
    pytest.importorskip("wheel")  # setuptools < 70.1 builds wheels with it
    env = _clean_env()
    src, dist, venv, elsewhere = (tmp_path / d for d in ("src", "dist", "venv", "elsewhere"))
    src.mkdir()
    elsewhere.mkdir()
    _copy_sources(src)
    build = [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation"]
    subprocess.run([*build, "-q", "-w", str(dist), str(src)], check=True, env=env, cwd=tmp_path)
    (wheel,) = dist.glob("sandbot-*.whl")
    subprocess.run(
        [sys.executable, "-m", "venv", "--system-site-packages", "--without-pip", str(venv)],
        check=True,
    )
    py = venv / "bin" / "python"
    install = [str(py), "-m", "pip", "install", "--no-deps", "-q", str(wheel)]
    subprocess.run(install, check=True, env=env, cwd=elsewhere)
    where = subprocess.run(
        [str(py), "-c", "import firmware.dbc as d; print(d.DBC_PATH); d.database()"],
        check=True, env=env, cwd=elsewhere, capture_output=True, text=True,
    )  # fmt: skip
    dbc_path = Path(where.stdout.strip())
    assert dbc_path.is_file() and venv in dbc_path.parents  # the installed copy, not ours

    status = subprocess.run(
        [str(venv / "bin" / "sandbot"), "status", "--interface", "remote",
         "--channel", str(sandbot_emulator.url), "--timeout", "5"],
        env=env, cwd=elsewhere, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert status.returncode == 0, status.stdout + status.stderr
    assert "IDLE" in status.stdout
