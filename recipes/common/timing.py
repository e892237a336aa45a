"""The run's wall clock, continued across resumes."""

from __future__ import annotations

import time


class Timer:
    """Seconds since it started plus ``offset`` (a resumed run's time before its checkpoint)."""

    def __init__(self, offset: float = 0.0):
        self.offset = offset
        self.start = time.perf_counter()

    def __call__(self) -> float:
        return self.offset + time.perf_counter() - self.start
