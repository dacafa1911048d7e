"""Argument types shared by the subcommands (argparse reports a bad value as one usage line),
and the inputs of a project that no output of a command may overwrite."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from nurbsface.core.render import VIEWS, parse_size

__all__ = [
    "HelpFormatter",
    "VIEWS",
    "size_arg",
    "fps_arg",
    "int_range",
    "float_range",
    "image_path",
    "out_path",
    "project_inputs",
    "check_frame_count",
    "MAX_FPS",
]


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows an option's default once: not when the help text already says it ("(default: video
    height)"), and never as "(default: None)" (a None default means "not given")."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "(default" in text or action.default is None:
            return text
        return super()._get_help_string(action)


#: highest frame rate a command accepts
MAX_FPS = 1000.0


def size_arg(text: str) -> tuple[int, int]:
    """``--size WIDTHxHEIGHT`` -> (width, height)."""
    try:
        return parse_size(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def float_range(lo: float, hi: float, *, lo_open: bool = False):
    """A finite float in [lo, hi] (``(lo, hi]`` with ``lo_open``); NaN and inf are refused."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        low_ok = v > lo if lo_open else v >= lo
        if not math.isfinite(v) or not low_ok or v > hi:
            left = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(f"{text!r} must be a number in {left}{lo:g}, {hi:g}]")
        return v

    return parse


#: ``--fps``: finite, > 0, at most MAX_FPS
fps_arg = float_range(0.0, MAX_FPS, lo_open=True)


def int_range(lo: int, hi: int):
    """An integer in [lo, hi]."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{text!r} must be in [{lo}, {hi}]")
        return v

    return parse


def out_path(text: str) -> Path:
    """An output path: not empty, not a folder name ending in a separator."""
    if not text or not text.strip():
        raise argparse.ArgumentTypeError("an empty path")
    if text.endswith(("/", "\\")):
        raise argparse.ArgumentTypeError(f"{text!r} is a folder; give a file name")
    return Path(text)


def image_path(text: str) -> Path:
    """An output image: a ``.png`` file name."""
    p = out_path(text)
    if p.suffix.lower() != ".png":
        raise argparse.ArgumentTypeError(f"{text!r}: the image must be a .png file (e.g. face.png)")
    return p


def project_inputs(project) -> list[Path]:
    """The files a loaded project reads: the project itself, its mesh, landmarks, video and lip
    track. A command's outputs may be none of them."""
    out = []
    for name in ("path", "mesh", "landmarks", "video"):
        v = getattr(project, name, None)
        if isinstance(v, Path):
            out.append(v)
    lip = getattr(getattr(project, "timeline", None), "lip_source", None)
    if lip is not None and isinstance(getattr(lip, "path", None), Path):
        out.append(lip.path)
    return out


def check_frame_count(project, fps: float | None, what: str = "--fps") -> None:
    """Refuse a run whose frame count (timeline duration x frame rate) exceeds the project
    limit (core.project.MAX_FRAMES), before any memory is spent on it."""
    from nurbsface.core.errors import NurbsfaceError
    from nurbsface.core.project import MAX_FRAMES

    tl = project.timeline
    rate = float(fps or tl.fps)
    n = float(tl.duration) * rate
    if n > MAX_FRAMES:
        raise NurbsfaceError(
            f"{what} {rate:g}: {tl.duration:g} s at {rate:g} fps is {n:.0f} frames, "
            f"more than {MAX_FRAMES}"
        )
