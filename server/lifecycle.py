"""The lifecycle both output servers share: `async with`, a `sink` once started, a `port`.

`StreamServer` (WebSocket) and `LabelledRtServer` (QTM RT out) are each a listening server
that hands the runtime a Sink after `start()`. This base holds the lines they had in common,
so the two cannot drift apart (e.g. one raising a clear error for `sink` before `start()`
and the other returning None).
"""

from __future__ import annotations

from typing import Any, Self


class SinkServer:
    """Subclasses implement `start()`, `close()` and `_bound_port()`, set `self._sink` in
    `start()` and `self.requested_port` in `__init__`."""

    requested_port: int
    _sink: Any = None

    async def start(self) -> None:
        raise NotImplementedError

    async def close(self) -> None:
        raise NotImplementedError

    def _bound_port(self) -> int | None:
        """The port actually listened on, None before `start()`."""
        raise NotImplementedError

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def sink(self) -> Any:
        if self._sink is None:
            raise RuntimeError(f"{type(self).__name__}.sink is available after `await start()`")
        return self._sink

    @property
    def port(self) -> int:
        bound = self._bound_port()
        return self.requested_port if bound is None else bound
