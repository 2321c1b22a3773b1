"""The binary ``/daq/accel`` channel of run log versions 2 and 3: one protobuf message per DAQ block.

Message ``rig.DaqAccel`` (proto3), encoded by hand here (no protobuf package needed to write or
read it; any protobuf decoder, mcap-protobuf-support and Foxglove decode it from the schema, a
serialized ``google.protobuf.FileDescriptorSet`` stored with the channel)::

    message DaqAccel {
      double time_s = 1;               // s since the start of the run (first sample)
      sfixed64 first_sample_index = 2; // index of the block's first sample
      double sample_rate_hz = 3;       // Hz
      bool overrun = 4;                // the DAQ lost samples before this block
      repeated double body_accel_g = 5;  // packed: the block's samples of each channel, g
      repeated double wheel_accel_g = 6; // ... one field per channel, in the order of the
      repeated double road_accel_g = 7;  // channel metadata accel_channels
    }

The writer always writes every field, in field order, fixed-width scalars first: blocks with the
same number of samples have the same byte layout, so :func:`decode_blocks` reads a chunk's
blocks with a few numpy operations instead of one parse per block.
"""

from __future__ import annotations

import struct
from typing import Sequence

import numpy as np

SCHEMA_NAME = "rig.DaqAccel"
SCHEMA_ENCODING = "protobuf"
MESSAGE_ENCODING = "protobuf"

_HEAD = struct.Struct("<BdBqBdBB")  # tags and values of fields 1-4 (29 bytes)
_HEAD_SIZE = _HEAD.size
_HEAD_DTYPE = np.dtype([("tag1", "u1"), ("time_s", "<f8"), ("tag2", "u1"), ("first", "<i8"), ("tag3", "u1"),
                        ("rate", "<f8"), ("tag4", "u1"), ("overrun", "u1")])
""":data:`_HEAD` as a numpy dtype (29 bytes)."""
_FIRST_CHANNEL_FIELD = 5

# descriptor.proto enums
LABEL_OPTIONAL, LABEL_REPEATED = 1, 3
TYPE_DOUBLE, TYPE_BOOL, TYPE_STRING, TYPE_SFIXED64 = 1, 8, 9, 16


def varint(n: int) -> bytes:
    """The protobuf varint encoding of a non-negative int."""
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def field_key(field: int, wire_type: int) -> bytes:
    """The tag (key) of a protobuf field: field number and wire type, as a varint."""
    return varint(field << 3 | wire_type)


def len_field(field: int, payload: bytes) -> bytes:
    """A length-delimited protobuf field (wire type 2)."""
    return field_key(field, 2) + varint(len(payload)) + payload


def int_field(field: int, value: int) -> bytes:
    """A varint protobuf field (wire type 0)."""
    return field_key(field, 0) + varint(value)


def field_descriptor(name: str, number: int, label: int, type_: int) -> bytes:
    """A serialized ``FieldDescriptorProto`` (name, number, label, type, json_name)."""
    # FieldDescriptorProto: name=1, number=3, label=4, type=5, json_name=10
    return (len_field(1, name.encode()) + int_field(3, number) + int_field(4, label)
            + int_field(5, type_) + len_field(10, name.encode()))


def schema_data(channel_names: Sequence[str]) -> bytes:
    """The serialized ``FileDescriptorSet`` of ``rig.DaqAccel`` for these channels (MCAP schema data).

    Parameters
    ----------
    channel_names : sequence of str
        The accelerometer channels, in order (fields 5, 6, ...; g).

    Returns
    -------
    bytes
        A ``FileDescriptorSet`` with one file, ``rig/daq_accel.proto``, package ``rig``.
    """
    fields = [
        field_descriptor("time_s", 1, LABEL_OPTIONAL, TYPE_DOUBLE),
        field_descriptor("first_sample_index", 2, LABEL_OPTIONAL, TYPE_SFIXED64),
        field_descriptor("sample_rate_hz", 3, LABEL_OPTIONAL, TYPE_DOUBLE),
        field_descriptor("overrun", 4, LABEL_OPTIONAL, TYPE_BOOL),
        *(field_descriptor(name, _FIRST_CHANNEL_FIELD + i, LABEL_REPEATED, TYPE_DOUBLE)
          for i, name in enumerate(channel_names)),
    ]
    return descriptor_set("rig/daq_accel.proto", "DaqAccel", fields)


def descriptor_set(file_name: str, message_name: str, fields: Sequence[bytes]) -> bytes:
    """A serialized ``FileDescriptorSet`` of one proto3 file (package ``rig``) holding one message.

    Parameters
    ----------
    file_name : str
        The ``.proto`` file's name, e.g. ``rig/daq_accel.proto``.
    message_name : str
        The message's name in package ``rig``.
    fields : sequence of bytes
        Its fields, from :func:`field_descriptor`.
    """
    message = len_field(1, message_name.encode()) + b"".join(len_field(2, f) for f in fields)  # DescriptorProto
    file = (len_field(1, file_name.encode()) + len_field(2, b"rig") + len_field(4, message)
            + len_field(12, b"proto3"))  # FileDescriptorProto: name, package, message_type, syntax
    return len_field(1, file)  # FileDescriptorSet.file


