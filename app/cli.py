"""The ``nurbsface`` command: the editor (no subcommand) and the headless subcommands.

Each subcommand lives in its own module ``nurbsface.app.cmd_<name>`` exposing
``register(subparsers)``, which adds its parser and sets ``func=run`` where
``run(args) -> int`` is the exit code. Errors meant for the user are
:class:`~nurbsface.core.errors.NurbsfaceError` (and OSError): printed as one line, exit code 1,
never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from nurbsface import __version__
from nurbsface.core.errors import NurbsfaceError

# Subcommand modules, in the order --help lists them.
COMMAND_MODULES = [
    "nurbsface.app.cmd_render",
    "nurbsface.app.cmd_lips",
    "nurbsface.app.cmd_lipsync",
    "nurbsface.app.cmd_animate",
    "nurbsface.app.cmd_new",
    "nurbsface.app.cmd_export",
]

HEADLESS_HINT = """headless commands (see nurbsface --help):
    nurbsface render --out face.png [--expression happiness] [--view three-quarter]
    nurbsface render --all-expressions --out-dir expressions/
    nurbsface lips VIDEO --out track.json [--overlay overlay.mp4]
    nurbsface lipsync VIDEO --out result.mp4 --report report.json
    nurbsface new project.json --video VIDEO && nurbsface animate project.json --out anim.mp4
    nurbsface export project.json --glb anim.glb --csv curves.csv"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nurbsface",
        description=(
            "Muscle-based 3D facial animation: NURBS muscles, FACS action units and lip-sync "
            "from video. Without a subcommand, opens the editor (on PROJECT if given)."
        ),
    )
    parser.add_argument("--version", action="version", version=f"nurbsface {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        mod = importlib.import_module(name)
        mod.register(sub)
    return parser


def _editor(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="nurbsface", add_help=False)
    ap.add_argument("project", nargs="?")
    args, _ = ap.parse_known_args(argv)
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        or os.environ.get("QT_QPA_PLATFORM")
    ):
        print(
            "nurbsface: no display found (DISPLAY is not set), so the editor cannot open a window.\n"
            "  Run it on a desktop, or on a virtual screen: xvfb-run -a nurbsface\n"
            f"{HEADLESS_HINT}",
            file=sys.stderr,
        )
        # Not an error of the user's: the install worked and the headless commands are ready.
        return 0
    try:
        from nurbsface.app.main import run_editor
    except ImportError as exc:  # Qt or VTK cannot load (e.g. a system GL library is missing)
        print(f"nurbsface: the editor is not available: {exc}\n{HEADLESS_HINT}", file=sys.stderr)
        return 3
    return run_editor(args.project)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    known = {m.rsplit("cmd_", 1)[-1] for m in COMMAND_MODULES}
    if not argv or (not argv[0].startswith("-") and argv[0] not in known):
        try:
            return _editor(argv)
        except NurbsfaceError as exc:
            print(f"nurbsface: error: {exc}", file=sys.stderr)
            return 1
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except NurbsfaceError as exc:
        print(f"nurbsface: error: {exc}", file=sys.stderr)
        return 1
    except OSError as exc:
        name = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"nurbsface: error: {name}{exc.strerror or exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("nurbsface: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
