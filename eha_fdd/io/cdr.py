"""Bulk decoding of the contract's CDR messages: ``header.stamp`` and one float field of many at once.

A recording holds millions of messages of a few fixed shapes (same ``frame_id``, same array
lengths), so the messages of one byte length are decoded as rows of one uint8 matrix (gathered
from where they lie: a mapped file), each field a strided column. The shape is worked out from the first
message by the CDR rules (4-byte encapsulation header, alignment relative to the end of that
header) and every other one is checked to have the same length fields; messages that differ,
big-endian ones and anything the walk cannot follow are decoded one by one by ``rosbags``
(``deserialize_cdr``), which also raises for damaged bytes. Either way the values are those of
``rosbags``, bit for bit (tested).
"""
from __future__ import annotations

import math
import struct

import numpy as np

# message layouts as a list of field kinds, and the field holding the wanted value
_HEADER, _STRINGS, _DOUBLES, _DOUBLE = "header", "strings", "doubles", "double"
LAYOUTS = {
    "sensor_msgs/msg/JointState": [_HEADER, _STRINGS, _DOUBLES, _DOUBLES, _DOUBLES],
    "geometry_msgs/msg/WrenchStamped": [_HEADER] + [_DOUBLE] * 6,
    "sensor_msgs/msg/FluidPressure": [_HEADER, _DOUBLE, _DOUBLE],
}
FIELDS = {  # (msgtype, field name) -> index in LAYOUTS; arrays give their first element, NaN if empty
    ("sensor_msgs/msg/JointState", "position"): 2,
    ("sensor_msgs/msg/JointState", "velocity"): 3,
    ("sensor_msgs/msg/JointState", "effort"): 4,
    ("geometry_msgs/msg/WrenchStamped", "wrench.force.x"): 1,
    ("sensor_msgs/msg/FluidPressure", "fluid_pressure"): 1,
}
_LE = b"\x00\x01"   # CDR_LE encapsulation


class _Shape:
    """Where one message's fields are: offsets of its length fields (with their values), of its
    string bytes (must be ASCII, or ``rosbags`` decides), of the stamp and of the wanted value.
    """

    def __init__(self, row: bytes, msgtype: str, field: int, fields: tuple[int, ...] = (), strict: bool = True):
        self.lengths: list[tuple[int, int]] = []
        self.text: list[int] = []
        self.value: int | None = None
        self.values: list[int | None] = [None] * len(fields)   # offsets of ``fields`` (MessageDecoder)
        pos = 4

        def align(p: int, n: int) -> int:
            return 4 + (p - 4 + n - 1) // n * n

        def u32(p: int) -> int:
            if p + 4 > len(row):
                raise _Irregular
            n = int.from_bytes(row[p:p + 4], "little")
            self.lengths.append((p, n))
            return n

        def string(p: int) -> int:
            p = align(p, 4)
            n = u32(p)
            self.text += range(p + 4, p + 4 + max(n - 1, 0))
            return p + 4 + n

        for k, kind in enumerate(LAYOUTS[msgtype]):
            if kind == _HEADER:
                pos = align(pos, 4)
                self.stamp = pos
                pos = string(pos + 8)
            elif kind == _STRINGS:
                pos = align(pos, 4)
                count = u32(pos)
                pos += 4
                for _ in range(count):
                    pos = string(pos)
            elif kind == _DOUBLES:
                pos = align(pos, 4)
                count = u32(pos)
                pos = align(pos + 4, 8) if count else pos + 4
                if k == field and count:
                    self.value = pos
                if k in fields and count:
                    self.values[fields.index(k)] = pos
                pos += 8 * count
            else:
                pos = align(pos, 8)
                if k == field:
                    self.value = pos
                if k in fields:
                    self.values[fields.index(k)] = pos
                pos += 8
        # rosbags accepts up to 3 bytes of padding after the last field, and no fewer bytes; rclpy's
        # serializer (Fast-CDR) may leave more after an empty array, which ``strict=False`` allows
        if not (len(row) - 3 if strict else 0) <= pos <= len(row):
            raise _Irregular


class _Irregular(Exception):
    """The first row of a group does not follow the layout: decode the group one by one."""


class Buffer:
    """Bytes (``u8``, a uint8 array: a mapped file, joined messages) and views of them as
    little-endian unsigned integers of 2, 4 and 8 bytes starting at every offset: one field of
    many records (an MCAP index, SQLite cells) is then one gather at their offsets.
    """

    def __init__(self, u8: np.ndarray):
        self.u8 = u8
        self.views = {n: np.ndarray((max(len(u8) - n + 1, 0),), f"<u{n}", buffer=u8, strides=(1,))
                      for n in (2, 4, 8)}