def encoder(channel_names: Sequence[str]):
    """A function ``encode(record) -> bytes`` for ``/daq/accel`` records with these channels.

    The record holds ``time_s``, ``first_sample_index``, ``sample_rate_hz``, ``overrun`` and one
    sequence (list or numpy array) of samples per channel, g. Other fields are not written.
    Raises ``KeyError`` for a missing field, ``TypeError``/``ValueError``/``struct.error`` for a
    value of the wrong kind.
    """
    names = tuple(channel_names)
    keys = [field_key(_FIRST_CHANNEL_FIELD + i, 2) for i in range(len(names))]  # tag of each channel field
    pack_head = _HEAD.pack
    packers: dict[int, struct.Struct] = {}
    prefixes: dict[int, list[bytes]] = {}

    def encode(record) -> bytes:
        parts = [pack_head(0x09, record["time_s"], 0x11, record["first_sample_index"], 0x19,
                           record["sample_rate_hz"], 0x20, 1 if record["overrun"] else 0)]
        for i, name in enumerate(names):
            samples = record[name]
            if isinstance(samples, np.ndarray):
                data = np.ascontiguousarray(samples, dtype="<f8").tobytes()
            else:
                n = len(samples)
                packer = packers.get(n)
                if packer is None:
                    packer = packers[n] = struct.Struct(f"<{n}d")
                data = packer.pack(*samples)
            n_bytes = len(data)
            prefix = prefixes.get(n_bytes)
            if prefix is None:
                prefix = prefixes[n_bytes] = [k + varint(n_bytes) for k in keys]
            parts.append(prefix[i])
            parts.append(data)
        return b"".join(parts)

    return encode


class BlockLayoutError(ValueError):
    """A ``/daq/accel`` message that is not a block as this module writes it."""


