"""The source against a hostile QTM stand-in, one misbehaviour per handshake step.

Each case: the client logs one line that says what went wrong, reconnects with its backoff
(two attempts here), then gives up cleanly, and the event loop never stalls on the way.
Every test is bounded in time twice: asyncio.wait_for for a client that hangs politely, and
pytest's timeout for one that spins inside data_received (which freezes the loop itself).
"""

from __future__ import annotations

import asyncio
import logging
import struct
import time

import pytest

from qtm_live.rt.codec import (
    Event,
    PacketReader,
    PacketType,
    encode_command,
    encode_event,
    encode_packet,
    encode_xml,
)
from qtm_live.source import QtmSource, SourceParams
from qtm_live.source_events import SourceFinished
from tests.fake_qtm import XML, FakeQtm

SILENT = object()  # never answer
CLOSE = object()  # close the connection instead of answering

WELCOME = encode_command("QTM RT Interface connected")
GOOD = {
    "version": encode_command("Version set to 1.25"),
    "getstate": encode_event(Event.RT_FROM_FILE_STARTED),
    "getparameters": encode_xml(XML.format(rate=100.0)),
    "streamframes": FakeQtm(rate=100.0).frame_bytes(1),
}
ZERO_SIZE = struct.pack("<II", 0, 3)
UNKNOWN_TYPE = encode_packet(42, b"abc")


class HostileQtm:
    """Welcome (plus `after_welcome`), then per command the reply in `replies`: bytes, SILENT
    or CLOSE. Commands not named get the good reply."""

    def __init__(self, *, after_welcome: bytes | object = b"", **replies: bytes | object):
        self.after_welcome = after_welcome
        self.replies = {**GOOD, **replies}
        self.connections = 0
        self.commands: list[str] = []
        self.server: asyncio.base_events.Server | None = None
        self.writers: list[asyncio.StreamWriter] = []

    async def start(self) -> HostileQtm:
        self.server = await asyncio.start_server(self._client, "127.0.0.1", 0)
        self.port = self.server.sockets[0].getsockname()[1]
        return self

    async def close(self) -> None:
        self.server.close()
        for w in self.writers:
            w.close()
        await self.server.wait_closed()

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.connections += 1
        self.writers.append(writer)
        writer.write(WELCOME)
        try:
            if self.after_welcome is CLOSE:
                await writer.drain()
                return
            writer.write(self.after_welcome)
            packets = PacketReader()
            while data := await reader.read(4096):
                for pkt in packets.feed(data):
                    if pkt.type != PacketType.COMMAND:
                        continue
                    cmd = pkt.text.strip().lower()
                    self.commands.append(cmd)
                    name = cmd.split()[0] if cmd else ""
                    if cmd == "streamframes stop":
                        continue
                    reply = self.replies.get(name, encode_command("Parse Error"))
                    if reply is CLOSE:
                        return
                    if reply is not SILENT:
                        writer.write(reply)
                await writer.drain()
        except (ConnectionError, asyncio.CancelledError):
            pass
        finally:
            writer.close()


async def _ticker(gaps: list[float]) -> None:
    last = time.monotonic()
    while True:
        await asyncio.sleep(0.01)
        now = time.monotonic()
        gaps.append(now - last)
        last = now


async def _run_hostile(server: HostileQtm, caplog, **kw) -> QtmSource:
    params = {
        "port": server.port,
        "connect_timeout": 0.4,
        "command_timeout": 0.4,
        "silence_timeout": 0.4,
        "backoff_initial": 0.05,
        "backoff_max": 0.1,
        "max_attempts": 1,
    }
    params.update(kw)
    source = QtmSource(SourceParams(**params))
    gaps: list[float] = []
    ticker = asyncio.create_task(_ticker(gaps))
    caplog.set_level(logging.INFO)
    try:
        await asyncio.wait_for(source.run(), 5)
    finally:
        ticker.cancel()
        await server.close()
    assert max(gaps, default=0.0) < 0.5, f"event loop stalled for {max(gaps):.2f} s"
    assert server.connections == 2, "did not reconnect after the first failure"
    assert source.state == "failed" and source.connection_failures == 2
    items = []
    while len(source.queue):
        items.append(source.queue.get_nowait())
    assert isinstance(items[-1], SourceFinished) and "gave up after 1 attempts" in items[-1].reason
    assert not any(r.levelno >= logging.ERROR for r in caplog.records), [
        (r.name, r.getMessage()) for r in caplog.records if r.levelno >= logging.ERROR
    ]
    return source


def _warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]


