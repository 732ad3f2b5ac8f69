"""Fan-out benchmark: 50 WebSocket clients at 100 Hz, one deliberately stalled.

    .venv/bin/python bench/bench_fanout.py [--clients 50] [--stalled 1] [--seconds 30] [--rate 100]

(`--clients 101 --stalled 100`: issue 20's case, a hundred clients that never read and one
that does.)

The server (StreamServer + its sink) runs in this process, fed by a 100 Hz producer task that
stands in for the pipeline's consumer: it calls `sink.on_frame` with synthetic 21-marker frames
(plus 4 ghosts). The clients run in a child process (their JSON parsing must not be billed
to the server's event loop); one of them connects and never reads.

Reported (medians and p99 over the run):
  * per-client delivery: frames received / frames published for each healthy client;
  * the healthy clients' latency, publish (on_frame) to the client's receive, both on
    CLOCK_MONOTONIC (perf_counter_ns is system-wide on Linux, so it spans the two processes);
  * the stalled client's drops as counted by the hub;
  * the sink's per-frame cost (time inside on_frame) and the producer's wake-up lag (how
    late the 100 Hz loop runs, i.e. what the fan-out's socket writes add to the pipeline's
    latency on a shared event loop), each with and without the clients connected.
Target: the healthy clients get every frame, and the added latency is under 1 ms.
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from qtm_live.frame import Frame
from qtm_live.markerset import load_markerset
from qtm_live.session import SessionInfo
from server.app import StreamServer


def make_frames(ms, n: int) -> list[Frame]:
    rng = np.random.default_rng(0)
    base = ms.tpose_array
    frames = []
    for k in range(n):
        pos = np.vstack([base + rng.normal(0, 2, base.shape), rng.uniform(-2000, 2000, (4, 3))])
        frames.append(
            Frame(
                number=k,
                timestamp_us=k * 10_000,
                positions=pos,
                ids=np.arange(25),
                labels=np.concatenate([np.arange(21), np.full(4, -1)]),
                confidences=rng.uniform(0.8, 1.0, 25),
            )
        )
    return frames


async def produce(
    server: StreamServer, frames: list[Frame], rate: float, published: dict[int, int] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Publish frames at `rate`; return on_frame durations (us) and wake-up lags (ms)."""
    period = 1.0 / rate
    cost, lag = [], []
    published = {} if published is None else published
    t0 = time.perf_counter()
    for k, f in enumerate(frames):
        due = t0 + k * period
        now = time.perf_counter()
        if due > now:
            await asyncio.sleep(due - now)
        woke = time.perf_counter()
        lag.append((woke - due) * 1e3)
        f = f.evolve(received_ns=time.perf_counter_ns())
        a = time.perf_counter_ns()
        published[f.number] = a
        server.sink.on_frame(f)
        cost.append((time.perf_counter_ns() - a) / 1e3)
    return np.array(cost), np.array(lag)


def clients_process(url: str, n: int, n_stalled: int, seconds: float, ready, result_q) -> None:
    """Child process: n - n_stalled reading clients and n_stalled stalled ones; report frames
    per reading client and, for the first, the receive time of every frame by number."""

    async def reader(i: int, counts: list[int], times: dict, done: asyncio.Event) -> None:
        import json

        from websockets.asyncio.client import connect

        async with connect(url, max_size=None) as ws:
            counts[i] = 0
            while not done.is_set():
                try:
                    raw = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                if raw.startswith('{"type":"frame"'):
                    counts[i] += 1
                    if i == 0:
                        times[json.loads(raw)["frame"]] = time.perf_counter_ns()

    async def stalled(done: asyncio.Event) -> None:
        """Never reads. A small receive buffer (a slow tablet on Wi-Fi, say) makes the server's
        outbox for it overflow within the run rather than after megabytes of kernel buffers."""
        import socket
        from urllib.parse import urlsplit

        from websockets.asyncio.client import connect

        parts = urlsplit(url)
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.connect((parts.hostname, parts.port))
        sock.setblocking(False)
        async with connect(url, sock=sock, max_queue=1):
            await done.wait()

    async def main() -> None:
        counts = [-1] * (n - n_stalled)
        times: dict[int, int] = {}
        done = asyncio.Event()
        tasks = [asyncio.create_task(stalled(done)) for _ in range(n_stalled)]
        tasks += [asyncio.create_task(reader(i, counts, times, done)) for i in range(len(counts))]
        while min(counts) < 0:
            await asyncio.sleep(0.05)
        ready.set()
        await asyncio.sleep(seconds)
        done.set()
        await asyncio.gather(*tasks, return_exceptions=True)
        result_q.put((counts, times))

    asyncio.run(main())