def read_varint(buf: bytes, pos: int) -> tuple[int, int]:
    """The varint at ``buf[pos:]`` and the position after it; :class:`BlockLayoutError` if malformed."""
    value, shift = 0, 0
    while True:
        if pos >= len(buf):
            raise BlockLayoutError("a varint runs past the end of the message")
        b = buf[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, pos
        shift += 7
        if shift > 63:
            raise BlockLayoutError("a varint is longer than 10 bytes")


def _layout(message: bytes, n_channels: int) -> list[tuple[int, int]]:
    """``(offset, byte length)`` of each channel's samples in a message written by :func:`encoder`."""
    if len(message) < _HEAD_SIZE or message[0] != 0x09 or message[9] != 0x11 or message[18] != 0x19 or message[27] != 0x20:
        raise BlockLayoutError("its fixed fields are not as written by the recorder")
    pos = _HEAD_SIZE
    spans = []
    for i in range(n_channels):
        key, pos = read_varint(message, pos)
        if key != (_FIRST_CHANNEL_FIELD + i) << 3 | 2:
            raise BlockLayoutError(f"field {key >> 3} where channel field {_FIRST_CHANNEL_FIELD + i} was expected")
        length, pos = read_varint(message, pos)
        if length % 8 or pos + length > len(message):
            raise BlockLayoutError(f"channel field {_FIRST_CHANNEL_FIELD + i} has a bad length ({length} bytes)")
        spans.append((pos, length))
        pos += length
    if pos != len(message):
        raise BlockLayoutError("it holds more fields than its channels")
    return spans


def decode_blocks(payloads: Sequence[bytes], n_channels: int):
    """Decode ``/daq/accel`` blocks (protobuf, as :func:`encoder` writes them) into numpy arrays.

    Parameters
    ----------
    payloads : sequence of bytes
        The messages, in order.
    n_channels : int
        Number of channels (fields 5, 6, ...).

    Returns
    -------
    tuple
        ``(time_s, first_sample_index, sample_rate_hz, overrun, samples, lengths)``: float,
        int64, float and bool arrays with one element per block, ``samples`` a list (one per
        channel) of float64 arrays of every block's samples concatenated, g, and ``lengths``
        the samples per block (int64).

    Raises
    ------
    BlockLayoutError
        If a message is not a block as :func:`encoder` writes it, or its channels disagree on
        the number of samples.
    """
    sizes = np.fromiter(map(len, payloads), dtype=np.int64, count=len(payloads))
    ends = np.cumsum(sizes)
    return decode_blocks_at(b"".join(payloads), ends - sizes, ends, n_channels)


def message_rows(buf, starts: np.ndarray, size: int) -> np.ndarray:
    """The bytes of equal-size messages inside `buf` as a ``(len(starts), size)`` uint8 array.

    One copy of each message's bytes (rows of a sliding-window view picked by `starts`), no
    per-message Python object and no index array of the messages' size.
    """
    raw = np.frombuffer(buf, dtype=np.uint8)
    if starts.size == 0:
        return np.empty((0, size), dtype=np.uint8)
    if size > raw.size:
        raise ValueError(f"a message of {size} bytes cannot lie in a buffer of {raw.size}")
    if size == 0:
        return np.empty((starts.size, 0), dtype=np.uint8)
    return values_at(raw, starts, np.dtype((np.void, size))).view(np.uint8).reshape(starts.size, size)


def values_at(raw: np.ndarray, starts: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """The values of `dtype` (any itemsize, a structured one too) at the byte offsets `starts` of
    `raw` (uint8), as one array: an overlapping view with a 1-byte stride, indexed (one copy;
    about twice as fast as picking rows of a 2-D sliding window view, and no Python-level
    sliding_window_view, ~20 us a call)."""
    # picked as plain bytes (a structured dtype's items are copied field by field: 9x slower)
    as_bytes = np.dtype((np.void, dtype.itemsize)) if dtype.fields else dtype
    windows = np.ndarray((raw.size - dtype.itemsize + 1,), dtype=as_bytes, buffer=raw, strides=(1,))
    return windows[starts].view(dtype) if dtype.fields else windows[starts]


def decode_blocks_at(buf, starts: np.ndarray, ends: np.ndarray, n_channels: int):
    """:func:`decode_blocks` of the messages ``buf[starts[i]:ends[i]]`` (byte offsets, int64 arrays).

    The messages are read where they lie (a chunk's decompressed records, say): no bytes object
    per message. Returns and raises as :func:`decode_blocks`.
    """
    n = int(starts.size)
    if n == 0:
        empty = np.array([], dtype=float)
        return (empty, np.array([], dtype=np.int64), empty, np.array([], dtype=bool),
                [empty.copy() for _ in range(n_channels)], np.array([], dtype=np.int64))
    sizes = ends - starts
    # blocks of one size share one layout: decode each size group at once (normally one group)
    groups = [(int(sizes[0]), None)] if np.all(sizes == sizes[0]) else [(int(s), np.flatnonzero(sizes == s)) for s in np.sort(np.array(list(set(sizes.tolist())), dtype=np.int64))]  # np.unique imports numpy.ma
    time_s = np.empty(n)
    first = np.empty(n, dtype=np.int64)
    rate = np.empty(n)
    overrun = np.empty(n, dtype=bool)
    lengths = np.empty(n, dtype=np.int64)
    pieces: list[list[tuple[np.ndarray | None, np.ndarray]]] = [[] for _ in range(n_channels)]
    raw_u8 = np.frombuffer(buf, dtype=np.uint8)
    for size, members in groups:
        at = starts if members is None else starts[members]
        example = bytes(raw_u8[int(at[0]) : int(at[0]) + size])
        spans = _layout(example, n_channels)
        if int(at.max()) + size > raw_u8.size:
            raise BlockLayoutError("a block runs past the end of its buffer")
        # every byte that is not a value (tags, length prefixes) must equal the example's: the
        # fixed fields' tags, then the bytes between the channels' samples, gathered where they lie
        ex = np.frombuffer(example, dtype=np.uint8)
        head = values_at(raw_u8, at, _HEAD_DTYPE)
        same = all(np.all(head[tag] == ex[k]) for tag, k in (("tag1", 0), ("tag2", 9), ("tag3", 18), ("tag4", 27)))
        prev = _HEAD_SIZE
        for off, length in spans:
            if same and off > prev:
                same = np.array_equal(message_rows(buf, at + prev, off - prev), np.broadcast_to(ex[prev:off], (at.size, off - prev)))
            prev = off + length
        if not same:
            raise BlockLayoutError("the blocks' field layout differs from block to block")
        lens = {length for _, length in spans}
        if len(lens) > 1:
            raise BlockLayoutError("the channels of a block have different numbers of samples")
        rows = slice(None) if members is None else members
        time_s[rows] = head["time_s"]
        first[rows] = head["first"]
        rate[rows] = head["rate"]
        if np.any(head["overrun"] > 1):
            raise BlockLayoutError("a block's overrun flag is not 0 or 1")
        overrun[rows] = head["overrun"] == 1
        lengths[rows] = spans[0][1] // 8 if spans else 0
        for c, (off, length) in enumerate(spans):
            pieces[c].append((members, message_rows(buf, at + off, length).view("<f8")))
    samples = []
    sample_starts = np.cumsum(lengths) - lengths
    for c in range(n_channels):
        if len(pieces[c]) == 1 and pieces[c][0][0] is None:
            samples.append(pieces[c][0][1].ravel())
            continue
        out = np.empty(int(lengths.sum()))
        for members, block in pieces[c]:
            k = block.shape[1]
            idx = (sample_starts[members][:, None] + np.arange(k)).ravel()
            out[idx] = block.ravel()
        samples.append(out)
    return time_s, first, rate, overrun, samples, lengths
