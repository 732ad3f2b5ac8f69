"""The live source: the official qtm-rt client, hardened, reconnecting, feeding a queue.

Guards against the client pitfalls of ../shared/spec/QTM-RT.md:
- we open the socket ourselves with qtm-rt's protocol behind a guard (`_GuardedProtocol`),
  so every byte from the first one is framed and checked by our codec before qtm-rt sees it:
  a size below 8 (an endless loop in qtm-rt), an unknown packet or event type, a Data packet
  whose components do not add up (exceptions or a 2**32-step loop in qtm-rt) drop the
  connection instead; so does a server closing it, at once, not after a timeout;
- every handshake step (connect + version, getstate, getparameters, the first frame) runs
  under our own timeout (qtm-rt has none for some of them) and a failure names the step;
- on_packet only enqueues (never decodes, never raises): decoding happens in the consumer;
- any command that times out ruins qtm-rt's request pairing: the connection is reopened;
- after `streamframes stop` we drain ~150 ms before another command.
Each failed attempt is one warning line: what went wrong, then when we try again.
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
import os
import random
import time
from dataclasses import dataclass
from typing import Literal

import numpy as np
import qtm_rt
from pydantic import BaseModel, ConfigDict, Field
from qtm_rt.protocol import QRTCommandException, QTMProtocol

from qtm_live.errors import ProtocolError
from qtm_live.frame import Frame
from qtm_live.frame_queue import DropOldestQueue
from qtm_live.rates import accuracy_note
from qtm_live.rt.codec import (
    COMPONENT_NAMES,
    ComponentType,
    Packet,
    PacketReader,
    PacketType,
    PayloadError,
    check_data_layout,
    decode_data,
)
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
    # No frame for this long while a take should run: the server is gone. Never less than
    # `silence_periods` frame periods of the stream itself, so a slow take is not "silent".
    silence_timeout: float = Field(default=2.0, gt=0)
    silence_periods: float = Field(default=3.0, gt=0)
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


# What a streaming client can be sent; files (C3D, QTM) and Discover come only when asked for.
_CLIENT_PACKET_TYPES = frozenset(
    {
        PacketType.ERROR,
        PacketType.COMMAND,
        PacketType.XML,
        PacketType.DATA,
        PacketType.NO_MORE_DATA,
        PacketType.EVENT,
    }
)


def check_packet(packet: Packet) -> None:
    """Raise ProtocolError for a framed packet qtm-rt's receiver would choke on."""
    if packet.type not in _CLIENT_PACKET_TYPES:
        raise PayloadError(f"unexpected {packet.type.name} packet (the source never asks for one)")
    if packet.type is PacketType.DATA:
        check_data_layout(packet.payload)
    elif packet.type is PacketType.EVENT:
        packet.event  # noqa: B018 - raises for a wrong size or an unknown event number


class _GuardedProtocol(QTMProtocol):
    """qtm-rt's protocol that only ever sees packets our codec has framed and checked.

    On a protocol violation, or when the server closes the connection, every command still
    waiting fails at once with the reason (qtm-rt would leave them to run out their timeout).
    """

    def __init__(self, *, describe_step, **kwargs):  # type: ignore[no-untyped-def]
        super().__init__(**kwargs)
        self._reader = PacketReader()
        self._describe_step = describe_step  # what the client is doing, for error messages
        self.error: Exception | None = None  # why the connection ended, once it has

    def data_received(self, data: bytes) -> None:
        if self.error is not None:
            return
        packets, framing_error = self._reader.feed_until_error(data)
        for packet in packets:  # one at a time: frames before a bad packet are delivered
            try:
                check_packet(packet)
            except ProtocolError as exc:
                self._violation(exc)
                return
            try:
                super().data_received(packet.encode())
            except Exception as exc:  # noqa: BLE001 - qtm-rt raising would kill the transport
                self._violation(
                    ProtocolError(f"qtm-rt could not handle a {packet.type.name} packet: {exc!r}")
                )
                return
        if framing_error is not None:
            self._violation(framing_error)

    def _violation(self, exc: ProtocolError) -> None:
        self.error = ProtocolError(f"{exc} (during {self._describe_step()})")
        self._fail_waiting(self.error)
        if self.transport is not None:
            self.transport.abort()  # not close(): a hostile server need not read what we send

    def connection_lost(self, exc: Exception | None) -> None:
        if self.error is None:
            how = "" if exc is None else f" ({exc})"
            self.error = ConnectionError(
                f"the server closed the connection{how} during {self._describe_step()}"
            )
        self._fail_waiting(self.error)
        super().connection_lost(exc)

    def _fail_waiting(self, exc: Exception) -> None:
        waiting = list(self.request_queue)
        self.request_queue.clear()
        if self.event_future is not None:
            waiting.append(self.event_future)
            self.event_future = None
        for future in waiting:
            if not future.done():
                future.set_exception(exc)


