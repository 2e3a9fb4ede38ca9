"""The progress line of a farm run: frames done of the total, failures, the rate and the time
left. On a terminal it is redrawn in place; into a file or a pipe it is one line per change."""
from __future__ import annotations

import sys
import time


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class Progress:
    def __init__(self, total: int, skipped: int = 0, stream=None, label: str = "ptree farm"):
        self.total, self.skipped, self.label = total, skipped, label
        self.stream = stream if stream is not None else sys.stdout
        self.done = self.failed = self.retried = 0
        self.t0 = time.monotonic()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    @property
    def todo(self) -> int:
        return self.total - self.skipped

    def rate(self) -> float:
        """Frames per minute so far (this run's frames only)."""
        dt = time.monotonic() - self.t0
        return 60.0 * (self.done + self.failed) / dt if dt > 0 else 0.0

    def line(self) -> str:
        finished = self.done + self.failed
        left = self.todo - finished
        r = self.rate()
        eta = _clock(60.0 * left / r) if r > 0 and left > 0 else ("0:00:00" if not left else "?")
        parts = [f"{self.skipped + self.done}/{self.total} frames done"]
        if self.skipped:
            parts.append(f"{self.skipped} already complete")
        parts.append(f"{self.failed} failed")
        if self.retried:
            parts.append(f"{self.retried} retried")
        parts.append(f"{r:.1f} frames/min, ETA {eta}")
        return f"{self.label}: " + ", ".join(parts)

    def update(self, ok=None, retried: bool = False) -> None:
        if retried:
            self.retried += 1
        elif ok:
            self.done += 1
        elif ok is not None:
            self.failed += 1
        self.show()

    def show(self) -> None:
        text = self.line()
        if self.tty:
            self.stream.write("\r" + text + "\x1b[K")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
