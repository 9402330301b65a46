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
