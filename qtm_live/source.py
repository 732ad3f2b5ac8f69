"""The live source: the official qtm-rt client, hardened, reconnecting, feeding a queue.

Guards against the client pitfalls of ../shared/spec/QTM-RT.md:
- connect() and get_state() run under our own timeouts (qtm-rt has none for them);
- on_packet only enqueues (never decodes, never raises): decoding happens in the consumer;
- a byte-stream guard checks packet sizes before qtm-rt sees them (a size below 8 sends
  qtm-rt into an endless loop) and drops the connection instead;
- any command that times out ruins qtm-rt's request pairing: the connection is reopened;
- after `streamframes stop` we drain ~150 ms before another command.
It reconnects when QTM goes away, restarts or goes silent, and reports its state. Every
frame that arrives is either delivered or counted. Reconnect timing: right after a connection
that streamed is lost, QTM is most likely restarting (or a take is being reloaded), so it is
retried at once and then every `fast_retry_interval` for `fast_retry_window` seconds; after
that, and for connections that never streamed, with capped exponential backoff and jitter.
A connection that streamed resets the backoff.
"""

from __future__ import annotations

import asyncio
import logging
import random
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import qtm_rt
from pydantic import BaseModel, ConfigDict, Field

from qtm_live.errors import ProtocolError
from qtm_live.frame import Frame
from qtm_live.frame_queue import DropOldestQueue
from qtm_live.rt.codec import COMPONENT_NAMES, ComponentType, PacketReader, decode_data
from qtm_live.rt.params_xml import TakeParameters, parse_parameters_xml
from qtm_live.source_events import SessionStarted, SourceFinished, TakeEnded, TakeStarted

log = logging.getLogger(__name__)

class SourceParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    host: str = "127.0.0.1"
    port: int = Field(default=22223, ge=1, le=65535)
    components: Literal["3dnolabelsres", "3dnolabels", "3dres", "3d"] = "3dnolabelsres"
    version: str = "1.25"
    connect_timeout: float = Field(default=3.0, gt=0)
    command_timeout: float = Field(default=3.0, gt=0)
    silence_timeout: float = Field(default=2.0, gt=0)  # no frame while a take should run
    backoff_initial: float = Field(default=0.2, gt=0)
    backoff_max: float = Field(default=5.0, gt=0)
    backoff_jitter: float = Field(default=0.25, ge=0, le=1)
    # After losing a connection that streamed: retry at once, then at this interval (jittered)
    # for this long before falling back to the exponential backoff. A refused connect on a
    # LAN costs a round trip, so this is cheap, and it bounds the reconnect delay after a
    # quick QTM/replay restart by one interval instead of the backoff's growing steps.
    fast_retry_interval: float = Field(default=0.1, gt=0)
    fast_retry_window: float = Field(default=5.0, ge=0)
    queue_size: int = Field(default=256, ge=1)
    drain_after_stop: float = Field(default=0.15, ge=0)
    max_attempts: int | None = None  # None: retry forever
    # Lossless: instead of dropping the oldest frames when the pipeline falls behind, stop
    # reading the socket (TCP backpressure). For replays at --speed max, never for live QTM.
    lossless: bool = False


@dataclass(frozen=True, slots=True)
class RawFrame:
    """A Data payload as it came off the wire, decoded later by the consumer."""

    payload: bytes
    received_ns: int
    component: ComponentType

    def to_frame(self) -> Frame:
        data = decode_data(self.payload)
        comp = data.component(self.component)
        if comp is None:
            raise ProtocolError(f"frame {data.frame_number}: no {self.component.name} component")
        pos = comp.positions
        res = comp.residuals
        if hasattr(comp, "ids"):
            ids = comp.ids.astype(np.int64)
        else:  # labelled 3D: one entry per label, NaN when occluded; the label index is the id
            ids = np.arange(pos.shape[0], dtype=np.int64)
        keep = np.isfinite(pos).all(axis=1)
        if not keep.all():
            pos, ids = pos[keep], ids[keep]
            res = None if res is None else res[keep]
        return Frame(
            number=int(data.frame_number),
            timestamp_us=int(data.timestamp_us),
            positions=pos,
            ids=ids,
            residuals=res,
            received_ns=self.received_ns,
        )


class _GuardedReceiver:
    """Sits in front of qtm-rt's receiver: validates packet framing, then passes bytes on."""

    def __init__(self, inner, on_violation):
        self.inner = inner
        self.reader = PacketReader()
        self.on_violation = on_violation

    def data_received(self, data: bytes) -> None:
        try:
            self.reader.feed(data)
        except ProtocolError as exc:
            self.on_violation(exc)
            return
        self.inner.data_received(data)


async def _answered(what: str, coro, timeout: float):  # type: ignore[no-untyped-def]
    """Await one command's answer under our own timeout; the error names the command."""
    try:
        return await asyncio.wait_for(coro, timeout=timeout)
    except TimeoutError:
        raise TimeoutError(f"{what}: no answer in {timeout:g} s") from None


