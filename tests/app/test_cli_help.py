"""Every subcommand's help states each default once, and never as "(default: None)"."""

from __future__ import annotations

import re

import pytest

from nurbsface.app.cli import build_parser

COMMANDS = ["render", "lips", "lipsync", "animate", "new", "export", "batch"]


@pytest.mark.parametrize("command", COMMANDS)
def test_help_defaults_once(command, capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args([command, "--help"])
    text = re.sub(r"\s+", " ", capsys.readouterr().out)
    assert "(default: None)" not in text
    assert not re.search(r"\(default[^)]*\) \(default", text), text
    # real defaults are still shown
    if command == "lipsync":
        assert "(default: video height)" in text