async def _answered(what: str, coro, timeout: float):  # type: ignore[no-untyped-def]
    """Await one command's answer under our own timeout; the error names the command."""
    try:
        return await asyncio.wait_for(coro, timeout=timeout)
    except TimeoutError:
        raise TimeoutError(f"{what}: no answer in {timeout:g} s") from None


class QtmSource:
    """Connects, streams into `queue`, reconnects. Run `run()` as a task; `stop()` ends it."""

    def __init__(
        self, params: SourceParams, queue: DropOldestQueue | None = None, *, name: str | None = None
    ):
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
        self._step = "connect"  # the handshake step under way, for error messages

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
            self.queue.put_nowait(
                RawFrame(bytes(packet.data), now, self.component), droppable=not lossless
            )
            if lossless and len(self.queue) >= self.queue.maxsize // 2:
                self._pause_reading()
        except Exception:  # noqa: BLE001, S110 - an exception here would tear qtm-rt down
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
        except Exception:  # noqa: BLE001, S110 - a callback or a closing step must never raise
            pass

    def _on_disconnect(self, exc) -> None:
        self._lost.set()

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
                    if isinstance(exc, ProtocolError):
                        self.protocol_errors += 1
                    self.last_error = self._describe(exc)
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
                    log.warning(
                        "%s: %s; giving up after %d attempts", self.name, self.last_error, attempt
                    )
                    self.queue.put_nowait(
                        SourceFinished(f"gave up after {attempt - 1} attempts: {self.last_error}"),
                        droppable=False,
                    )
                    return
                delay = self.retry_delay(attempt)
                self.state = "reconnecting"
                self.reconnects += 1
                log.warning(
                    "%s: %s; reconnecting in %.2f s (attempt %d)",
                    self.name,
                    self.last_error,
                    delay,
                    attempt,
                )
                try:
                    await asyncio.wait_for(self._stop.wait(), timeout=delay)
                except TimeoutError:
                    pass
        finally:
            if self.state != "failed":
                self.state = "stopped"
                self.queue.put_nowait(SourceFinished("stopped"), droppable=False)

    def _describe(self, exc: BaseException) -> str:
        """One line for a failed connection, naming the handshake step where that helps."""
        if isinstance(exc, ProtocolError):
            return f"protocol error: {exc}"
        if isinstance(exc, QRTCommandException):
            return f"{self._step}: the server answered with an error: {exc.value!r}"
        if isinstance(exc, (TimeoutError, ConnectionError)) and str(exc):
            return str(exc)
        return (
            f"{type(exc).__name__}: {exc}"
            if str(exc)
            else f"{type(exc).__name__} during {self._step}"
        )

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

    async def _open(self) -> None:
        """TCP connect and the version exchange, with our guarded protocol from the first byte."""
        p = self.params
        loop = asyncio.get_running_loop()
        self._step = f"connect to {p.host}:{p.port}"

        def protocol() -> _GuardedProtocol:
            return _GuardedProtocol(
                loop=loop,
                on_event=self._on_event,
                on_disconnect=self._on_disconnect,
                describe_step=lambda: self._step,
            )

        try:
            _, proto = await loop.create_connection(protocol, p.host, p.port)
        except OSError as exc:
            if isinstance(exc, TimeoutError):
                raise
            reason = (
                os.strerror(exc.errno)
                if exc.errno and exc.errno > 0
                else (exc.strerror or str(exc))
            )
            raise ConnectionError(f"cannot connect to {p.host}:{p.port}: {reason}") from None
        self._conn = qtm_rt.QRTConnection(proto, timeout=p.command_timeout)
        self._paused = False
        self._step = f"version {p.version}"
        try:
            await proto.set_version(p.version)
        except QRTCommandException as exc:
            raise ConnectionError(
                f"the server refused protocol version {p.version}: {exc.value!r}"
            ) from None

    async def _one_connection(self) -> None:
        p = self.params
        self.state = "connecting"
        self._lost.clear()
        try:
            await asyncio.wait_for(self._open(), timeout=p.connect_timeout)
        except TimeoutError:
            raise TimeoutError(f"{self._step}: no answer in {p.connect_timeout:g} s") from None
        conn = self._conn
        self._step = "getstate"
        await _answered("getstate", conn.get_state(), p.command_timeout)
        self._step = "getparameters"
        xml = await _answered(
            "getparameters", conn.get_parameters(["general", "3d"]), p.command_timeout
        )
        if not isinstance(xml, bytes | str):
            raise ProtocolError(f"getparameters: the reply is a {type(xml).__name__}, not XML")
        params = parse_parameters_xml(
            xml.decode("utf-8", "replace") if isinstance(xml, bytes) else xml
        )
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
        self._step = "streamframes (first frame)"
        await _answered(
            "streamframes (first frame)",
            conn.stream_frames(components=[p.components], on_packet=self._on_packet),
            p.command_timeout,
        )
        self.state = "streaming"
        self._step = "streaming"
        note = accuracy_note(params.frequency)
        if note is None:
            log.info("%s: streaming %s at %.1f Hz", self.name, p.components, params.frequency)
        else:
            log.warning("%s: streaming %s at %s", self.name, p.components, note)
        await self._watch()

    async def _watch(self) -> None:
        """Return when the connection is lost or silent; stay while the take is just over."""
        p = self.params
        rate = self.parameters.frequency if self.parameters is not None else None
        limit = max(p.silence_timeout, p.silence_periods / rate) if rate else p.silence_timeout
        tick = min(0.05, p.silence_timeout / 4)
        while not self._lost.is_set():
            try:
                await asyncio.wait_for(self._lost.wait(), timeout=tick)
            except TimeoutError:
                pass
            if self._paused:
                # We stopped reading ourselves (lossless backpressure): no frame can arrive, so
                # the silence clock starts when reading resumes.
                self._last_packet_ns = time.perf_counter_ns()
            elif self._take_running:
                silent = (time.perf_counter_ns() - self._last_packet_ns) / 1e9
                if silent > limit:
                    raise TimeoutError(f"no frame for {silent:.1f} s while streaming")
            if not self._conn.has_transport():
                break
        if self._stop.is_set():
            return
        error = getattr(getattr(self._conn, "_protocol", None), "error", None)
        raise error or ConnectionError("connection lost while streaming")

    async def _close_connection(self) -> None:
        conn, self._conn = self._conn, None
        if conn is None:
            return
        try:
            if conn.has_transport() and self._stop.is_set():
                await conn.stream_frames_stop()
                await asyncio.sleep(self.params.drain_after_stop)  # late frames land here
        except Exception:  # noqa: BLE001, S110 - a callback or a closing step must never raise
            pass
        try:
            conn.disconnect()
        except Exception:  # noqa: BLE001, S110 - a callback or a closing step must never raise
            pass
