"""Sans-I/O codec of the QTM real-time protocol (little-endian, protocol 1.8 to 1.25).

Packets are `uint32 size` (header included) + `uint32 type` + payload. This module builds
packets (`encode_*`), splits a byte stream into packets (`PacketReader`, fed any chunks, like
h11/websockets), and decodes Data packets into numpy arrays (`decode_data`). It never touches
sockets, asyncio or clocks, so client, server and tests share it.

Errors (all `qtm_live.errors.ProtocolError`):

    ProtocolError
     +-- FramingError      the byte stream cannot be split into packets (size < 8, too large,
     |                     unknown packet type); the stream is lost, close the connection
     +-- PayloadError      one packet is well framed but its payload is malformed
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from qtm_live.errors import ProtocolError

HEADER = struct.Struct("<II")
DATA_HEADER = struct.Struct("<qII")  # timestamp_us, frame_number, component_count
COMPONENT_HEADER = struct.Struct("<II")  # size (header included), type
POINTS_HEADER = struct.Struct("<Ihh")  # marker_count, drop_rate_2d, out_of_sync_rate_2d

# Default largest packet a reader accepts. A 3D no labels residual record is 20 bytes, so 16 MiB
# is ~800k markers per frame: anything larger is a broken size field, not data.
MAX_PACKET_SIZE = 16 * 1024 * 1024

# QTM marks an occluded marker with all bits set; any NaN decodes the same, but we send QTM's.
QTM_NAN = np.array([0xFFFFFFFF], dtype="<u4").view("<f4")[0]


class FramingError(ProtocolError):
    """The byte stream cannot be split into packets; the connection is unusable."""


class PayloadError(ProtocolError):
    """A packet is framed correctly but its payload is malformed."""


class PacketType(IntEnum):
    ERROR = 0
    COMMAND = 1
    XML = 2
    DATA = 3
    NO_MORE_DATA = 4
    C3D_FILE = 5
    EVENT = 6
    DISCOVER = 7
    QTM_FILE = 8


class ComponentType(IntEnum):
    POINTS_3D = 1
    POINTS_3D_NO_LABELS = 2
    ANALOG = 3
    FORCE = 4
    BODY_6D = 5
    BODY_6D_EULER = 6
    POINTS_2D = 7
    POINTS_2D_LINEARIZED = 8
    POINTS_3D_RESIDUAL = 9
    POINTS_3D_NO_LABELS_RESIDUAL = 10
    BODY_6D_RESIDUAL = 11
    BODY_6D_EULER_RESIDUAL = 12
    ANALOG_SINGLE = 13
    IMAGE = 14
    FORCE_SINGLE = 15
    GAZE_VECTOR = 16
    TIMECODE = 17
    SKELETON = 18
    EYE_TRACKER = 19


class Event(IntEnum):
    """QTM event numbers (5 'capture fetching finished' is unused since protocol 1.10)."""

    CONNECTED = 1
    CONNECTION_CLOSED = 2
    CAPTURE_STARTED = 3
    CAPTURE_STOPPED = 4
    CAPTURE_FETCHING_FINISHED = 5
    CALIBRATION_STARTED = 6
    CALIBRATION_STOPPED = 7
    RT_FROM_FILE_STARTED = 8
    RT_FROM_FILE_STOPPED = 9
    WAITING_FOR_TRIGGER = 10
    CAMERA_SETTINGS_CHANGED = 11
    QTM_SHUTTING_DOWN = 12
    CAPTURE_SAVED = 13
    REPROCESSING_STARTED = 14
    REPROCESSING_STOPPED = 15
    TRIGGER = 16


# Component names as they appear in `streamframes` / `getcurrentframe` commands.
COMPONENT_NAMES: dict[str, ComponentType] = {
    "3d": ComponentType.POINTS_3D,
    "3dres": ComponentType.POINTS_3D_RESIDUAL,
    "3dnolabels": ComponentType.POINTS_3D_NO_LABELS,
    "3dnolabelsres": ComponentType.POINTS_3D_NO_LABELS_RESIDUAL,
}

_TEXT_TYPES = (PacketType.ERROR, PacketType.COMMAND, PacketType.XML)


@dataclass(frozen=True)
class Packet:
    """One framed packet: its type and the payload after the 8-byte header."""

    type: PacketType
    payload: bytes

    @property
    def text(self) -> str:
        """Error/Command/XML text without its terminating NUL (one NUL dropped, as QTM sends one)."""
        if self.type not in _TEXT_TYPES:
            raise PayloadError(f"{self.type.name} packet has no text")
        body = self.payload[:-1] if self.payload.endswith(b"\0") else self.payload
        return body.decode("utf-8", errors="replace")

    @property
    def event(self) -> Event:
        """The event number of an Event packet."""
        if self.type is not PacketType.EVENT:
            raise PayloadError(f"{self.type.name} packet is not an event")
        if len(self.payload) != 1:
            raise PayloadError(f"event packet payload is {len(self.payload)} bytes, expected 1")
        try:
            return Event(self.payload[0])
        except ValueError:
            raise PayloadError(f"unknown event number {self.payload[0]}") from None

    def encode(self) -> bytes:
        return encode_packet(self.type, self.payload)


class PacketReader:
    """Incremental packet splitter: `feed(bytes)` returns the packets completed so far.

    After a FramingError the stream cannot be resynchronised, so the reader stays broken and
    raises the same error on every later feed (the caller should close the connection).
    """

    def __init__(self, max_size: int = MAX_PACKET_SIZE) -> None:
        self.max_size = max_size
        self._buffer = bytearray()
        self._error: FramingError | None = None

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a packet."""
        return len(self._buffer)

    def feed(self, data: bytes) -> list[Packet]:
        packets, error = self.feed_until_error(data)
        if error is not None:
            raise error
        return packets

    def feed_until_error(self, data: bytes) -> tuple[list[Packet], FramingError | None]:
        """Like `feed`, but the packets completed before a framing error are returned with
        it, so a client can still deliver the frames that came in the same read."""
        if self._error is not None:
            return [], self._error
        self._buffer += data
        packets: list[Packet] = []
        buf = self._buffer
        start = 0
        try:
            while len(buf) - start >= HEADER.size:
                size, type_ = HEADER.unpack_from(buf, start)
                if size < HEADER.size:
                    raise FramingError(f"packet size {size} is below the 8-byte header")
                if size > self.max_size:
                    raise FramingError(f"packet size {size} exceeds the maximum {self.max_size}")
                try:
                    ptype = PacketType(type_)
                except ValueError:
                    raise FramingError(f"unknown packet type {type_} (size {size})") from None
                if len(buf) - start < size:
                    break
                packets.append(Packet(ptype, bytes(buf[start + HEADER.size : start + size])))
                start += size
        except FramingError as exc:
            self._error = exc
            self._buffer = bytearray()
            return packets, exc
        del buf[:start]
        return packets, None


