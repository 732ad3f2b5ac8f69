"""QTM discovery on UDP 22226: answer a client's broadcast with who we are and our base port.

A request is an 10-byte Discover packet (type 7) ending in the big-endian UDP port to
answer to; the answer is a Discover packet holding a NUL-terminated info text and the
big-endian base port (the little-endian RT port is base + 1). Off unless asked for.
"""

from __future__ import annotations

import asyncio
import logging
import struct

from qtm_live.rt.codec import HEADER, PacketType, encode_packet

log = logging.getLogger("replay.discovery")
DISCOVERY_PORT = 22226


def parse_request(datagram: bytes) -> int | None:
    """The reply port of a discovery request, or None if the datagram is not one."""
    if len(datagram) != 10:
        return None
    size, type_ = HEADER.unpack_from(datagram)
    if size != 10 or type_ != PacketType.DISCOVER:
        return None
    return struct.unpack_from(">H", datagram, 8)[0]


def encode_reply(info: str, base_port: int) -> bytes:
    body = info.encode("utf-8", errors="replace")[:200] + b"\0" + struct.pack(">H", base_port)
    return encode_packet(PacketType.DISCOVER, body)


class DiscoveryResponder(asyncio.DatagramProtocol):
    def __init__(self, rt_port: int, info: str) -> None:
        self.reply = encode_reply(info, max(0, rt_port - 1))
        self.transport: asyncio.DatagramTransport | None = None
        self.answered = 0

    def connection_made(self, transport) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr) -> None:
        port = parse_request(data)
        if port is None or self.transport is None:
            return  # anything else on the port is ignored, never answered
        self.transport.sendto(self.reply, (addr[0], port))
        self.answered += 1


async def start_discovery(
    rt_port: int,
    *,
    info: str = "qtm-live replay",
    host: str = "0.0.0.0",
    port: int = DISCOVERY_PORT,
) -> asyncio.DatagramTransport:
    """Listen for discovery requests; close the returned transport to stop."""
    loop = asyncio.get_running_loop()
    transport, _ = await loop.create_datagram_endpoint(
        lambda: DiscoveryResponder(rt_port, info), local_addr=(host, port), allow_broadcast=True
    )
    return transport
