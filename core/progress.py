"""Progress reporting for long work, UI-free.

Long core functions take ``progress: ProgressFn | None``; they call ``progress(done, total, label)``
now and then. A callback may raise :class:`~nurbsface.core.errors.Cancelled` to stop the work (the
editor's cancel button does this); :func:`check` is a no-op helper for ``None``.
"""

from __future__ import annotations

from collections.abc import Callable

ProgressFn = Callable[[int, int, str], None]


def report(progress: ProgressFn | None, done: int, total: int, label: str = "") -> None:
    """Call ``progress`` if given."""
    if progress is not None:
        progress(done, total, label)