# -- encoding ---------------------------------------------------------------------------------


def encode_packet(type_: PacketType | int, payload: bytes = b"") -> bytes:
    return HEADER.pack(HEADER.size + len(payload), int(type_)) + payload


def _text(text: str) -> bytes:
    # Every text ends with exactly one NUL: qtm-rt drops the last byte of every reply.
    return text.encode("utf-8") + b"\0"


def encode_command(text: str) -> bytes:
    return encode_packet(PacketType.COMMAND, _text(text))


def encode_error(text: str) -> bytes:
    return encode_packet(PacketType.ERROR, _text(text))


def encode_xml(text: str) -> bytes:
    return encode_packet(PacketType.XML, _text(text))


def encode_event(event: Event | int) -> bytes:
    return encode_packet(PacketType.EVENT, bytes([int(Event(event))]))


def encode_no_more_data() -> bytes:
    return encode_packet(PacketType.NO_MORE_DATA)


# Per-marker record layouts of the four 3D components.
_DT_3D = np.dtype([("xyz", "<f4", (3,))])
_DT_3D_RES = np.dtype([("xyz", "<f4", (3,)), ("residual", "<f4")])
_DT_NOLABELS = np.dtype([("xyz", "<f4", (3,)), ("id", "<i4")])
_DT_NOLABELS_RES = np.dtype([("xyz", "<f4", (3,)), ("id", "<i4"), ("residual", "<f4")])
RECORD_DTYPES: dict[ComponentType, np.dtype] = {
    ComponentType.POINTS_3D: _DT_3D,
    ComponentType.POINTS_3D_RESIDUAL: _DT_3D_RES,
    ComponentType.POINTS_3D_NO_LABELS: _DT_NOLABELS,
    ComponentType.POINTS_3D_NO_LABELS_RESIDUAL: _DT_NOLABELS_RES,
}