def decode_at(buf: Buffer, starts: np.ndarray, size: int, msgtype: str, field: str,
              store) -> tuple[np.ndarray, np.ndarray]:
    """``header.stamp`` in ns (int64) and the value of ``field`` (float64, NaN for an empty array)
    of the messages of ``size`` bytes at the offsets ``starts`` of ``buf``.
    """
    index = FIELDS[(msgtype, field)]
    n = len(starts)
    stamps, values = np.empty(n, dtype=np.int64), np.empty(n, dtype=float)
    if n == 0:
        return stamps, values
    rows = rows_at(buf.u8, starts, size)
    try:
        shape = _Shape(rows[0].tobytes(), msgtype, index)
    except _Irregular:
        ok = np.zeros(n, dtype=bool)
    else:
        ok = (rows[:, 0] == _LE[0]) & (rows[:, 1] == _LE[1])
        for offset, length in shape.lengths:
            ok &= column(rows, offset, "<u4") == length
        for offset, high_bits in _text_words(shape.text, size):   # ASCII: no high bit set
            ok &= (column(rows, offset, "<u8") & high_bits) == 0
        good = rows if ok.all() else rows[ok]
        stamps[ok] = (column(good, shape.stamp, "<i4").astype(np.int64) * 1_000_000_000
                      + column(good, shape.stamp + 4, "<u4"))
        values[ok] = math.nan if shape.value is None else column(good, shape.value, "<f8")
    for k in np.flatnonzero(~ok).tolist():
        stamps[k], values[k] = decode_one(rows[k].tobytes(), msgtype, field, store)
    return stamps, values


def _text_words(text: list[int], size: int) -> list[tuple[int, np.uint64]]:
    """(offset, the high bits of the ``text`` bytes in it) of 8-byte words of a ``size``-byte
    message covering its ``text`` offsets: a field a word, not a byte, checked per message.
    """
    words: list[tuple[int, int]] = []
    for p in sorted(text):
        if not words or p >= words[-1][0] + 8:
            words.append((max(min(p, size - 8), 0), 0))
        offset, mask = words[-1]
        words[-1] = offset, mask | 0x80 << 8 * (p - offset)
    return [(offset, np.uint64(mask)) for offset, mask in words]


def rows_at(u8: np.ndarray, starts: np.ndarray, size: int) -> np.ndarray:
    """Bytes [start, start + size) of each message, as the rows of a matrix: a strided view of
    ``u8`` when they are evenly spaced (a recorder writing fixed-size messages in turn), else one
    copy (an item of ``size`` bytes taken at each start, from a view of one at every offset: a
    copy per message, not per byte).
    """
    step = int(starts[1] - starts[0]) if len(starts) > 1 else size
    if step > 0 and np.all(np.diff(starts) == step):
        return np.lib.stride_tricks.as_strided(u8[int(starts[0]):], shape=(len(starts), size), strides=(step, 1),
                                               writeable=False)
    if size == 0:
        return np.zeros((len(starts), 0), dtype=np.uint8)
    items = np.ndarray((len(u8) - size + 1,), f"V{size}", buffer=u8, strides=(1,))
    return items[starts].view(np.uint8).reshape(len(starts), size)


def column(rows: np.ndarray, offset: int, dtype: str) -> np.ndarray:
    """One little-endian field of every row, as a copy (read through a strided, unaligned view:
    rows need only have contiguous bytes).
    """
    return rows[:, offset:offset + np.dtype(dtype).itemsize].view(dtype)[:, 0].copy()


def decode_sized(buf: Buffer, starts: np.ndarray, sizes: np.ndarray, msgtype: str, field: str,
                 store) -> tuple[np.ndarray, np.ndarray]:
    """As ``decode_at`` for messages of any byte lengths ``sizes``, a length at a time."""
    if len(sizes) and sizes[0] == sizes[-1] and (sizes == sizes[0]).all():   # the usual case: one shape
        return decode_at(buf, starts, int(sizes[0]), msgtype, field, store)
    stamps, values = np.empty(len(starts), dtype=np.int64), np.empty(len(starts), dtype=float)
    for size in np.unique(sizes).tolist():
        pick = sizes == size
        stamps[pick], values[pick] = decode_at(buf, starts[pick], size, msgtype, field, store)
    return stamps, values


def joined(raws) -> tuple[Buffer, np.ndarray, np.ndarray]:
    """A list of messages (bytes) as one ``Buffer``, with each message's offset and length in it."""
    lengths = np.fromiter(map(len, raws), dtype=np.int64, count=len(raws))
    return Buffer(np.frombuffer(b"".join(raws), dtype=np.uint8)), np.cumsum(lengths) - lengths, lengths


def decode_many(raws, msgtype: str, field: str, store) -> tuple[np.ndarray, np.ndarray]:
    """As ``decode_at`` for a list of messages (bytes) of any lengths, in their order."""
    return decode_sized(*joined(raws), msgtype, field, store)


