"""The ``nurbsface`` command: the editor (no subcommand) and the headless subcommands.

Each subcommand lives in its own module ``nurbsface.app.cmd_<name>`` exposing
``register(subparsers)``, which adds its parser and sets ``func=run`` where
``run(args) -> int`` is the exit code. Errors meant for the user are
:class:`~nurbsface.core.errors.NurbsfaceError` (and OSError): printed as one line, exit code 1,
never a traceback.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import os
import signal
import sys
import threading
from pathlib import Path

#: longest error line printed (a 200 MB path must not become a 200 MB line)
MAX_MESSAGE = 400

# Subcommand modules, in the order --help lists them.
COMMAND_MODULES = [
    "nurbsface.app.cmd_render",
    "nurbsface.app.cmd_lips",
    "nurbsface.app.cmd_lipsync",
    "nurbsface.app.cmd_animate",
    "nurbsface.app.cmd_new",
    "nurbsface.app.cmd_export",
    "nurbsface.app.cmd_batch",
]

HEADLESS_HINT = """headless commands (see nurbsface --help):
    nurbsface render --out face.png [--expression happiness] [--view three-quarter]
    nurbsface render --all-expressions --out-dir expressions/
    nurbsface lips VIDEO --out track.json [--overlay overlay.mp4]
    nurbsface lipsync VIDEO --out result.mp4 --report report.json
    nurbsface new project.json --video VIDEO && nurbsface animate project.json --out anim.mp4
    nurbsface export project.json --glb anim.glb --csv curves.csv"""


# --------------------------------------------------------------------------- signals
class Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl+C: the run stops, its temporaries are removed, exit 130."""


_defer_depth = 0
_pending: list[int] = []


def _on_signal(signum, frame):
    if _defer_depth > 0:  # inside a native-extension import: stop right after it
        _pending.append(signum)
        return
    raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def _raise_pending() -> None:
    if _pending and _defer_depth == 0:
        signum = _pending[0]
        _pending.clear()
        raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


class _DeferredLoader:
    """Wraps the loader of a native-extension package: Ctrl+C/SIGTERM arriving while its
    C code initialises is held until the import is done (VTK segfaulted when interrupted mid
    import, exit 139)."""

    def __init__(self, loader):
        self._loader = loader

    def __getattr__(self, name):
        return getattr(self._loader, name)

    def create_module(self, spec):
        global _defer_depth
        _defer_depth += 1
        try:
            return self._loader.create_module(spec)
        finally:
            _defer_depth -= 1

    def exec_module(self, module):
        global _defer_depth
        _defer_depth += 1
        try:
            self._loader.exec_module(module)
        finally:
            _defer_depth -= 1
        _raise_pending()


class _DeferInterruptsFinder:
    """``sys.meta_path`` entry: the imports of VTK/pyvista/Qt/OpenCV/PyAV run with SIGINT and
    SIGTERM deferred (see :class:`_DeferredLoader`)."""

    PACKAGES = frozenset({"vtkmodules", "vtk", "pyvista", "PySide6", "shiboken6", "cv2", "av"})

    def find_spec(self, fullname, path=None, target=None):
        if fullname.partition(".")[0] not in self.PACKAGES:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None:
                break
        else:
            return None
        if (
            spec.loader is not None
            and hasattr(spec.loader, "exec_module")
            and not isinstance(spec.loader, _DeferredLoader)
        ):
            spec.loader = _DeferredLoader(spec.loader)
        return spec

    def invalidate_caches(self):
        pass


_startup_deferred = False


