"""Control items a source puts on its queue beside frames."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SessionStarted:
    """A (new) stream began: first connection, reconnection, or a new take."""

    rate: float
    labels: tuple[str, ...]
    axis_up: str
    source: str
    session_id: int


@dataclass(frozen=True)
class TakeEnded:
    """The server said the take is over (RTfromFileStopped / CaptureStopped)."""

    reason: str


@dataclass(frozen=True)
class TakeStarted:
    """The server started a take while we were streaming (a looped file starting over):
    what follows is a new stream, even though frame numbers go on."""

    reason: str


@dataclass(frozen=True)
class SourceFinished:
    """The source will deliver nothing more (stopped by the user or gave up)."""

    reason: str
