"""A one-line progress bar on stderr with samples per second (no dependency)."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, total: int, unit: str = "spp", enabled: bool = True, stream=None,
                 width: int = 28):
        self.total = max(int(total), 1)
        self.unit = unit
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.width = width
        self.start = time.perf_counter()
        self.is_tty = getattr(self.stream, "isatty", lambda: False)()

    def update(self, done: int, samples_per_second: float) -> None:
        if not self.enabled or not self.is_tty:
            return
        frac = min(done / self.total, 1.0)
        bar = "#" * int(frac * self.width) + "." * (self.width - int(frac * self.width))
        elapsed = time.perf_counter() - self.start
        eta = elapsed / frac - elapsed if frac > 0 else float("inf")
        self.stream.write(f"\r[{bar}] {done}/{self.total} {self.unit}  "
                          f"{samples_per_second / 1e6:6.2f} M samples/s  "
                          f"elapsed {elapsed:5.1f} s  eta {eta:5.1f} s ")
        self.stream.flush()

    def close(self, message: str | None = None) -> None:
        if not self.enabled:
            return
        if self.is_tty:
            self.stream.write("\n")
        if message:
            self.stream.write(message + "\n")
        self.stream.flush()