# (name, server, words the one warning line per attempt must contain)
HANDSHAKE_CASES = [
    ("zero size after welcome", {"after_welcome": ZERO_SIZE}, "packet size 0"),
    (
        "unknown packet type after welcome",
        {"after_welcome": UNKNOWN_TYPE},
        "unknown packet type 42",
    ),
    ("close after welcome", {"after_welcome": CLOSE}, "closed the connection"),
    ("version never answered", {"version": SILENT}, "version 1.25: no answer"),
    ("version refused", {"version": encode_packet(PacketType.ERROR, b"Parse Error\0")}, "refused"),
    ("zero size as version reply", {"version": ZERO_SIZE}, "packet size 0"),
    ("getstate never answered", {"getstate": SILENT}, "getstate: no answer"),
    ("getstate closes", {"getstate": CLOSE}, "closed the connection"),
    (
        "getstate event too long",
        {"getstate": encode_packet(PacketType.EVENT, b"\x08\x08")},
        "event packet payload is 2 bytes",
    ),
    (
        "getstate unknown event",
        {"getstate": encode_packet(PacketType.EVENT, b"\x63")},
        "unknown event number 99",
    ),
    ("getparameters never answered", {"getparameters": SILENT}, "getparameters: no answer"),
    ("getparameters zero size", {"getparameters": ZERO_SIZE}, "packet size 0"),
    ("getparameters not xml", {"getparameters": encode_xml("<QTM_Parameters")}, "not well formed"),
    (
        "getparameters no frequency",
        {"getparameters": encode_xml("<QTM_Parameters_Ver_1.25/>")},
        "Frequency",
    ),
    (  # stages are sized by the rate: refused before any is built (issue 20, item 3)
        "getparameters at 1e7 Hz",
        {"getparameters": encode_xml(XML.format(rate=1e7))},
        "General/Frequency 1e+07 Hz is outside the supported 1-5000 Hz",
    ),
    ("getparameters a data packet", {"getparameters": GOOD["streamframes"]}, "not XML"),
    ("first frame never sent", {"streamframes": SILENT}, "streamframes (first frame): no answer"),
    (
        "first frame has 2**32-1 empty components",
        {
            "streamframes": encode_packet(
                PacketType.DATA, struct.pack("<qII", 0, 1, 2**32 - 1) + struct.pack("<II", 0, 1)
            )
        },
        "component",
    ),
    (
        "first frame too short",
        {"streamframes": encode_packet(PacketType.DATA, b"\0" * 4)},
        "data packet",
    ),
    (
        "first frame of unknown component",
        {
            "streamframes": encode_packet(
                PacketType.DATA, struct.pack("<qII", 0, 1, 1) + struct.pack("<II", 8, 99)
            )
        },
        "component type 99",
    ),
    (
        "a c3d file packet instead of a frame",
        {"streamframes": encode_packet(PacketType.C3D_FILE, b"x")},
        "C3D_FILE",
    ),
]


@pytest.mark.timeout(20)
@pytest.mark.parametrize(
    ("server_kw", "words"), [c[1:] for c in HANDSHAKE_CASES], ids=[c[0] for c in HANDSHAKE_CASES]
)
async def test_hostile_handshake_is_logged_once_and_reconnected(server_kw, words, caplog):
    server = await HostileQtm(**server_kw).start()
    t0 = time.monotonic()
    source = await _run_hostile(server, caplog)
    # two attempts at a 0.4 s timeout at most, one backoff step, and slack for a loaded machine
    assert time.monotonic() - t0 < 2 * (0.4 * 4) + 0.2 + 1.5
    warnings = _warnings(caplog)
    assert len(warnings) == 2, warnings  # one line per failed attempt
    assert all(words in w for w in warnings), warnings
    assert all("\n" not in w for w in warnings)
    assert words in (source.last_error or "")


@pytest.mark.timeout(20)
async def test_zero_size_while_streaming_is_one_line_and_reconnects(caplog):
    """Three good frames, then a size-0 header in the same write: the frames are delivered,
    the connection dropped with one line, and the source comes back (a connection that
    streamed retries at once and resets the backoff, so it never gives up)."""
    frame = GOOD["streamframes"]
    server = await HostileQtm(streamframes=frame * 3 + ZERO_SIZE).start()
    source = QtmSource(
        SourceParams(
            port=server.port,
            connect_timeout=0.4,
            command_timeout=0.4,
            silence_timeout=0.4,
            backoff_initial=0.05,
            max_attempts=1,
        )
    )
    gaps: list[float] = []
    ticker = asyncio.create_task(_ticker(gaps))
    caplog.set_level(logging.INFO)
    task = asyncio.create_task(source.run())
    try:
        t0 = time.monotonic()
        while server.connections < 3:
            assert time.monotonic() - t0 < 5, "did not reconnect"
            await asyncio.sleep(0.01)
    finally:
        await source.stop()
        await asyncio.wait_for(task, 3)
        ticker.cancel()
        await server.close()
    assert max(gaps) < 0.5, f"event loop stalled for {max(gaps):.2f} s"
    assert source.protocol_errors >= 2 and source.frames_received >= 6
    warnings = _warnings(caplog)
    assert len(warnings) == source.connection_failures >= 2, warnings
    assert all("packet size 0" in w for w in warnings), warnings
    assert not any(r.levelno >= logging.ERROR for r in caplog.records)


@pytest.mark.timeout(20)
async def test_refused_connection_is_one_line(caplog):
    server = await HostileQtm().start()
    port = server.port
    await server.close()
    source = QtmSource(
        SourceParams(port=port, connect_timeout=0.4, backoff_initial=0.05, max_attempts=1)
    )
    caplog.set_level(logging.INFO)
    await asyncio.wait_for(source.run(), 5)
    warnings = _warnings(caplog)
    assert len(warnings) == 2 and all(
        f"cannot connect to 127.0.0.1:{port}" in w for w in warnings
    ), warnings
    assert not any(r.levelno >= logging.ERROR for r in caplog.records)
