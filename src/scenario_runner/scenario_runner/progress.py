"""One status line on a terminal for long work; nothing at all when output is not a terminal."""

from __future__ import annotations

import sys
import threading
import time


class ProgressLine:
    """A ``\\r``-rewritten status line, throttled, quiet unless the stream is a terminal.

    Parameters
    ----------
    stream : file, optional
        ``sys.stderr`` by default.
    enabled : bool, optional
        Forces the line on or off; by default on exactly when ``stream`` is a terminal.
    interval : float
        Smallest wall time between two renderings, s (the last one always shows).

    Examples
    --------
    >>> import io
    >>> line = ProgressLine(io.StringIO())  # not a terminal: prints nothing
    >>> line.show("3/8 done"); line.close()
    """

    def __init__(self, stream=None, enabled: bool | None = None, interval: float = 0.2):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.interval = interval
        self._last = 0.0
        self._shown = False
        self._lock = threading.Lock()

    def show(self, text: str, force: bool = False) -> None:
        """Replace the line with ``text`` (at most every ``interval`` unless ``force``)."""
        if not self.enabled:
            return
        with self._lock:
            now = time.monotonic()
            if not force and now - self._last < self.interval:
                return
            self._last = now
            self.stream.write(f"\r\033[K{text}")
            self.stream.flush()
            self._shown = True

    def close(self) -> None:
        """End the line (a newline once something was shown)."""
        if self.enabled and self._shown:
            self.stream.write("\n")
            self.stream.flush()
            self._shown = False


class SweepProgress:
    """How many points of a sweep are done (and how many came from the cache or failed).

    Parameters
    ----------
    stream : file, optional
        ``sys.stderr`` by default.
    enabled : bool, optional
        As for :class:`ProgressLine` (by default on exactly when ``stream`` is a terminal).

    Examples
    --------
    >>> import io
    >>> progress = SweepProgress(io.StringIO(), enabled=True)
    >>> progress.add(2, "sweep"); progress.advance(cached=True, failed=False)
    >>> progress.done, progress.cached, progress.total
    (1, 1, 2)
    """

    def __init__(self, stream=None, enabled: bool | None = None):
        self.line = ProgressLine(stream, enabled)
        self.total = self.done = self.cached = self.failed = 0
        self.label = ""
        self.start = time.perf_counter()
        self._lock = threading.Lock()

    @property
    def enabled(self) -> bool:
        return self.line.enabled

    def add(self, count: int, label: str = "") -> None:
        """``count`` more points to do, under ``label``."""
        with self._lock:
            self.total += count
            self.label = label or self.label
        self._render()

    def advance(self, cached: bool, failed: bool) -> None:
        """One point done."""
        with self._lock:
            self.done += 1
            self.cached += cached
            self.failed += failed
        self._render()

    def _render(self) -> None:
        with self._lock:
            elapsed = time.perf_counter() - self.start
            computed = self.done - self.cached
            rate = computed / elapsed if elapsed > 0 else 0.0
            left = self.total - self.done
            eta = f"{left / rate:4.0f} s" if rate > 0 and left else "   -"
            text = (
                f"{self.label[:28]:<28} {self.done:4d}/{self.total:<4d} "
                f"cached {self.cached:4d}  failed {self.failed:3d}  {rate:5.1f} pts/s  eta {eta}"
            )
        self.line.show(text, force=self.done == self.total)

    def close(self) -> None:
        """End the line."""
        self.line.close()
