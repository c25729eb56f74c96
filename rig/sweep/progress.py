"""Progress on stderr: cases done, rate and time left; at most 10 redraws/s on a tty, one line/s
otherwise (logs, CI)."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    def __init__(self, total: int, label: str, stream: TextIO | None = None, enabled: bool = True,
                 done0: int = 0) -> None:
        self.total = total
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.period = 0.1 if self.tty else 1.0
        self.t0 = time.monotonic()
        self.done0 = done0
        self.last = -1e9
        self.drawn = False

    def line(self, done: int) -> str:
        el = time.monotonic() - self.t0
        new = done - self.done0
        rate = new / el if el > 0 else 0.0
        left = (self.total - done) / rate if rate > 0 else float("nan")
        pct = 100.0 * done / self.total if self.total else 100.0
        return (f"{self.label}: {done}/{self.total} cases ({pct:5.1f}%), {rate:7.0f} cases/s, "
                f"{el:6.1f} s elapsed, {left:6.1f} s left")

    def update(self, done: int, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self.last < self.period:
            return
        self.last = now
        if self.tty:
            self.stream.write("\r" + self.line(done) + "\x1b[K")
        else:
            self.stream.write(self.line(done) + "\n")
        self.stream.flush()
        self.drawn = True

    def close(self, done: int) -> None:
        if self.enabled:
            self.update(done, force=True)
            if self.tty:
                self.stream.write("\n")
                self.stream.flush()
