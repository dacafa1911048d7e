"""A terminal progress bar for the CLI: a ``ProgressFn`` that draws on stderr."""

from __future__ import annotations

import sys
import time


class TerminalProgress:
    """Callable ``(done, total, label)``; redraws at most 10 times a second.

    On a terminal it draws one updating line; when stderr is not a terminal (CI, a log file) it
    prints a line at every 10 %. Use as a context manager to finish the line.
    """

    def __init__(self, title: str = "", stream=None, enabled: bool = True):
        self.title = title
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = 0.0
        self._last_decile = -1
        self._t0 = time.perf_counter()
        self._drawn = False

    def __call__(self, done: int, total: int, label: str = "") -> None:
        if not self.enabled:
            return
        total = max(int(total), 1)
        frac = min(max(done / total, 0.0), 1.0)
        now = time.perf_counter()
        if self.tty:
            if now - self._last < 0.1 and done < total:
                return
            self._last = now
            width = 30
            fill = int(round(frac * width))
            el = now - self._t0
            eta = el / frac - el if frac > 0 else 0.0
            text = (
                f"\r{self.title} [{'#' * fill}{'.' * (width - fill)}] {done}/{total} "
                f"{frac * 100:5.1f}%  {el:5.1f}s elapsed, {eta:5.1f}s left {label}"
            )
            self.stream.write(text[:160].ljust(100))
            self.stream.flush()
            self._drawn = True
        else:
            dec = int(frac * 10)
            if dec != self._last_decile:
                self._last_decile = dec
                self.stream.write(f"{self.title} {done}/{total} ({frac * 100:.0f}%) {label}\n")
                self.stream.flush()

    def close(self) -> None:
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
