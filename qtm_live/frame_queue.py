"""A bounded queue between the network and the pipeline that keeps the newest items.

When the pipeline falls behind, the oldest queued frame is dropped and counted: a live
labeller would rather skip a stale frame than fall further behind. Control items (session
changes, end of take) are never dropped.
"""

from __future__ import annotations

import asyncio
from collections import deque
from typing import Any


class DropOldestQueue:
    """Single-consumer asyncio queue; `put_nowait` never blocks and never raises."""

    def __init__(self, maxsize: int):
        if maxsize < 1:
            raise ValueError("maxsize must be at least 1")
        self.maxsize = maxsize
        self._items: deque[Any] = deque()
        self._frames = 0  # droppable items currently queued
        self._ready = asyncio.Event()
        self.dropped = 0
        self.accepted = 0
        self.last_droppable = False  # whether the item `get` returned last may be shed

    @property
    def frames_waiting(self) -> int:
        """Droppable items (frames) queued now."""
        return self._frames

    def __len__(self) -> int:
        return len(self._items)

    def put_nowait(self, item: Any, *, droppable: bool = True) -> None:
        if droppable:
            if self._frames >= self.maxsize:
                self._drop_oldest_frame()
            self._frames += 1
            self.accepted += 1
        self._items.append((droppable, item))
        self._ready.set()

    def _drop_oldest_frame(self) -> None:
        for i, (droppable, _) in enumerate(self._items):
            if droppable:
                del self._items[i]
                self._frames -= 1
                self.dropped += 1
                return

    def get_nowait(self) -> Any:
        droppable, item = self._items.popleft()
        self.last_droppable = droppable
        if droppable:
            self._frames -= 1
        if not self._items:
            self._ready.clear()
        return item

    async def get(self) -> Any:
        while not self._items:
            await self._ready.wait()
        return self.get_nowait()
