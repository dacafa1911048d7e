"""Entry point of the editor: ``run_editor(project_path) -> exit code`` (called by app/cli.py)."""

from __future__ import annotations

import logging
import sys


def create_window(project_path: str | None = None):
    """Build the main window on the built-in head (or the project); errors appear in the window."""
    from .mainwindow import MainWindow

    win = MainWindow()
    try:
        win.ctl.load_builtin()
    except Exception as exc:  # noqa: BLE001 - the window still opens, with the message
        logging.getLogger(__name__).exception("cannot load the built-in head")
        win.show_error(str(exc))
    if project_path:
        win.file_open(project_path)
    return win


def run_editor(project_path: str | None = None) -> int:
    """Open the editor and run the Qt event loop until the window closes."""
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    from PySide6.QtWidgets import QApplication

    app = QApplication.instance() or QApplication(sys.argv[:1])
    app.setApplicationName("nurbsface")
    app.setOrganizationName("nurbsface")
    win = create_window(project_path)
    win.show()
    _quit_on_signals(app, win)
    code = int(app.exec())
    win.shutdown()  # VTK closed (and its threads joined) before the interpreter tears down
    return code


def _quit_on_signals(app, win) -> None:
    """SIGTERM / Ctrl+C end the editor (after an autosave of unsaved work). The CLI's handler
    raises an exception, which inside a Qt callback is printed and swallowed: the editor kept
    running. Python runs signal handlers only between bytecodes, so a timer wakes it."""
    import signal

    from PySide6.QtCore import QTimer

    def on_signal(signum, _frame):
        try:
            win.ctl.autosave()
        finally:
            win.ask_on_close = False
            win.close()
            app.quit()

    for sig in (signal.SIGTERM, signal.SIGINT):
        try:
            signal.signal(sig, on_signal)
        except (ValueError, OSError):  # not the main thread, or no such signal here
            pass
    tick = QTimer(win)
    tick.setObjectName("signal wake-up")
    tick.timeout.connect(lambda: None)
    tick.start(250)
