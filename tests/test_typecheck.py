"""The firmware and host tools type-check cleanly under the repo's mypy configuration.

Runs ``python -m mypy firmware host_tools`` from the repository root, so the settings in
``pyproject.toml`` ([tool.mypy]) apply. A cold run takes about 5 s (numpy's stubs); later
runs reuse ``.mypy_cache``. mypy comes with the ``test`` extra; without it this fails
(it is not skipped).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.first  # a cold run (a fresh clone) takes ~11 s

REPO_ROOT = Path(__file__).resolve().parents[1]


def test_mypy_reports_no_errors() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "mypy", "firmware", "host_tools"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, f"mypy failed:\n{proc.stdout}{proc.stderr}"
