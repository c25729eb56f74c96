"""One-line progress on stderr for long work: which case of how many, cycles done."""

from __future__ import annotations

import sys
import time
from typing import IO


class Progress:
    """One-line progress on stderr: which case of how many, cycles done. At most 1 line/s."""

    def __init__(self, stream: IO[str] | None = None, quiet: bool = False) -> None:
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.tty = self.stream.isatty()
        self.prefix = ""
        self._last = 0.0

    def case(self, i: int, n: int, name: str) -> None:
        self.prefix = f"[{i}/{n}] {name}"
        self.say("starting")

    def say(self, text: str) -> None:
        if not self.quiet:
            print(f"{self.prefix}: {text}", file=self.stream, flush=True)

    def cycles(self, k: int, n: int, force: bool = False) -> None:
        now = time.monotonic()
        if self.quiet or (not force and now - self._last < (0.5 if self.tty else 2.0)):
            return
        self._last = now
        msg = f"{self.prefix}: cycle {k}/{n} ({100.0 * k / max(n, 1):.0f} %)"
        if self.tty:
            print("\r" + msg, file=self.stream, end="\n" if force else "", flush=True)
        else:
            print(msg, file=self.stream, flush=True)
