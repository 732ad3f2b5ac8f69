"""Composes the live loop: [replay server] -> source -> runtime (pipeline) -> sinks.

Used by `qtm-live run` and `qtm-live demo`. The labeller runs in one asyncio loop: the source
only enqueues, the runtime consumes, sinks queue and return. A replayed take is served by a
process of its own (replay/process.py), as QTM is a machine of its own: its 100 Hz does not
depend on how busy the labeller is.
"""

from __future__ import annotations

import asyncio
import gc
import logging
import signal
from dataclasses import dataclass, field
from typing import Any

from qtm_live.corrections import CorrectionDesk, CorrectionInbox
from qtm_live.errors import QtmLiveError
from qtm_live.pipeline import Pipeline
from qtm_live.runtime import Runtime
from qtm_live.session import Sink
from qtm_live.source import QtmSource, SourceParams
from qtm_live.stages.base import StageContext

log = logging.getLogger(__name__)


@dataclass
class LiveOptions:
    qtm_host: str = "127.0.0.1"
    qtm_port: int = 22223
    components: str = "3dnolabelsres"
    replay_path: str | None = None
    replay_recording: Any = None  # a Recording to serve instead of a file
    speed: float | None = 1.0  # None = as fast as the client reads
    loop: bool = False
    corrupt_seed: int | None = None
    replay_process: bool = True  # False: serve the replay on this loop (tests)
    ws: bool = True
    ws_host: str = "127.0.0.1"
    ws_port: int = 8765
    ws_max_clients: int = 32
    token: str | None = None
    allowed_origins: tuple[str, ...] = ()
    rt_out_port: int | None = None
    rt_out_host: str = "127.0.0.1"
    redis_url: str | None = None
    redis_prefix: str = "qtm-live"
    lsl_name: str | None = None  # publish as LSL outlets NAME (MoCap) and NAME-events
    console: bool = True
    duration: float | None = None
    exit_at_end: bool = False
    # Bounded lag: a frame that would go out more than this after its receipt is shed when a
    # newer one waits (None: never); likewise one with more than max_waiting_frames behind it.
    max_lag_ms: float | None = 50.0
    max_waiting_frames: int | None = None
    after_publish: str = "thread"  # where the after-publish stages run: thread or process
    source_overrides: dict[str, Any] = field(default_factory=dict)
    # --record DIR: every session's raw.c3d, labelled.c3d, events.jsonl, summary.json
    record_dir: str | None = None
    record_points: int = 128
    record_flush_s: float = 0.5
    record_min_free_mb: float = 100.0


