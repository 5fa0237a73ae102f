"""``firmware/`` is the device under test: it must never import ``host_tools``."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

FIRMWARE = Path(__file__).resolve().parent.parent / "firmware"
MODULES = sorted(FIRMWARE.rglob("*.py"))


def imported_modules(path: Path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
        elif isinstance(node, ast.Call) and getattr(
            node.func, "attr", getattr(node.func, "id", "")
        ) in (
            "import_module",
            "__import__",
        ):
            names.update(
                a.value
                for a in node.args
                if isinstance(a, ast.Constant) and isinstance(a.value, str)
            )
    return names


def test_there_are_firmware_modules_to_check():
    assert FIRMWARE / "core.py" in MODULES and len(MODULES) >= 6


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(FIRMWARE)))
def test_firmware_module_does_not_import_host_tools(path):
    bad = sorted(
        m for m in imported_modules(path) if m == "host_tools" or m.startswith("host_tools.")
    )
    assert not bad, f"{path.name} imports {bad}"


def test_the_checker_sees_imports(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text(
        "import os\nfrom host_tools.rig import Rig\nimportlib.import_module('host_tools.x')\n"
    )
    assert {"os", "host_tools.rig", "host_tools.x"} <= imported_modules(probe)