def header_stamp_ns(header) -> int:
    """A message header's stamp in integer nanoseconds."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def decode_one(raw: bytes, msgtype: str, field: str, store) -> tuple[int, float]:
    """One message through ``rosbags`` (the reference the bulk path is tested against)."""
    msg = store.deserialize_cdr(raw, msgtype)
    stamp = header_stamp_ns(msg.header)
    if field == "wrench.force.x":
        return stamp, float(msg.wrench.force.x)
    values = getattr(msg, field)
    if isinstance(values, float):
        return stamp, values
    return stamp, float(values[0]) if len(values) else math.nan


class MessageDecoder:
    """``header.stamp`` [ns] and float fields of single serialized messages of one type, as the
    live nodes take them (rclpy ``raw=True``): the layout is worked out once per byte length by
    the rules of ``decode_at`` (``_Shape``) and then read with ``struct``; a message whose
    length fields differ from its layout's, a big-endian one or one the walk cannot follow goes
    through ``deserialize(raw)`` (a message object: rclpy's ``deserialize_message`` live, raising
    for damaged bytes). Bytes after the last field are allowed (rclpy leaves up to 8 after an empty
    array). ``fields`` are indexes into ``LAYOUTS[msgtype]``; an empty array field reads NaN.
    """

    def __init__(self, msgtype: str, fields: tuple[int, ...], deserialize):
        self.msgtype, self.fields = msgtype, tuple(fields)
        self._deserialize = deserialize
        self._shapes: dict[int, tuple | None] = {}   # byte length -> (checks, stamp offset, value offsets)

    def _shape(self, raw: bytes):
        try:
            shape = _Shape(raw, self.msgtype, -1, self.fields, strict=False)
        except _Irregular:
            return None
        if any(raw[k] >= 0x80 for k in shape.text):
            return None
        checks = tuple(shape.lengths)
        return checks, shape.stamp, tuple(shape.values)

    def __call__(self, raw: bytes) -> tuple[int, tuple[float, ...]]:
        n = len(raw)
        shape = self._shapes.get(n, False)
        if shape is False:
            shape = self._shapes[n] = self._shape(raw) if raw[:2] == _LE else None
        if shape is not None and raw[:2] == _LE:
            checks, stamp, offsets = shape
            if all(_U32.unpack_from(raw, p)[0] == length for p, length in checks):
                sec, nanosec = _STAMP.unpack_from(raw, stamp)
                return sec * 1_000_000_000 + nanosec, tuple(
                    math.nan if p is None else _F8.unpack_from(raw, p)[0] for p in offsets)
        return self._slow(raw)

    def _slow(self, raw: bytes) -> tuple[int, tuple[float, ...]]:
        msg = self._deserialize(raw)
        return header_stamp_ns(msg.header), tuple(_field(msg, PATHS[self.msgtype][k]) for k in self.fields)


# the message path of each entry of LAYOUTS (None: the header or a name list)
PATHS = {
    "sensor_msgs/msg/JointState": (None, None, "position", "velocity", "effort"),
    "geometry_msgs/msg/WrenchStamped": (None, *(f"wrench.{part}.{axis}" for part in ("force", "torque")
                                                for axis in "xyz")),
    "sensor_msgs/msg/FluidPressure": (None, "fluid_pressure", "variance"),
}


def _field(msg, path: str) -> float:
    value = msg
    for name in path.split("."):
        value = getattr(value, name)
    if isinstance(value, float):
        return value
    return float(value[0]) if len(value) else math.nan


def header_frame_id(raw: bytes) -> bytes | None:
    """``header.frame_id`` (bytes, without the NUL) of a serialized message whose first field is a
    ``std_msgs/Header`` (every stamped message of the contract), either CDR endianness; None if the
    bytes are too short to hold it. Offsets: 4-byte encapsulation, the stamp's 8, the string's length.
    """
    if len(raw) < 16:
        return None
    n = int.from_bytes(raw[12:16], "little" if raw[1] & 1 else "big")
    return raw[16:15 + n] if 0 < n <= len(raw) - 16 else None


_U32 = struct.Struct("<I")
_F8 = struct.Struct("<d")
_STAMP = struct.Struct("<iI")


def encode_wrench_stamped(stamp_ns: int, frame_id: str, values) -> bytes:
    """A ``geometry_msgs/msg/WrenchStamped`` as little-endian CDR (what rclpy's serializer
    writes, tested equal): force x, y, z then torque x, y, z from ``values``, for
    ``Publisher.publish`` of serialized bytes (no Python message object built).
    """
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    text = frame_id.encode() + b"\0"
    head = struct.pack(f"<4siII{len(text)}s", b"\x00\x01\x00\x00", sec, nanosec, len(text), text)
    pad = -(len(head) - 4) % 8                 # doubles align to 8 from the end of the 4-byte encapsulation
    return head + bytes(pad) + struct.pack("<6d", *values)
