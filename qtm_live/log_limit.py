"""A log line that may repeat at frame rate, written at most once per interval.

A stream of malformed packets (or a stage failing on every frame) would otherwise log a
hundred lines a second. The lines held back are counted, and the next line let through says
how many there were; the runtime's stats count every event regardless.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable


class LimitedLog:
    """One kind of repeated message: at most one line per `interval` seconds."""

    def __init__(
        self,
        logger: logging.Logger,
        interval: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.logger = logger
        self.interval = interval
        self.clock = clock
        self.held_back = 0
        self._last: float | None = None

    def log(self, level: int, msg: str, *args: object, exc_info: bool = False) -> bool:
        """Log unless a line went out less than `interval` ago; True when written."""
        now = self.clock()
        if self._last is not None and now - self._last < self.interval:
            self.held_back += 1
            return False
        if self.held_back:
            msg += " (and %d more like it in the last %.1f s)"
            args = (*args, self.held_back, now - self._last)
            self.held_back = 0
        self._last = now
        self.logger.log(level, msg, *args, exc_info=exc_info)
        return True

    def warning(self, msg: str, *args: object) -> bool:
        return self.log(logging.WARNING, msg, *args)

    def exception(self, msg: str, *args: object) -> bool:
        """An error with its traceback (only the lines let through carry one)."""
        return self.log(logging.ERROR, msg, *args, exc_info=True)
