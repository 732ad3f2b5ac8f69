"""End-to-end latency: replay server send -> qtm-rt source -> pipeline -> WebSocket client.

    .venv/bin/python bench/bench_e2e.py [--seconds 20] [--config configs/pipeline.yaml] [--json out.json]

One process, one clock (time.perf_counter_ns): the replay server stamps each frame as it
writes it to the socket, a real websockets client stamps its labelled frame on receipt.
Paced at the take's rate (100 Hz). Targets: median < 3 ms, p99 < 10 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


async def measure(seconds: float, config: str | None, take=None) -> dict:
    import websockets

    from qtm_live.live import LiveApp, LiveOptions
    from qtm_live.pipeline import Pipeline, load_pipeline_config
    from qtm_live.stages.base import StageContext
    from replay.server import ReplayServer
    from replay.take import ReplayTake

    if take is None:
        from qtm_live.synth import generate_take

        take = generate_take(["front_crawl", "treading_clap"], [seconds / 2, seconds / 2], seed=5).raw
    sent: dict[int, int] = {}

    class StampingReplay(ReplayServer):
        async def deliver(self, played):
            sent[played.number] = time.perf_counter_ns()
            await super().deliver(played)

    replay = StampingReplay(ReplayTake.from_recording(take), port=0, speed=1.0)
    await replay.start()
    ctx = StageContext(rate=take.rate)
    pipeline = Pipeline.from_config(load_pipeline_config(config), ctx)
    app = LiveApp(
        LiveOptions(qtm_port=replay.port, ws_port=0, console=False, exit_at_end=True),
        pipeline, ctx,
    )
    await app.start()
    received: dict[int, int] = {}

    async def client():
        async with websockets.connect(app.stream_server.ws_url, max_size=2**22) as ws:
            async for text in ws:
                t = time.perf_counter_ns()
                msg = json.loads(text)
                if msg.get("type") == "frame":
                    received[msg["frame"]] = t

    ctask = asyncio.create_task(client())
    await asyncio.sleep(0.3)  # client connected before the take flows
    try:
        await app.run()
    finally:
        ctask.cancel()
        await asyncio.gather(ctask, return_exceptions=True)
        await app.close()
        await replay.close()
    common = sorted(set(sent) & set(received))
    lat = np.array([(received[n] - sent[n]) / 1e6 for n in common])
    st = app.runtime.stats()
    return {
        "frames_sent": len(sent),
        "frames_received_by_client": len(received),
        "median_ms": float(np.median(lat)) if lat.size else None,
        "p99_ms": float(np.percentile(lat, 99)) if lat.size else None,
        "max_ms": float(lat.max()) if lat.size else None,
        "pipeline_delay_frames": pipeline.delay_frames,
        "stages": {k: v for k, v in st.stages.items()},
        "latency_samples_ms": [round(float(x), 4) for x in lat],
        "stage_samples_ms": {
            k: [round(x / 1e6, 5) for x in t.samples] for k, t in pipeline.timers.items()
        },
        "stage_names": [s.name for s in pipeline.stages],
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--quick", action="store_true", help="10 s take")
    ap.add_argument("--config")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    res = asyncio.run(measure(10.0 if a.quick else a.seconds, a.config))
    print(
        f"end-to-end latency (replay send -> WebSocket receipt, 100 Hz, stages: {', '.join(res['stage_names'])}): "
        f"median {res['median_ms']:.2f} ms, p99 {res['p99_ms']:.2f} ms, max {res['max_ms']:.2f} ms; "
        f"{res['frames_received_by_client']}/{res['frames_sent']} frames received; declared delay {res['pipeline_delay_frames']} frames"
    )
    for k, v in res["stages"].items():
        print(f"  stage {k}: median {v['median_ms']:.3f} ms, p99 {v['p99_ms']:.3f} ms")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    main()
