"""One QUndoCommand adapter around core :class:`~nurbsface.core.commands.Command` objects.

The QUndoStack is the editor's single source of truth for undo/redo (the core ``UndoStack`` is for
the CLI and tests). ``redo() -> cmd.do()``, ``undo() -> cmd.undo()``, ``id() -> cmd.merge_id``,
``mergeWith(o) -> cmd.merge_with(o.cmd)`` (a slider drag is one step); a merged command whose net
effect is nothing (``cmd.obsolete``) is dropped by Qt. :meth:`EditorUndoStack.break_merge` ends a
merge run (called on slider/mouse release).

Errors raised by a command are logged and reported through :attr:`EditorUndoStack.failed` (a Qt
slot must never raise); the failed command is not left on the stack.
"""

from __future__ import annotations

import logging

from PySide6.QtCore import Signal
from PySide6.QtGui import QUndoCommand, QUndoStack

log = logging.getLogger(__name__)


class CoreCommand(QUndoCommand):
    """Adapter: a core Command (duck-typed: do, undo, text, merge_id, merge_with, obsolete)."""

    def __init__(self, cmd, stack: EditorUndoStack):
        super().__init__(getattr(cmd, "text", "") or type(cmd).__name__)
        self.cmd = cmd
        self._stack = stack
        self._merge_serial = stack._serial
        self.error: BaseException | None = None

    def redo(self) -> None:
        try:
            self.cmd.do()
        except Exception as exc:  # noqa: BLE001 - reported, never raised into Qt
            self.error = exc
            self.setObsolete(True)
            self._stack._report(exc)

    def undo(self) -> None:
        try:
            self.cmd.undo()
        except Exception as exc:  # noqa: BLE001
            self._stack._report(exc)

    def id(self) -> int:  # noqa: A003 - Qt API
        mid = getattr(self.cmd, "merge_id", -1)
        return -1 if mid is None else int(mid)

    def mergeWith(self, other) -> bool:  # noqa: N802 - Qt API
        if not isinstance(other, CoreCommand) or other._merge_serial != self._merge_serial:
            return False
        if other.error is not None:
            return False
        try:
            ok = bool(self.cmd.merge_with(other.cmd))
        except Exception:  # noqa: BLE001
            log.exception("merge failed")
            return False
        if ok and getattr(self.cmd, "obsolete", False):
            self.setObsolete(True)
        return ok


class EditorUndoStack(QUndoStack):
    """QUndoStack taking core commands: ``push_command(cmd) -> bool`` (False if it failed)."""

    failed = Signal(str)

    def __init__(self, parent=None):
        super().__init__(parent)
        self._serial = 0

    def push_command(self, cmd) -> bool:
        wrapper = CoreCommand(cmd, self)
        self.push(wrapper)
        return wrapper.error is None

    def document_modified(self) -> bool:
        """True when a command that changes the document lies between the clean state and now.
        Commands whose core command has ``pose_only = True`` (slider poses, expressions: not
        saved in a project) do not count. A stack made unclean by ``resetClean()`` is modified."""
        clean = self.cleanIndex()
        if clean < 0:
            return True
        lo, hi = sorted((clean, self.index()))
        return any(
            not getattr(getattr(self.command(k), "cmd", None), "pose_only", False)
            for k in range(lo, hi)
        )

    def break_merge(self) -> None:
        """The next command will not merge with the current top (end of a drag)."""
        self._serial += 1

    def _report(self, exc: BaseException) -> None:
        log.warning("command failed: %s", exc)
        self.failed.emit(str(exc))
