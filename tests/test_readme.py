"""The README's CLI synopsis names every flag each subcommand's --help offers (issue 16)."""

from __future__ import annotations

import re

import click
import pytest
from conftest import REPO

from hairtool.cli import main

#: Flags every command takes, documented once below the synopsis.
COMMON = {"--json", "--quiet", "-q", "--help"}


def _synopsis() -> dict[str, str]:
    """{command: its synopsis lines joined}, from the README's CLI block."""
    text = (REPO / "README.md").read_text()
    block = text.split("## CLI", 1)[1].split("```", 2)[1]
    out: dict[str, str] = {}
    current = None
    for line in block.splitlines():
        match = re.match(r"hairtool (\w+)", line)
        if match:
            current = match.group(1)
            out[current] = out.get(current, "") + " " + line
        elif current and line.startswith(" "):
            out[current] += " " + line  # a continuation line
    return out


@pytest.mark.parametrize("name", sorted(main.commands))
def test_every_flag_of_the_help_is_in_the_readme_synopsis(name):
    synopsis = _synopsis()
    assert name in synopsis, f"README's CLI synopsis has no line for `hairtool {name}`"
    command: click.Command = main.commands[name]
    missing = []
    for param in command.params:
        if not isinstance(param, click.Option):
            continue
        names = [o for o in param.opts if o not in COMMON]
        if names and not any(re.search(rf"(?<![\w-]){re.escape(o)}(?![\w-])", synopsis[name]) for o in names):
            missing.append("/".join(param.opts))
    assert not missing, f"`hairtool {name} --help` has {missing}, the README synopsis does not"
    # and the help itself renders
    assert click.testing.CliRunner().invoke(main, [name, "--help"]).exit_code == 0