def install_signal_handlers(*, defer: bool = False) -> None:
    """Ctrl+C and SIGTERM raise KeyboardInterrupt (SIGTERM: :class:`Terminated`), deferred
    during native imports. Call first thing, before anything imports VTK. ``defer``: hold them
    until :func:`main` runs (installed while the module itself is still being imported)."""
    global _defer_depth, _startup_deferred
    if threading.current_thread() is not threading.main_thread():
        return
    if defer and not _startup_deferred:
        _startup_deferred = True
        _defer_depth += 1
    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    if not any(isinstance(f, _DeferInterruptsFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _DeferInterruptsFinder())


if __name__ == "__main__" or os.path.basename(sys.argv[0] or "") == "nurbsface":
    # run as the command: catch Ctrl+C / SIGTERM from here on, before the heavy imports below
    # (held until main() runs, where they end the run cleanly)
    install_signal_handlers(defer=True)

from nurbsface import __version__  # noqa: E402 - after the signal handlers, on purpose
from nurbsface.core.errors import NurbsfaceError  # noqa: E402


# --------------------------------------------------------------------------- messages
def error_line(exc_or_text) -> str:
    """The one line the user sees for an error: temporaries renamed to the real output,
    control characters escaped, at most :data:`MAX_MESSAGE` characters."""
    from nurbsface.core.atomic import scrub_temp_names
    from nurbsface.core.errors import one_line

    if isinstance(exc_or_text, OSError) and not isinstance(exc_or_text, NurbsfaceError):
        exc = exc_or_text
        name = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        text = f"{name}{exc.strerror or exc}"
    else:
        text = str(exc_or_text)
    if len(text) > 4 * MAX_MESSAGE:
        text = text[: 2 * MAX_MESSAGE] + text[-2 * MAX_MESSAGE :]
    text = one_line(scrub_temp_names(text))
    if len(text) > MAX_MESSAGE:
        half = MAX_MESSAGE // 2 - 2
        text = f"{text[:half]} ... {text[-half:]}"
    return text


def _error(exc_or_text) -> int:
    print(f"nurbsface: error: {error_line(exc_or_text)}", file=sys.stderr)
    return 1


class OneLineParser(argparse.ArgumentParser):
    """argparse with a one-line usage error (exit 1) instead of the usage block."""

    def error(self, message):
        print(
            f"{self.prog}: error: {error_line(message)} (see {self.prog} --help)", file=sys.stderr
        )
        raise SystemExit(1)


# --------------------------------------------------------------------------- the display
def _x_display_opens(display: str, timeout: float = 4.0) -> bool | None:
    """True/False when libxcb can tell whether the X display answers; None when unknown."""
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("xcb") or "libxcb.so.1"
    try:
        lib = ctypes.CDLL(name)
    except OSError:
        return None
    lib.xcb_connect.restype = ctypes.c_void_p
    lib.xcb_connect.argtypes = [ctypes.c_char_p, ctypes.c_void_p]
    lib.xcb_connection_has_error.argtypes = [ctypes.c_void_p]
    lib.xcb_disconnect.argtypes = [ctypes.c_void_p]
    result: list[bool] = []

    def probe():
        conn = lib.xcb_connect(display.encode(), None)
        ok = bool(conn) and lib.xcb_connection_has_error(conn) == 0
        if conn:
            lib.xcb_disconnect(conn)
        result.append(ok)

    t = threading.Thread(target=probe, daemon=True)
    t.start()
    t.join(timeout)
    return result[0] if result else False


def _display_problem() -> str | None:
    """Why the editor cannot open a window here (None when it can, or when unknown)."""
    if not sys.platform.startswith("linux"):
        return None
    platform = os.environ.get("QT_QPA_PLATFORM", "")
    display = os.environ.get("DISPLAY")
    if platform and not platform.startswith("xcb"):
        return None
    if not display:
        if os.environ.get("WAYLAND_DISPLAY") and not platform:
            return None
        return "no display found (DISPLAY is not set)"
    if _x_display_opens(display) is False:
        return f"cannot open the display {display!r} (DISPLAY is set but no X server answers there)"
    return None


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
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
    problem = _display_problem()
    if problem is not None and problem.startswith("no display"):
        print(
            f"nurbsface: {problem}, so the editor cannot open a window.\n"
            "  Run it on a desktop, or on a virtual screen: xvfb-run -a nurbsface\n"
            f"{HEADLESS_HINT}",
            file=sys.stderr,
        )
        # Not an error of the user's: the install worked and the headless commands are ready.
        return 0
    if problem is not None:
        return _error(
            f"{problem}: the editor cannot open a window; run it on a desktop, "
            "on a virtual screen (xvfb-run -a nurbsface), or use the headless "
            "commands (nurbsface --help)"
        )
    try:
        from nurbsface.app.main import run_editor
    except ImportError as exc:  # Qt or VTK cannot load (e.g. a system GL library is missing)
        print(f"nurbsface: the editor is not available: {exc}\n{HEADLESS_HINT}", file=sys.stderr)
        return 3
    return run_editor(args.project)


def _is_project_arg(arg: str) -> bool:
    """An editor argument that is a project: a path that exists or a name ending in .json."""
    if arg.lower().endswith(".json"):
        return True
    try:
        return Path(arg).exists()
    except (OSError, ValueError):
        return False


def _unknown_command(arg: str, known: list[str]) -> int:
    near = difflib.get_close_matches(arg, known, n=1, cutoff=0.5)
    hint = (
        f"; did you mean {near[0]!r}?"
        if near
        else f" (commands: {', '.join(known)}; a project file must exist or end in .json)"
    )
    return _error(f"unknown command {arg!r}{hint}")


def _show_warning(message, category, filename, lineno, file=None, line=None):
    from nurbsface.core.errors import NurbsfaceWarning

    if issubclass(category, NurbsfaceWarning):
        print(f"nurbsface: warning: {error_line(message)}", file=sys.stderr)
    else:
        _default_showwarning(message, category, filename, lineno, file, line)


_default_showwarning = None


def _quiet_numpy() -> None:
    """Degenerate input (a zero-area triangle, an empty track) is handled by the code that
    meets it; numpy's RuntimeWarnings about it would only flood stderr. A
    :class:`~nurbsface.core.errors.NurbsfaceWarning` prints as one ``warning:`` line."""
    import warnings

    global _default_showwarning
    if _default_showwarning is None:
        _default_showwarning = warnings.showwarning
        warnings.showwarning = _show_warning

    warnings.filterwarnings("ignore", category=RuntimeWarning, module=r"numpy(\.|$)")
    warnings.filterwarnings("ignore", category=RuntimeWarning, module=r"nurbsface(\.|$)")


def main(argv: list[str] | None = None) -> int:
    as_script = argv is None
    argv = sys.argv[1:] if argv is None else list(argv)
    global _defer_depth, _startup_deferred
    install_signal_handlers()
    try:
        if _startup_deferred:
            _startup_deferred = False
            _defer_depth -= 1
            _raise_pending()
        rc = _main(argv)
    except KeyboardInterrupt:
        print("nurbsface: interrupted", file=sys.stderr)
        rc = 130
    if rc == 130 and as_script:
        # leave at once: VTK and Qt objects half built when the signal came must not be torn
        # down by the interpreter (the temporaries are already removed)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    return rc


def _main(argv: list[str]) -> int:
    known = [m.rsplit("cmd_", 1)[-1] for m in COMMAND_MODULES]
    if argv and not argv[0].startswith("-") and argv[0] not in known:
        if not _is_project_arg(argv[0]):
            return _unknown_command(argv[0], known)
    if not argv or (not argv[0].startswith("-") and argv[0] not in known):
        try:
            return _editor(argv)
        except NurbsfaceError as exc:
            return _error(exc)
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    _quiet_numpy()
    try:
        return int(args.func(args) or 0)
    except NurbsfaceError as exc:
        return _error(exc)
    except OSError as exc:
        return _error(exc)
    except MemoryError:
        return _error("out of memory (the input asks for more than this machine has)")


if __name__ == "__main__":
    raise SystemExit(main())
