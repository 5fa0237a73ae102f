"""CI runs the newcomer's path: ``.ci/run`` makes a fresh virtual environment, activates it
and runs, verbatim, the test command the README's "Set up" gives (its second fenced
command), so the two cannot drift apart."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CI_RUN = ROOT / ".ci" / "run"


def _setup_commands() -> list[str]:
    """The fenced code blocks of the README's "Set up" section, each as its text."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    section = re.search(r"^## Set up\n(.*?)(?=^## )", readme, re.S | re.M)
    assert section, "README.md has no '## Set up' section"
    return [b.strip() for b in re.findall(r"^```\w*\n(.*?)^```", section.group(1), re.S | re.M)]


def _ci_lines() -> list[str]:
    return [line.strip() for line in CI_RUN.read_text(encoding="utf-8").splitlines()]


def test_ci_runs_the_readme_test_command_verbatim() -> None:
    blocks = _setup_commands()
    assert len(blocks) >= 2, blocks
    test_command = blocks[1]
    assert "pytest" in test_command, test_command  # the test command, not the demo's
    assert test_command in _ci_lines(), f"{CI_RUN} does not run {test_command!r} verbatim"


def test_ci_runs_it_in_a_fresh_ignored_venv() -> None:
    lines = _ci_lines()
    assert "set -euo pipefail" in lines
    made = [m for line in lines if (m := re.fullmatch(r"python3? -m venv (\S+)", line))]
    assert len(made) == 1, "'.ci/run' must create one venv with python -m venv"
    venv = made[0].group(1)
    activate = f"source {venv}/bin/activate"
    assert activate in lines, f"'.ci/run' must {activate!r}"
    test_command = _setup_commands()[1]
    order = [lines.index(made[0].group(0)), lines.index(activate), lines.index(test_command)]
    assert order == sorted(order), "venv, then activate, then the README's command"
    assert f"rm -rf {venv}" in " ".join(lines), "a venv left by an earlier run is not reused"
    ignored = (ROOT / ".gitignore").read_text(encoding="utf-8").splitlines()
    assert {venv, f"{venv}/", f"/{venv}", f"/{venv}/"} & set(ignored), (
        f"{venv} must be in .gitignore (ruff and git would see the installed packages)"
    )


def test_ci_script_parses() -> None:
    proc = subprocess.run(["bash", "-n", str(CI_RUN)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
