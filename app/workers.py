"""Background work on a QThreadPool with progress, result and cancel (ARCHITECTURE.md "Views").

A :class:`Worker` runs ``fn(progress)`` (a pure core function taking a ProgressFn) on a pool
thread and reports through :class:`WorkerSignals`, whose slots run on the GUI thread (queued
connections). :meth:`Worker.cancel` makes the next progress call raise
:class:`~nurbsface.core.errors.Cancelled`, which ends the work with ``cancelled``. Workers never
touch VTK or widgets.
"""

from __future__ import annotations

import logging
import threading
import traceback

from PySide6.QtCore import QObject, QRunnable, QThreadPool, Signal

from nurbsface.core.errors import Cancelled, NurbsfaceError

log = logging.getLogger(__name__)


class WorkerSignals(QObject):
    progress = Signal(int, int, str)  # done, total, label
    finished = Signal(object)  # the result
    failed = Signal(str)  # one-line message
    cancelled = Signal()
    done = Signal()  # after any of the three above


class Worker(QRunnable):
    def __init__(self, fn, name: str = "work"):
        super().__init__()
        self.fn = fn
        self.name = name
        self.signals = WorkerSignals()
        self._cancel = threading.Event()
        self.running = False
        self.setAutoDelete(False)  # the owner keeps it until ``done``

    def cancel(self) -> None:
        self._cancel.set()

    @property
    def cancel_requested(self) -> bool:
        return self._cancel.is_set()

    def _progress(self, done: int, total: int, label: str = "") -> None:
        if self._cancel.is_set():
            raise Cancelled(f"{self.name} cancelled")
        self.signals.progress.emit(int(done), int(total), str(label))

    def run(self) -> None:  # on a pool thread
        self.running = True
        try:
            result = self.fn(self._progress)
        except Cancelled:
            self.signals.cancelled.emit()
        except (NurbsfaceError, OSError, ValueError) as exc:
            self.signals.failed.emit(str(exc) or type(exc).__name__)
        except Exception as exc:  # noqa: BLE001 - reported, never raised into Qt
            log.error("%s failed:\n%s", self.name, traceback.format_exc())
            self.signals.failed.emit(f"{self.name} failed: {type(exc).__name__}: {exc}")
        else:
            if self._cancel.is_set():
                self.signals.cancelled.emit()
            else:
                self.signals.finished.emit(result)
        finally:
            self.running = False
            self.signals.done.emit()


def pool() -> QThreadPool:
    return QThreadPool.globalInstance()


_KEEP: list[tuple[Worker, list]] = []  # (worker, [time done]) kept alive past run()'s return


def start(worker: Worker) -> None:
    """Start ``worker`` on the global pool and keep it alive until the pool is surely done with
    it (QThreadPool still reads the runnable just after ``run()`` returns, so the owner dropping
    its reference in the ``done`` slot must not free it)."""
    import time

    now = time.monotonic()
    _KEEP[:] = [(w, t) for w, t in _KEEP if not t or now - t[0] < 5.0]
    stamp: list = []
    worker.signals.done.connect(lambda: stamp.append(time.monotonic()))
    _KEEP.append((worker, stamp))
    pool().start(worker)
