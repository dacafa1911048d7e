"""Argument types shared by the subcommands (argparse reports a bad value as one usage line)."""

from __future__ import annotations

import argparse

from nurbsface.core.render import VIEWS, parse_size

__all__ = ["VIEWS", "size_arg"]


def size_arg(text: str) -> tuple[int, int]:
    """``--size WIDTHxHEIGHT`` -> (width, height)."""
    try:
        return parse_size(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