def _as_positions(positions) -> np.ndarray:
    arr = np.asarray(positions, dtype=np.float32)
    if arr.size == 0:
        return np.zeros((0, 3), np.float32)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"positions must be (n, 3), got shape {arr.shape}")
    return arr


def _as_vector(values, n: int, dtype, name: str) -> np.ndarray:
    arr = np.asarray(values, dtype=dtype).reshape(-1)
    if arr.shape[0] != n:
        raise ValueError(f"{name} has {arr.shape[0]} entries for {n} markers")
    return arr


def _qtm_nan(values: np.ndarray) -> np.ndarray:
    """Values with every NaN as QTM's all-bits-set NaN (a copy only when there is a NaN)."""
    nan = np.isnan(values)
    if not nan.any():
        return values
    out = values.copy()
    out[nan] = QTM_NAN
    return out


@dataclass(frozen=True, eq=False)
class Points3D:
    """Labelled 3D markers: one entry per label in GetParameters order, NaN when occluded.
    With residuals it is the 3D residual component (9), without them 3D (1)."""

    positions: np.ndarray
    residuals: np.ndarray | None = None
    drop_rate: int = 0  # 2D drop rate, per mille
    out_of_sync_rate: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "positions", _as_positions(self.positions))
        if self.residuals is not None:
            res = _as_vector(self.residuals, len(self.positions), np.float32, "residuals")
            object.__setattr__(self, "residuals", res)

    @property
    def type(self) -> ComponentType:
        return (
            ComponentType.POINTS_3D if self.residuals is None else ComponentType.POINTS_3D_RESIDUAL
        )

    def encode_body(self) -> bytes:
        rec = np.empty(len(self.positions), RECORD_DTYPES[self.type])
        rec["xyz"] = _qtm_nan(self.positions)
        if self.residuals is not None:
            rec["residual"] = _qtm_nan(self.residuals)
        return POINTS_HEADER.pack(len(rec), self.drop_rate, self.out_of_sync_rate) + rec.tobytes()


@dataclass(frozen=True, eq=False)
class Points3DNoLabels:
    """Unidentified 3D markers: only the points present, each with its trajectory id.
    With residuals it is the 3D no labels residual component (10), without them 3D no labels (2)."""

    positions: np.ndarray
    ids: np.ndarray
    residuals: np.ndarray | None = None
    drop_rate: int = 0
    out_of_sync_rate: int = 0

    def __post_init__(self) -> None:
        pos = _as_positions(self.positions)
        object.__setattr__(self, "positions", pos)
        ids = np.asarray(self.ids).reshape(-1)
        if ids.shape[0] != len(pos):
            raise ValueError(f"ids has {ids.shape[0]} entries for {len(pos)} markers")
        if ids.size and (ids.min() < -(2**31) or ids.max() >= 2**31):
            raise ValueError("ids must fit in int32")
        object.__setattr__(self, "ids", ids.astype(np.int32))
        if self.residuals is not None:
            res = _as_vector(self.residuals, len(pos), np.float32, "residuals")
            object.__setattr__(self, "residuals", res)

    @property
    def type(self) -> ComponentType:
        if self.residuals is None:
            return ComponentType.POINTS_3D_NO_LABELS
        return ComponentType.POINTS_3D_NO_LABELS_RESIDUAL

    def encode_body(self) -> bytes:
        rec = np.empty(len(self.positions), RECORD_DTYPES[self.type])
        rec["xyz"] = _qtm_nan(self.positions)
        rec["id"] = self.ids
        if self.residuals is not None:
            rec["residual"] = _qtm_nan(self.residuals)
        return POINTS_HEADER.pack(len(rec), self.drop_rate, self.out_of_sync_rate) + rec.tobytes()


@dataclass(frozen=True, eq=False)
class RawComponent:
    """A component this codec does not interpret (analog, 6D, ...): kept as its body bytes."""

    type: ComponentType
    body: bytes

    def encode_body(self) -> bytes:
        return self.body


Component = Points3D | Points3DNoLabels | RawComponent


def encode_component(component: Component) -> bytes:
    body = component.encode_body()
    return COMPONENT_HEADER.pack(COMPONENT_HEADER.size + len(body), int(component.type)) + body


def encode_data(frame_number: int, timestamp_us: int, components: list[Component]) -> bytes:
    """A Data packet with the components in the given order."""
    if not 0 <= frame_number < 2**32:
        raise ValueError(f"frame number {frame_number} does not fit in uint32")
    parts = [DATA_HEADER.pack(int(timestamp_us), int(frame_number), len(components))]
    parts += [encode_component(c) for c in components]
    return encode_packet(PacketType.DATA, b"".join(parts))


