"""What the corrections tests share: a StreamServer taking corrections, with a runtime behind
it that labels frames at about 100 Hz through the real CorrectionDesk."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Iterable

from qtm_live.corrections import CorrectionDesk, CorrectionInbox
from qtm_live.frame import Frame
from qtm_live.markerset import MarkerSet
from qtm_live.pipeline import Pipeline
from qtm_live.runtime import Runtime
from qtm_live.session import SessionInfo
from qtm_live.stages.passthrough import PassThrough
from server.app import StreamServer


@contextlib.asynccontextmanager
async def corrections_live(
    ms: MarkerSet, frames: Iterable[Frame], token: str | None, source: str
) -> AsyncIterator[tuple[StreamServer, CorrectionDesk]]:
    """The server (with `token`) and its desk, while a runtime (pass-through pipeline) labels
    `frames`, one each 10 ms; the desk is built on the pipeline's pins, as the live app does."""
    inbox = CorrectionInbox()
    server = StreamServer("127.0.0.1", 0, token=token, corrections=inbox)
    await server.start()
    pipe = Pipeline([PassThrough()])
    desk = CorrectionDesk(ms, pipe.operator_pins, inbox)
    rt = Runtime(pipe, [server.sink], ms, corrections=desk)
    server.sink.on_session(SessionInfo(markerset=ms, rate=100.0, source=source))

    async def feed() -> None:
        for f in frames:
            rt.handle_frame(f)
            await asyncio.sleep(0.01)

    task = asyncio.create_task(feed())
    try:
        yield server, desk
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        await server.close()
