"""Long run with faults: hours of 100 Hz input at --speed max through the full pipeline and two
WebSocket clients, resident memory sampled, faults injected, every frame accounted for.

    .venv/bin/python bench/bench_longrun.py [--quick] [--frames N] [--json out.json]

Default: 360,000 frames (one hour of 100 Hz input), a 60 s synthetic take looped. Faults:
the RT source killed and restarted (twice, at seeded random times), the second restart
serving the take at a different rate (200 Hz), a WebSocket client that stalls, one that
disconnects mid-message, a burst of 500 ghost points in one frame and a frame with 0 points
(both in every loop of the take). Recovery = time from the fault to the first frame a healthy
client receives with at least 80 % of the usual number of labelled markers.
Determinism: the first loop's labels as received by a client equal `label_recording`'s.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

GHOST_FRAME, EMPTY_FRAME = 1500, 3000  # frame indices within each loop of the take


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def build_take(seconds: float):
    """The looped take, with a 500-ghost burst frame and an empty frame baked in."""
    from qtm_live.c3dio import Recording
    from qtm_live.synth import generate_take

    base = generate_take(
        ["front_crawl", "turn", "backstroke", "treading_clap", "breaststroke", "float_prone"],
        [seconds / 6] * 6, seed=21,
    ).raw
    n, p = base.n_frames, base.n_points
    pos = np.full((n, p + 500, 3), np.nan, np.float32)
    res = np.full((n, p + 500), -1.0, np.float32)
    pos[:, :p], res[:, :p] = base.positions, base.residuals
    rng = np.random.default_rng(3)
    pos[GHOST_FRAME, p:] = rng.uniform([-4000, -7000, 0], [4000, 7000, 4000], (500, 3))
    res[GHOST_FRAME, p:] = 1.0
    pos[EMPTY_FRAME], res[EMPTY_FRAME] = np.nan, -1.0
    labels = list(base.labels) + [f"*{p + i}" for i in range(500)]
    return Recording(labels, base.rate, pos, res, source="longrun take")


class Client:
    """A healthy WebSocket client recording (receipt time, frame number, labelled count)."""

    def __init__(self, url: str, keep_first: int = 0):
        self.url = url
        # (t, session, frame, n labelled) per frame, in a compact array: the bench must not
        # grow by itself, or the labeller's memory slope would be the bench's
        self._log = np.zeros((1 << 16, 4), np.float64)
        self.n = 0
        self.session = 0
        self.sessions = 0
        self.first_loop: dict[int, frozenset] = {}
        self.keep_first = keep_first
        self.stats: dict = {}
        self.task: asyncio.Task | None = None

    @property
    def log(self) -> np.ndarray:
        return self._log[: self.n]

    async def run(self):
        import websockets

        while True:
            try:
                async with websockets.connect(self.url, max_size=2**24) as ws:
                    async for text in ws:
                        t = time.monotonic()
                        msg = json.loads(text)
                        kind = msg["type"]
                        if kind == "frame":
                            markers = msg["markers"]
                            labelled = [(k, v["id"]) for k, v in markers.items() if v and v["status"] == "measured"]
                            if self.n == len(self._log):
                                self._log = np.concatenate([self._log, np.zeros_like(self._log)])
                            self._log[self.n] = (t, self.session, msg["frame"], len(labelled))
                            self.n += 1
                            if self.sessions == 1 and len(self.first_loop) < self.keep_first:
                                self.first_loop.setdefault(msg["frame"], frozenset(labelled))
                        elif kind == "session":
                            self.sessions += 1
                            self.session = msg.get("session_id", self.sessions)
                        elif kind == "stats":
                            self.stats = msg
            except asyncio.CancelledError:
                raise
            except Exception:  # noqa: BLE001 - reconnect like a dashboard would
                await asyncio.sleep(0.2)


async def stalled_client(url: str):
    """Connects and never reads: its queue overflows, it must not slow anyone else."""
    import websockets

    ws = await websockets.connect(url, max_size=2**24, max_queue=1)
    ws.transport.pause_reading()
    return ws


async def abort_mid_message(url: str):
    """Reads a little, then drops the TCP connection without a close frame."""
    import websockets

    ws = await websockets.connect(url, max_size=2**24)
    for _ in range(3):
        await ws.recv()
    ws.transport.abort()


async def main_async(a) -> dict:
    from qtm_live.live import LiveApp, LiveOptions
    from qtm_live.offline import label_recording
    from qtm_live.pipeline import Pipeline, load_pipeline_config
    from qtm_live.stages.base import StageContext
    from replay.server import ReplayServer
    from replay.take import ReplayTake

    take = build_take(60.0)
    loop_len = take.n_frames
    sent = {"n": 0}

    class CountingReplay(ReplayServer):
        async def deliver(self, played):
            sent["n"] += 1
            await super().deliver(played)

    async def start_replay(port: int, rate: float | None = None):
        rec = take if rate is None else type(take)(take.labels, rate, take.positions, take.residuals)
        srv = CountingReplay(ReplayTake.from_recording(rec), port=port, speed=None, loop=True)
        await srv.start()
        return srv

    replay = await start_replay(0)
    port = replay.port
    ctx = StageContext(rate=take.rate)
    config = load_pipeline_config(a.config)
    pipeline = Pipeline.from_config(config, ctx)
    app = LiveApp(LiveOptions(qtm_port=port, ws_port=0, console=False,
                              source_overrides={"lossless": True, "queue_size": 1024}), pipeline, ctx)
    await app.start()
    url = app.stream_server.ws_url
    healthy = [Client(url, keep_first=loop_len), Client(url)]
    for c in healthy:
        c.task = asyncio.create_task(c.run())
    await asyncio.sleep(0.5)
    run_task = asyncio.create_task(app.run())

    rng = random.Random(a.seed)
    total = a.frames
    def mid_loop(frame: int) -> int:  # a fault on the loop boundary would time the take's restart
        return (frame // loop_len) * loop_len + loop_len // 2

    kill_at = sorted(mid_loop(f) for f in rng.sample(range(int(total * 0.3), int(total * 0.9)), 2))
    stall_at, abort_at = mid_loop(int(total * 0.15)), mid_loop(int(total * 0.2)) + loop_len // 4
    faults: list[dict] = []
    rss: list[tuple[float, float, int]] = []
    t_start = time.monotonic()
    next_sample = t_start
    stalled = None
    done_kills = 0
    while True:
        await asyncio.sleep(0.05)
        processed = app.runtime.frames_done
        now = time.monotonic()
        if now >= next_sample:
            rss.append((now - t_start, rss_mb(), processed))
            next_sample += a.sample_s
        if stalled is None and processed >= stall_at:
            stalled = await stalled_client(url)
            faults.append({"fault": "websocket client stalls (never reads)", "t": now, "frame": processed})
        if abort_at and processed >= abort_at:
            await abort_mid_message(url)
            faults.append({"fault": "websocket client drops TCP mid-stream", "t": time.monotonic(), "frame": processed})
            abort_at = 0
        if done_kills < len(kill_at) and processed >= kill_at[done_kills]:
            await replay.close()
            t_kill = time.monotonic()
            await asyncio.sleep(0.5)
            new_rate = 200.0 if done_kills == 1 else None
            replay = await start_replay(port, new_rate)
            faults.append({
                "fault": "RT source killed, restarted after 0.5 s" + (" at 200 Hz (rate change)" if new_rate else ""),
                "t": time.monotonic(), "killed_t": t_kill, "frame": processed, "reconnect": True,
            })
            done_kills += 1
        if processed >= total:
            break
    await app.source.stop()
    await asyncio.gather(run_task, return_exceptions=True)
    wall = time.monotonic() - t_start
    for c in healthy:
        c.task.cancel()
    await asyncio.gather(*(c.task for c in healthy), return_exceptions=True)
    if stalled is not None:
        stalled.transport.abort()
    hub_clients = len(app.stream_server.hub.clients)
    await app.close()
    await replay.close()

    # -- recovery per fault: from its time, the first healthy frame with >= 80 % of the usual labels
    log = healthy[0].log
    times = log[:, 0]
    counts = log[:, 3]
    usual = float(np.median(counts)) if counts.size else 0.0
    good = counts >= 0.8 * usual
    for f in faults:
        i = int(np.searchsorted(times, f["t"]))
        j = i + int(np.argmax(good[i:])) if i < len(good) and good[i:].any() else None
        f["recovery_s"] = None if j is None else round(float(times[j] - f["t"]), 3)
        f["t"] = round(f["t"] - t_start, 1)
        f.pop("killed_t", None)
    # ghost burst and empty frame recur every loop: measure them in the first loop
    first = [tuple(e) for e in log if e[1] == log[0][1]] if len(log) else []
    for idx, name in ((GHOST_FRAME, "burst of 500 ghost points in one frame"), (EMPTY_FRAME, "frame with 0 points")):
        fr = [e for e in first if e[2] - first[0][2] >= idx] if first else []
        rec_s = None
        if fr:
            t0 = fr[0][0]
            ok = [e for e in fr[1:] if e[3] >= 0.8 * usual]
            rec_s = round(ok[0][0] - t0, 3) if ok else None
        faults.append({"fault": name, "frame": idx, "recovery_s": rec_s, "t": None})

    # -- memory slope after warm-up (first 20 % of samples)
    r = np.array(rss)
    warm = r[int(len(r) * 0.2):] if len(r) >= 5 else r
    slope = float(np.polyfit(warm[:, 0] / 60.0, warm[:, 1], 1)[0]) if len(warm) >= 2 else float("nan")

    # -- accounting
    src = app.source
    drops = app.runtime.stats().dropped_frames
    received = src.frames_received
    delivered = app.runtime.frames_done
    accounted = delivered + drops.get("queue_overflow", 0) + drops.get("decode_errors", 0) + drops.get("pipeline_errors", 0)

    # -- determinism: first loop vs an offline run of the same frames
    offline = label_recording(take, Pipeline.from_config(config, StageContext(rate=take.rate)), ctx.markerset,
                              keep_positions=False)
    names = ctx.markerset.labels
    off: dict[int, frozenset] = {}
    for fi in range(loop_len):
        sel = offline.frame == fi
        lab, pts = offline.label[sel], offline.point[sel]
        off[fi] = frozenset((names[l], int(p)) for l, p in zip(lab, pts) if l >= 0)
    live_first = healthy[0].first_loop
    base_no = min(live_first) if live_first else 0
    compared = mismatched = 0
    for no, labs in live_first.items():
        fi = no - base_no
        if fi in off:
            compared += 1
            mismatched += labs != off[fi]

    return {
        "frames_processed": delivered,
        "wall_s": round(wall, 1),
        "frames_per_s": round(delivered / wall, 1),
        "pipeline": [s.name for s in pipeline.stages],
        "rss_mb": [(round(t, 1), round(m, 1), n) for t, m, n in rss],
        "rss_slope_mb_per_min_after_warmup": slope,
        "rss_first_mb": float(r[0, 1]) if len(r) else None,
        "rss_last_mb": float(r[-1, 1]) if len(r) else None,
        "sent_by_replay": sent["n"],
        "received_by_source": received,
        "delivered_by_pipeline": delivered,
        "counted_drops": drops,
        "unaccounted_after_source": received - accounted,
        "lost_in_transit_at_kills": sent["n"] - received,
        "healthy_clients_frames": [c.n for c in healthy],
        "healthy_clients_sessions": [c.sessions for c in healthy],
        "healthy_client_own_drops": healthy[0].stats.get("client_dropped"),
        "clients_left_in_hub_at_end": hub_clients,
        "faults": faults,
        "determinism": {"frames_compared": compared, "frames_differing": mismatched},
    }


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="8,000 frames (80 s of input)")
    ap.add_argument("--frames", type=int, default=360_000)
    ap.add_argument("--sample-s", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--config")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    if a.quick:
        a.frames, a.sample_s = 8_000, 2.0
    res = asyncio.run(main_async(a))
    print(f"long run: {res['frames_processed']} frames in {res['wall_s']} s ({res['frames_per_s']} frames/s), "
          f"pipeline: {', '.join(res['pipeline'])}")
    print(f"  memory: {res['rss_first_mb']:.0f} MB -> {res['rss_last_mb']:.0f} MB, slope after warm-up "
          f"{res['rss_slope_mb_per_min_after_warmup']:+.3f} MB/min ({len(res['rss_mb'])} samples)")
    print(f"  frames: replay sent {res['sent_by_replay']}, source received {res['received_by_source']}, "
          f"pipeline delivered {res['delivered_by_pipeline']}, counted drops {res['counted_drops']}, "
          f"unaccounted {res['unaccounted_after_source']}, in the killed server's buffers {res['lost_in_transit_at_kills']}")
    print(f"  healthy clients got {res['healthy_clients_frames']} frames over {res['healthy_clients_sessions']} sessions")
    print(f"  determinism: {res['determinism']['frames_differing']} of {res['determinism']['frames_compared']} first-loop frames differ from an offline run")
    for f in res["faults"]:
        rec = "not recovered" if f["recovery_s"] is None else f"recovered in {f['recovery_s']:.3f} s"
        print(f"  fault at frame {f['frame']}: {f['fault']}: {rec}")
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=2))
    return res


if __name__ == "__main__":
    main()