# -- decoding ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class DataPacket:
    timestamp_us: int
    frame_number: int
    components: list[Component] = field(default_factory=list)

    def component(self, type_: ComponentType) -> Component | None:
        """The first component of that type, or None."""
        for c in self.components:
            if c.type == type_:
                return c
        return None


def _decode_points(ctype: ComponentType, body: memoryview, frame: int) -> Component:
    if len(body) < POINTS_HEADER.size:
        raise PayloadError(f"frame {frame}: {ctype.name} component body of {len(body)} bytes")
    count, drop, oos = POINTS_HEADER.unpack_from(body, 0)
    dtype = RECORD_DTYPES[ctype]
    expected = POINTS_HEADER.size + count * dtype.itemsize
    if len(body) != expected:
        raise PayloadError(
            f"frame {frame}: {ctype.name} says {count} markers ({expected} bytes) "
            f"but its body is {len(body)} bytes"
        )
    rec = np.frombuffer(body, dtype=dtype, count=count, offset=POINTS_HEADER.size)
    pos = rec["xyz"].astype(np.float32)  # copies: the packet's bytes may be reused
    res = rec["residual"].astype(np.float32) if "residual" in dtype.names else None
    if "id" in dtype.names:
        return Points3DNoLabels(pos, rec["id"].astype(np.int32), res, drop, oos)
    return Points3D(pos, res, drop, oos)


def check_data_layout(payload: bytes) -> None:
    """Check a Data packet's framing (header, component sizes and types) without decoding
    its points: cheap enough for the receive path, strict enough that a client which walks
    the components itself (qtm-rt) cannot be sent into a long loop or an exception."""
    view = memoryview(payload)
    if len(view) < DATA_HEADER.size:
        raise PayloadError(f"data packet payload of {len(view)} bytes is below its 16-byte header")
    _, frame, count = DATA_HEADER.unpack_from(view, 0)
    if count > (len(view) - DATA_HEADER.size) // COMPONENT_HEADER.size:
        raise PayloadError(f"frame {frame}: {count} components cannot fit in {len(view)} bytes")
    pos = DATA_HEADER.size
    for k in range(count):
        size, ctype_num = COMPONENT_HEADER.unpack_from(view, pos)
        if size < COMPONENT_HEADER.size or pos + size > len(view):
            raise PayloadError(
                f"frame {frame}: component {k + 1} size {size} does not fit the "
                f"{len(view) - pos} bytes left"
            )
        if ctype_num not in _COMPONENT_NUMBERS:
            raise PayloadError(f"frame {frame}: unknown component type {ctype_num}")
        pos += size


_COMPONENT_NUMBERS = frozenset(int(c) for c in ComponentType)


def decode_data(payload: bytes) -> DataPacket:
    """Decode a Data packet payload; unknown-but-valid component types are kept raw."""
    view = memoryview(payload)
    if len(view) < DATA_HEADER.size:
        raise PayloadError(f"data packet payload of {len(view)} bytes is below its 16-byte header")
    timestamp, frame, count = DATA_HEADER.unpack_from(view, 0)
    pos = DATA_HEADER.size
    components: list[Component] = []
    for k in range(count):
        if len(view) - pos < COMPONENT_HEADER.size:
            raise PayloadError(f"frame {frame}: component {k + 1} of {count} is missing")
        size, ctype_num = COMPONENT_HEADER.unpack_from(view, pos)
        if size < COMPONENT_HEADER.size or pos + size > len(view):
            raise PayloadError(
                f"frame {frame}: component {k + 1} size {size} does not fit the "
                f"{len(view) - pos} bytes left"
            )
        try:
            ctype = ComponentType(ctype_num)
        except ValueError:
            raise PayloadError(f"frame {frame}: unknown component type {ctype_num}") from None
        body = view[pos + COMPONENT_HEADER.size : pos + size]
        if ctype in RECORD_DTYPES:
            components.append(_decode_points(ctype, body, frame))
        else:
            components.append(RawComponent(ctype, bytes(body)))
        pos += size
    if pos != len(view):
        raise PayloadError(f"frame {frame}: {len(view) - pos} bytes after the last component")
    return DataPacket(timestamp, frame, components)