def summary(name: str, a: np.ndarray, unit: str) -> str:
    return f"{name}: median {np.median(a):.3f} {unit}, p99 {np.percentile(a, 99):.3f} {unit}, max {a.max():.3f} {unit}"


async def run(n_clients: int, seconds: float, rate: float, n_stalled: int = 1) -> None:
    ms = load_markerset()
    n_frames = int(seconds * rate)
    frames = make_frames(ms, n_frames)
    server = StreamServer("127.0.0.1", 0, client_queue=256, max_clients=n_clients)
    await server.start()
    server.sink.on_session(SessionInfo(markerset=ms, rate=rate, source="bench"))
    size = len(server.hub.encode_frame(frames[0]))

    # 1. Without clients.
    cost0, lag0 = await produce(server, frames, rate)

    # 2. With clients: they connect first, then the producer runs a little shorter than the
    # clients' window, so every published frame can arrive before they stop.
    ctx = mp.get_context("spawn")
    ready, result_q = ctx.Event(), ctx.Queue()
    window = seconds + 1.5
    proc = ctx.Process(
        target=clients_process, args=(server.ws_url, n_clients, n_stalled, window, ready, result_q)
    )
    proc.start()
    while not ready.is_set():
        await asyncio.sleep(0.05)
    assert len(server.hub.clients) == n_clients, len(server.hub.clients)
    published: dict[int, int] = {}
    cost1, lag1 = await produce(server, frames, rate, published)
    # stalled clients still connected (those past the send timeout have been disconnected)
    by_drops = sorted(server.hub.clients, key=lambda c: c.dropped, reverse=True)
    still_stalled = n_stalled - server.timed_out
    stalled_all, healthy = by_drops[:still_stalled], by_drops[still_stalled:]
    stalled = stalled_all[0] if stalled_all else None
    healthy_drops = sorted(c.dropped for c in healthy)
    counts, times = await asyncio.to_thread(result_q.get, True, window + 30)
    latency = np.array([(t - published[k]) / 1e6 for k, t in times.items() if k in published])
    await asyncio.to_thread(proc.join, 10)
    await server.close()

    delivery = np.array(counts) / n_frames
    print(
        f"fan-out benchmark: {n_clients} clients ({n_clients - n_stalled} reading, {n_stalled} stalled), {rate:.0f} Hz, "
        f"{n_frames} frames ({seconds:.0f} s), frame message {size} bytes, client queue 256"
    )
    print(
        f"healthy clients: delivery rate median {np.median(delivery):.4f}, min {delivery.min():.4f}, "
        f"clients with every frame {int((delivery == 1.0).sum())}/{len(counts)}; "
        f"hub-counted drops on healthy clients: max {healthy_drops[-1] if healthy_drops else 0}"
    )
    if stalled is not None:
        dropped, sent_stalled = stalled.dropped, stalled.sent
        print(
            f"stalled client: {dropped} frames dropped by its bounded queue, {sent_stalled} handed to its "
            f"socket before it filled ({dropped + sent_stalled + len(stalled.frames)} accounted of {n_frames})"
        )
    print(
        f"stalled clients disconnected after taking nothing for {server.send_timeout:g} s: "
        f"{server.timed_out} of {n_stalled}"
    )
    if latency.size:
        print(summary("healthy client latency, on_frame to its receive", latency, "ms"))
    print(summary("sink on_frame cost without clients", cost0, "us"))
    print(summary("sink on_frame cost with clients   ", cost1, "us"))
    print(summary("producer wake-up lag without clients", lag0, "ms"))
    print(summary("producer wake-up lag with clients   ", lag1, "ms"))
    added = (np.median(cost1) - np.median(cost0)) / 1e3 + (np.median(lag1) - np.median(lag0))
    added99 = (np.percentile(cost1, 99) - np.percentile(cost0, 99)) / 1e3 + (
        np.percentile(lag1, 99) - np.percentile(lag0, 99)
    )
    print(
        f"added pipeline latency from {n_clients} clients (on_frame + loop lag): median {added:.3f} ms, "
        f"p99 {added99:.3f} ms (target < 1 ms)"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--seconds", type=float, default=30.0)  # the stalled socket takes ~14 s to fill
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--stalled", type=int, default=1, help="how many of the clients never read")
    args = ap.parse_args()
    asyncio.run(run(args.clients, args.seconds, args.rate, args.stalled))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