class LiveApp:
    def __init__(self, options: LiveOptions, pipeline: Pipeline, context: StageContext):
        self.options = options
        self.pipeline = pipeline
        self.context = context
        self.replay = None
        self.stream_server = None
        self.rt_out = None
        self.source: QtmSource | None = None
        self.runtime: Runtime | None = None
        self.sinks: list[Sink] = []
        self._tasks: list[asyncio.Task] = []
        # Operator corrections: the WebSocket server queues, the runtime applies them before
        # a frame, and the labelling stages impose the pipeline's pins (qtm_live.corrections).
        self.corrections = CorrectionDesk(
            context.markerset,
            pipeline.operator_pins,
            CorrectionInbox(),
            feedback=pipeline.label_feedback(),
        )

    async def start(self) -> None:
        o = self.options
        host, port = o.qtm_host, o.qtm_port
        recorder = self._start_recorder() if o.record_dir else None
        if o.replay_path or o.replay_recording is not None:
            self.replay = await start_replay(o)
            host, port = "127.0.0.1", self.replay.port
            where = f" (process {self.replay.pid})" if o.replay_process else ""
            print(
                f"replay: serving {o.replay_path or 'recording'} on {self.replay.address}{where}",
                flush=True,
            )
        if o.ws:
            from server.app import StreamServer

            self.stream_server = StreamServer(
                o.ws_host,
                o.ws_port,
                token=o.token,
                allowed_origins=o.allowed_origins,
                max_clients=o.ws_max_clients,
                corrections=self.corrections.inbox,
            )
            await self.stream_server.start()
            self.sinks.append(self.stream_server.sink)
            print(f"dashboard: {self.stream_server.url}", flush=True)
        if o.rt_out_port is not None:
            from server.rt_out import LabelledRtServer

            self.rt_out = LabelledRtServer(
                o.rt_out_host, o.rt_out_port, markerset=self.context.markerset
            )
            await self.rt_out.start()
            self.sinks.append(self.rt_out.sink)
            print(f"labelled RT out: {o.rt_out_host}:{self.rt_out.port}", flush=True)
        if o.redis_url:
            from server.redis_sink import RedisSink

            sink = RedisSink(o.redis_url, prefix=o.redis_prefix)
            await sink.start()
            self.sinks.append(sink)
        if o.lsl_name:
            from server.lsl_sink import LslSink

            lsl = LslSink(o.lsl_name)
            lsl.start()
            self.sinks.append(lsl)
            print(f"LSL: outlets {o.lsl_name!r} (MoCap) and {lsl.events_name!r}", flush=True)
        if o.console:
            from qtm_live.console import ConsoleSink

            self.sinks.append(ConsoleSink())
        overrides = dict(o.source_overrides)
        if self.replay is not None and o.speed is None:
            overrides.setdefault("lossless", True)  # our own replay at max speed: lose nothing
            overrides.setdefault("queue_size", 1024)
        params = SourceParams(host=host, port=port, components=o.components, **overrides)
        self.source = QtmSource(params)
        self.runtime = Runtime(
            self.pipeline,
            self.sinks,
            self.context.markerset,
            source_state=lambda: self.source.state,
            source_drops=self.source.drops,
            on_received=[recorder.on_received] if recorder is not None else (),
            on_decoded=lambda f: self.source.note_frame_number(f.number),
            after_item=self.source.resume_if_drained,
            max_lag_ms=o.max_lag_ms,
            max_waiting_frames=o.max_waiting_frames,
            corrections=self.corrections,
            after_publish=o.after_publish,
        )
        # Everything built so far lives for the whole run: keep it out of the cyclic GC's
        # scans, which otherwise show up as multi-millisecond stalls in the latency tail.
        gc.collect()
        gc.freeze()

    def _start_recorder(self):
        """The recorder, checked (a clear error) before any server or connection starts."""
        from qtm_live.recording import Recorder

        o = self.options
        loop = asyncio.get_running_loop()

        def report(event) -> None:  # from the writer thread: hand over to the live loop
            if self.runtime is not None:
                loop.call_soon_threadsafe(self.runtime.publish_event, event)

        recorder = Recorder(
            o.record_dir,
            point_cap=o.record_points,
            flush_interval=o.record_flush_s,
            min_free_mb=o.record_min_free_mb,
            report=report,
        ).start()
        self.sinks.append(recorder)
        print(f"recording: sessions go to {o.record_dir}", flush=True)
        return recorder

    async def run(self) -> str:
        assert self.source is not None and self.runtime is not None
        src_task = asyncio.create_task(self.source.run(), name="source")
        rt_task = asyncio.create_task(
            self.runtime.run(self.source.queue, stop_on_take_end=self.options.exit_at_end),
            name="runtime",
        )
        self._tasks = [src_task, rt_task]
        waiters = [rt_task]
        if self.options.duration is not None:
            waiters.append(
                asyncio.create_task(asyncio.sleep(self.options.duration), name="duration")
            )
        done, pending = await asyncio.wait(waiters, return_when=asyncio.FIRST_COMPLETED)
        reason = rt_task.result() if rt_task in done else "duration reached"
        await self.source.stop()
        for t in pending:
            t.cancel()
        await asyncio.gather(src_task, *pending, return_exceptions=True)
        if not rt_task.done():
            rt_task.cancel()
            await asyncio.gather(rt_task, return_exceptions=True)
        return reason

    async def close(self) -> None:
        # Stop consuming before the servers go: if run() was interrupted, the source would
        # otherwise see the replay close and start reconnecting during shutdown.
        if self.source is not None:
            await self.source.stop()
        for t in self._tasks:
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        for sink in self.sinks:
            try:
                await sink.aclose()
            except Exception:
                log.exception("closing sink")
        for srv in (self.stream_server, self.rt_out, self.replay):
            if srv is not None:
                try:
                    await srv.close()
                except Exception:
                    log.exception("closing server")


async def start_replay(o: LiveOptions):
    """The replay server of `o`, started: in a process of its own unless `o.replay_process`
    is False. A bad take raises a QtmLiveError naming it, before anything is served."""
    from replay.process import ReplayProcess, ReplaySpec, start_in_process

    spec = ReplaySpec(
        path=o.replay_path,
        recording=o.replay_recording,
        speed=o.speed,
        loop=o.loop,
        corrupt_seed=o.corrupt_seed,
    )
    if not o.replay_process:
        return await start_in_process(spec)
    server = ReplayProcess(spec)
    await server.start()
    return server


async def run_live(options: LiveOptions, pipeline: Pipeline, context: StageContext) -> int:
    app = LiveApp(options, pipeline, context)
    loop = asyncio.get_running_loop()
    main = asyncio.current_task()
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, main.cancel)
        except (NotImplementedError, RuntimeError):
            pass
    try:
        await app.start()
        reason = await app.run()
        print(f"stopped: {reason}", flush=True)
        return 0
    except asyncio.CancelledError:
        print("stopped: interrupted", flush=True)
        return 0
    except OSError as exc:
        raise QtmLiveError(f"cannot start: {exc.strerror or exc}") from None
    finally:
        await app.close()
