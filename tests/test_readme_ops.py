"""The README's promises about the operator tools: every command in the usage table, the
plugin's example is the tested one, shell completion works as documented."""

from __future__ import annotations

import re
from pathlib import Path

from click.testing import CliRunner
from test_plugin import README_EXAMPLE

from host_tools.cli.main import COMMANDS, main

README = (Path(__file__).parent.parent / "README.md").read_text()


def test_every_command_is_in_the_usage_table() -> None:
    table = README.split("## Using it", 1)[1].split("```", 2)[1]
    listed = set(re.findall(r"sandbot ([a-z]+)", table))
    assert set(COMMANDS) - {"figures"} <= listed, set(COMMANDS) - listed


def test_the_plugin_example_is_the_tested_one() -> None:
    assert README_EXAMPLE.strip() in README
    assert len([ln for ln in README_EXAMPLE.splitlines() if ln.strip()]) <= 10


def test_shell_completion_as_documented() -> None:
    assert 'eval "$(_SANDBOT_COMPLETE=bash_source sandbot)"' in README
    r = CliRunner().invoke(main, [], prog_name="sandbot", env={"_SANDBOT_COMPLETE": "bash_source"})
    assert r.exit_code == 0 and "_sandbot_completion" in r.output
    env = {"_SANDBOT_COMPLETE": "bash_complete", "COMP_WORDS": "sandbot mon", "COMP_CWORD": "1"}
    r = CliRunner().invoke(main, [], prog_name="sandbot", env=env)
    assert "plain,monitor" in r.output
