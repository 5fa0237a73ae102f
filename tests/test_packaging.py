"""The package as a user installs it: a wheel built from the sources, installed (not
editable) in a fresh virtual environment, runs ``sandbot status`` from another directory
against an emulator: the DBC ships as package data.

The board runs in this process (the plugin's, served on 127.0.0.1), the installed `sandbot`
in a child.

The venv sees the site-packages of the environment running the tests, a venv's or the
machine's own interpreter's (the dependencies are there: no download), through a ``.pth``
file: ``--system-site-packages`` would give the *base* interpreter's, which in a venv is not
where the user installed. The wheel is built without isolation and installed without an
index, so no network is used.
"""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import sys
import sysconfig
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


def _running_site_packages() -> list[str]:
    """Where this interpreter (sys.executable, a venv's or the machine's own) finds its
    installed packages: its site-packages, and the user's when that is on."""
    paths = [*site.getsitepackages(), sysconfig.get_paths()["purelib"]]
    paths.append(sysconfig.get_paths()["platlib"])
    if site.ENABLE_USER_SITE:
        paths.append(site.getusersitepackages())
    return [p for p in dict.fromkeys(paths) if Path(p).is_dir()]


def _see_running_packages(py: Path) -> None:
    """Make the packages of the running environment importable from the venv of ``py``,
    after its own: a path in a ``.pth`` file is appended to sys.path, and the ``.pth``
    files in it are not run (so the running environment's editable install of sandbot is
    not seen: the venv's firmware and host_tools are the wheel's)."""
    purelib = subprocess.run(
        [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        check=True, capture_output=True, text=True,
    ).stdout.strip()  # fmt: skip
    lines = "".join(f"{p}\n" for p in _running_site_packages())
    (Path(purelib) / "_sandbot_test_running_env.pth").write_text(lines)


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
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    py = venv / "bin" / "python"
    _see_running_packages(py)  # pip and the dependencies, from where pytest found them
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
