"""Peers for bench_e2e.py, each in its own process like QTM and a dashboard would be.

    python bench/e2e_peers.py replay TAKE.c3d PORTFILE STAMPS.json SECONDS
    python bench/e2e_peers.py client WS_URL STAMPS.json

Both stamp with time.perf_counter_ns, which on Linux is CLOCK_MONOTONIC: one clock for every
process on the machine, so stamps from different processes subtract.
"""

from __future__ import annotations

import asyncio
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


async def replay(take: str, portfile: str, out: str, seconds: float) -> None:
    from qtm_live.c3dio import read_c3d
    from replay.server import ReplayServer
    from replay.take import ReplayTake

    rec = read_c3d(take)
    rec = rec.slice_frames(0, min(rec.n_frames, int(seconds * rec.rate)))
    sent: dict[int, int] = {}

    class Stamping(ReplayServer):
        async def deliver(self, played):
            sent[played.number] = time.perf_counter_ns()
            await super().deliver(played)

    srv = Stamping(ReplayTake.from_recording(rec), port=0, speed=1.0, on_client=lambda line: None)
    await srv.start()
    Path(portfile).write_text(str(srv.port))
    while len(sent) < rec.n_frames:
        await asyncio.sleep(0.2)
    await asyncio.sleep(1.0)
    Path(out).write_text(json.dumps(sent))
    await srv.close()


async def client(url: str, out: str) -> None:
    import websockets

    got: dict[int, int] = {}
    try:
        async with websockets.connect(url, max_size=2**22) as ws:
            async for text in ws:
                t = time.perf_counter_ns()
                if text.startswith('{"type":"frame"'):
                    got[json.loads(text)["frame"]] = t
    except websockets.ConnectionClosed:
        pass
    finally:
        Path(out).write_text(json.dumps(got))


if __name__ == "__main__":
    kind = sys.argv[1]
    if kind == "replay":
        asyncio.run(replay(sys.argv[2], sys.argv[3], sys.argv[4], float(sys.argv[5])))
    else:
        asyncio.run(client(sys.argv[2], sys.argv[3]))
