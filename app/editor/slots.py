"""The one slot guard: a Qt slot or timer callback never raises into Qt.

``guarded(fn, report)`` returns a slot calling ``fn`` with the signal's arguments (or none, with
``args=False``, for ``QAction.triggered``'s ``checked``); an exception is logged and its one-line
text goes to ``report`` (the message bar, the controller's ``error`` signal).
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable

log = logging.getLogger("nurbsface.app")


def guarded(
    fn: Callable, report: Callable[[str], object], *, args: bool = True, what: str = "slot"
) -> Callable:
    """``fn`` wrapped so that it never raises (see the module docstring)."""

    @functools.wraps(fn)
    def slot(*a):
        try:
            return fn(*a) if args else fn()
        except Exception as exc:  # noqa: BLE001 - a Qt slot never raises
            log.exception("%s failed", what)
            report(str(exc) or type(exc).__name__)
            return None

    return slot