class QtmSource:
    """Connects, streams into `queue`, reconnects. Run `run()` as a task; `stop()` ends it."""

    def __init__(self, params: SourceParams, queue: DropOldestQueue | None = None, *, name: str | None = None):
        self.params = params
        self.queue = queue if queue is not None else DropOldestQueue(params.queue_size)
        self.name = name or f"qtm://{params.host}:{params.port}"
        self.component = COMPONENT_NAMES[params.components]
        self.state = "idle"
        self.session_id = 0
        self.reconnects = 0
        self.connection_failures = 0
        self.protocol_errors = 0
        self.frames_received = 0
        self.frame_number_gaps = 0
        self.last_error: str | None = None
        self.parameters: TakeParameters | None = None
        self._stop = asyncio.Event()
        self._lost = asyncio.Event()
        self._last_packet_ns = 0
        self._last_frame_number: int | None = None
        self._take_running = True
        self._conn = None
        self._paused = False
        self._streamed = False  # the current connection delivered at least one frame
        self.lost_at: float | None = None  # time.monotonic() when a streaming connection last ended
        self.session_started_at: float | None = None  # time.monotonic() of the last SessionStarted
        self._fast_attempts = 0  # attempts made inside the fast-retry window

    # -- callbacks from qtm-rt: tiny, never raise ---------------------------------------
    def _on_packet(self, packet) -> None:
        try:
            now = time.perf_counter_ns()
            self._last_packet_ns = now
            self.frames_received += 1
            self._streamed = True
            self._take_running = True
            # Lossless: never dropped; reading pauses at half the queue, and what one socket
            # read already holds (a few hundred frames at most) may overfill it a little.
            lossless = self.params.lossless
            self.queue.put_nowait(RawFrame(bytes(packet.data), now, self.component), droppable=not lossless)
            if lossless and len(self.queue) >= self.queue.maxsize // 2:
                self._pause_reading()
        except Exception:  # noqa: BLE001 - an exception here would tear qtm-rt down
            pass

    def _pause_reading(self) -> None:
        transport = getattr(getattr(self._conn, "_protocol", None), "transport", None)
        if transport is not None and not self._paused:
            transport.pause_reading()
            self._paused = True

    def resume_if_drained(self) -> None:
        """Called by the consumer after each item: resume reading once the queue has room."""
        if self._paused and len(self.queue) <= self.queue.maxsize // 4:
            transport = getattr(getattr(self._conn, "_protocol", None), "transport", None)
            self._paused = False
            self._last_packet_ns = time.perf_counter_ns()  # silence counts from here
            if transport is not None:
                transport.resume_reading()

    def _on_event(self, event) -> None:
        try:
            name = getattr(event, "name", str(event))
            if name in ("EventRTfromFileStopped", "EventCaptureStopped"):
                self._take_running = False
                self.queue.put_nowait(TakeEnded(name), droppable=False)
            elif name in ("EventRTfromFileStarted", "EventCaptureStarted", "EventConnected"):
                if self.state == "streaming" and name != "EventConnected":
                    self.queue.put_nowait(TakeStarted(name), droppable=False)
                self._take_running = True
                self._last_packet_ns = time.perf_counter_ns()
            elif name == "EventQTMShuttingDown":
                self._lost.set()
        except Exception:  # noqa: BLE001
            pass

    def _on_disconnect(self, exc) -> None:
        self._lost.set()

    def _on_violation(self, exc: ProtocolError) -> None:
        self.protocol_errors += 1
        self.last_error = f"protocol error: {exc}"
        log.warning("%s: %s; dropping the connection", self.name, exc)
        self._lost.set()
        conn = self._conn
        if conn is not None:
            conn.disconnect()

    # -- drop accounting ----------------------------------------------------------------
    def drops(self) -> dict[str, int]:
        return {
            "queue_overflow": self.queue.dropped,
            "frame_number_gaps": self.frame_number_gaps,
            "protocol_errors": self.protocol_errors,
        }

    def note_frame_number(self, number: int) -> None:
        """Called by the consumer per decoded frame; counts gaps in QTM's numbering
        (frame numbers can be stuck in some live modes, so only forward jumps count)."""
        last = self._last_frame_number
        if last is not None and number > last + 1:
            self.frame_number_gaps += number - last - 1
        self._last_frame_number = number

    # -- lifecycle ----------------------------------------------------------------------
    async def run(self) -> None:
        attempt = 0
        try:
            while not self._stop.is_set():
                self._streamed = False
                try:
                    await self._one_connection()
                except asyncio.CancelledError:
                    raise
                except Exception as exc:  # noqa: BLE001 - every failure leads to a reconnect
                    self.connection_failures += 1
                    self.last_error = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                    log.warning("%s: %s", self.name, self.last_error)
                finally:
                    await self._close_connection()
                if self._streamed:
                    # a connection that streamed resets the backoff (it ends by raising, so
                    # this cannot hang on a normal return) and opens the fast-retry window
                    attempt = self._fast_attempts = 0
                    self.lost_at = time.monotonic()
                if self._stop.is_set():
                    break
                attempt += 1
                if self.params.max_attempts is not None and attempt > self.params.max_attempts:
                    self.state = "failed"
                    self.queue.put_nowait(SourceFinished(f"gave up after {attempt - 1} attempts: {self.last_error}"), droppable=False)
                    return
                delay = self.retry_delay(attempt)
                self.state = "reconnecting"
                self.reconnects += 1
                log.info("%s: reconnecting in %.2f s (attempt %d)", self.name, delay, attempt)
                try:
                    await asyncio.wait_for(self._stop.wait(), timeout=delay)
                except asyncio.TimeoutError:
                    pass
        finally:
            if self.state != "failed":
                self.state = "stopped"
                self.queue.put_nowait(SourceFinished("stopped"), droppable=False)

    def retry_delay(self, attempt: int, now: float | None = None) -> float:
        """Seconds before reconnect attempt `attempt` (1 = first after a failure)."""
        p = self.params
        lost = self.lost_at
        now = time.monotonic() if now is None else now
        if lost is not None and now - lost < p.fast_retry_window:
            self._fast_attempts = attempt
            if attempt == 1:
                return 0.0  # the stream just ended: try again at once
            return p.fast_retry_interval * (1 + p.backoff_jitter * (2 * random.random() - 1))
        # past the window the backoff starts from its first step, not from the attempts spent
        return self.backoff_delay(attempt - self._fast_attempts)

    def backoff_delay(self, attempt: int) -> float:
        p = self.params
        base = min(p.backoff_max, p.backoff_initial * (2 ** max(0, attempt - 1)))
        jitter = base * p.backoff_jitter * (2 * random.random() - 1)
        return max(0.0, min(p.backoff_max, base + jitter))

    async def stop(self) -> None:
        self._stop.set()
        self._lost.set()

    async def _one_connection(self) -> None:
        p = self.params
        self.state = "connecting"
        self._lost.clear()
        conn = await asyncio.wait_for(
            qtm_rt.connect(
                p.host, p.port, version=p.version, on_event=self._on_event,
                on_disconnect=self._on_disconnect, timeout=p.command_timeout,
            ),
            timeout=p.connect_timeout,
        )
        if conn is None:
            raise ConnectionError(f"cannot connect to {p.host}:{p.port}")
        self._conn = conn
        self._paused = False
        protocol = conn._protocol  # noqa: SLF001 - the only way to guard qtm-rt's receiver
        protocol._receiver = _GuardedReceiver(protocol._receiver, self._on_violation)  # noqa: SLF001
        await _answered("getstate", conn.get_state(), p.command_timeout)
        xml = await _answered("getparameters", conn.get_parameters(["general", "3d"]), p.command_timeout)
        params = parse_parameters_xml(xml.decode("utf-8", "replace") if isinstance(xml, bytes) else xml)
        if params.frequency is None:
            raise ProtocolError("GetParameters reply has no General/Frequency")
        self.parameters = params
        self.session_id += 1
        self.session_started_at = time.monotonic()
        self._last_frame_number = None
        self.queue.put_nowait(
            SessionStarted(
                rate=params.frequency,
                labels=tuple(lab.name for lab in params.labels),
                axis_up=self.parameters.axis_up,
                source=self.name,
                session_id=self.session_id,
            ),
            droppable=False,
        )
        self._take_running = True
        self._last_packet_ns = time.perf_counter_ns()
        await _answered(
            "streamframes (first frame)",
            conn.stream_frames(components=[p.components], on_packet=self._on_packet),
            p.command_timeout,
        )
        self.state = "streaming"
        log.info("%s: streaming %s at %.1f Hz", self.name, p.components, params.frequency)
        await self._watch()

    async def _watch(self) -> None:
        """Return when the connection is lost or silent; stay while the take is just over."""
        p = self.params
        tick = min(0.05, p.silence_timeout / 4)
        while not self._lost.is_set():
            try:
                await asyncio.wait_for(self._lost.wait(), timeout=tick)
            except asyncio.TimeoutError:
                pass
            if self._paused:
                # We stopped reading ourselves (lossless backpressure): no frame can arrive, so
                # the silence clock starts when reading resumes.
                self._last_packet_ns = time.perf_counter_ns()
            elif self._take_running:
                silent = (time.perf_counter_ns() - self._last_packet_ns) / 1e9
                if silent > p.silence_timeout:
                    raise TimeoutError(f"no frame for {silent:.1f} s while streaming")
            if not self._conn.has_transport():
                break
        if self._stop.is_set():
            return
        raise ConnectionError(self.last_error or "connection lost")

    async def _close_connection(self) -> None:
        conn, self._conn = self._conn, None
        if conn is None:
            return
        try:
            if conn.has_transport() and self._stop.is_set():
                await conn.stream_frames_stop()
                await asyncio.sleep(self.params.drain_after_stop)  # late frames land here
        except Exception:  # noqa: BLE001
            pass
        try:
            conn.disconnect()
        except Exception:  # noqa: BLE001
            pass
