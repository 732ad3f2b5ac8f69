"""What publishers need to know about the current stream, and the sink interface they implement."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

from qtm_live.frame import Frame
from qtm_live.markerset import MarkerSet


@dataclass(frozen=True)
class SessionInfo:
    """One continuous stream from one source at one rate. A new take or a reconnect to QTM
    starts a new session (`session_id` increments)."""

    markerset: MarkerSet
    rate: float
    source: str
    axis_up: str = "+Z"
    units: str = "mm"
    subject: dict[str, Any] | None = None
    session_id: int = 0
    source_labels: tuple[str, ...] = ()  # labels QTM itself reported (usually none for raw)


@dataclass(frozen=True)
class Revision:
    """A label given earlier to a track is revised from `from_frame` on."""

    track_id: int
    from_frame: int
    old_label: str | None
    new_label: str | None
    reason: str = ""


@dataclass
class Stats:
    """Once-a-second health of the runtime, as published in the stream's stats."""

    input_fps: float = 0.0
    output_fps: float = 0.0
    stages: dict[str, dict[str, float]] = field(default_factory=dict)
    dropped_frames: dict[str, int] = field(default_factory=dict)
    source_state: str = "idle"
    latency_ms: dict[str, float] = field(default_factory=dict)
    disagreement_rate: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)


class Sink(Protocol):
    """Where labelled output goes (WebSocket hub, RT out, Redis, CSV). Calls come from the
    pipeline's consumer task and must not block: a sink queues and returns."""

    def on_session(self, session: SessionInfo) -> None: ...

    def on_frame(self, frame: Frame) -> None: ...

    def on_revision(self, revision: Revision) -> None: ...

    def on_stats(self, stats: Stats) -> None: ...

    async def aclose(self) -> None: ...
