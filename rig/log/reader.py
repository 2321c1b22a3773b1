"""Reading a run log back (format: docs/run-log-format.md).

:meth:`RunLog.open` checks that a file is a finished run log of this project and raises
:class:`~rig.errors.RunLogError` with a one-line message naming the file and the problem
otherwise. Topics are read chunk by chunk straight from the MCAP index and decoded in bulk
(one ``json.loads`` per chunk and topic), which is several times faster than iterating
``mcap``'s messages one by one. Versions 1, 2 and 3 of the format are read; the binary
channels (protobuf ``/daq/accel`` blocks since version 2, :mod:`rig.log.daq_proto`; version 3's
``/motor/status``, :mod:`rig.log.record_proto`) are decoded in batches of many chunks with a
few numpy operations, where the messages lie in the decompressed chunks.

Every chunk is checked as it is read: its record must match the chunk index, its data must
decompress to ``uncompressed_size`` bytes with the chunk's CRC-32, and every message the index
points at must be a message record of that channel inside the chunk; the summary section is
checked against the footer's CRC-32 when the file is opened. Any failure (and any other
exception while reading a file that is not as documented) raises :class:`~rig.errors.RunLogError`
``"<file>: the run log is corrupt (...)"``: no reading method lets another exception escape.
"""

from __future__ import annotations

import functools
import io
import json
import os
import shlex
import struct
from concurrent.futures import ThreadPoolExecutor
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass
from itertools import chain
from operator import itemgetter
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from rig.errors import RigError
from rig.log import daq_proto, record_proto
from rig.log.recorder import WRITABLE_VERSIONS
from rig.log.records import (
    CHUNK_HEAD,
    FOOTER,
    MCAP_MAGIC,
    MESSAGE_HEAD,
    MESSAGE_INDEX_HEAD,
    MAX_CHUNK_UNCOMPRESSED_BYTES,
    MESSAGE_RECORD_DTYPE,
    OP_ATTACHMENT_INDEX,
    OP_CHANNEL,
    OP_CHUNK,
    OP_CHUNK_INDEX,
    OP_MESSAGE,
    OP_MESSAGE_INDEX,
    OP_METADATA_INDEX,
    OP_SCHEMA,
    OP_STATISTICS,
    RECORD_HEAD,
    CompressionUnavailable,
    CorruptRecord,
    check_footer,
    chunk_data,
    chunk_data_into,
    iter_records,
    open_log_file,
    run_log_error,
    zstd_decompressor,
)
from rig.log.topics import ACCEL_SUFFIX, DAQ_ACCEL, PHASE, RUN_SUMMARY

from mcap.data_stream import ReadDataStream
from mcap.reader import SeekingReader
from mcap.records import AttachmentIndex, Channel, ChunkIndex, MetadataIndex, Schema, Statistics
from mcap.summary import Summary

try:  # optional: decodes JSON several times faster than the stdlib
    import orjson

    _loads = orjson.loads
except ImportError:  # pragma: no cover
    _loads = json.loads


class _Payloads:
    """One channel's messages of a batch of chunks, where they lie: ``buf[starts[i]:ends[i]]``.

    Binary channels are decoded from here with numpy (no bytes object per message); JSON
    channels take :meth:`parts`.
    """

    __slots__ = ("buf", "starts", "ends")

    def __init__(self, buf, starts: np.ndarray, ends: np.ndarray) -> None:
        self.buf, self.starts, self.ends = buf, starts, ends

    @classmethod
    def from_parts(cls, parts: Sequence[bytes]) -> "_Payloads":
        sizes = np.fromiter(map(len, parts), dtype=np.int64, count=len(parts))
        ends = np.cumsum(sizes)
        return cls(b"".join(parts), ends - sizes, ends)

    def __len__(self) -> int:
        return int(self.starts.size)

    def parts(self) -> list[bytes]:
        buf = self.buf
        return [buf[a:b] for a, b in zip(self.starts.tolist(), self.ends.tolist())]


def _messages_by_walk(data: bytes, channel_id: int) -> tuple[list[int], list[bytes]]:
    """Log times and payloads of one channel's messages in a chunk, walking every record."""
    times: list[int] = []
    parts: list[bytes] = []
    unpack_msg = MESSAGE_HEAD.unpack_from
    for opcode, body, end in iter_records(data):
        if opcode == OP_MESSAGE:
            length = end - body
            if length < MESSAGE_HEAD.size:
                raise CorruptRecord(f"a message record at {body - RECORD_HEAD.size} is too short ({length} bytes)")
            cid, _seq, log_time, _pub = unpack_msg(data, body)
            if cid == channel_id:
                times.append(log_time)
                parts.append(data[body + MESSAGE_HEAD.size : end])
    return times, parts


def _messages_by_index_many(data: bytes, index_bytes: bytes, wanted: Sequence[tuple[int, int]],
                            base: int) -> dict[int, tuple[np.ndarray, "_Payloads"]]:
    """Log times and payloads of several channels' messages in a chunk, from its MessageIndex records.

    `wanted` holds ``(channel id, file offset of its MessageIndex record)`` pairs and `base` the
    file offset of the first byte after the chunk record (where `index_bytes` starts). The
    entries of every channel are checked together (one gather of the record headers), and
    checked to point at a message record of its channel inside the (CRC-checked) chunk data:
    the index is not covered by a CRC, so the log times are taken from those records, not from
    the index.

    Raises
    ------
    CorruptRecord
        If an index record or an offset in it is bad.
    """
    entry_offsets = _index_entries(index_bytes, wanted, base)
    entry_channels = [channel_id for channel_id, _ in wanted]
    counts = [entries.size for entries in entry_offsets]
    empty = np.array([], dtype=np.int64)
    out: dict[int, tuple[np.ndarray, _Payloads]] = {cid: (empty, _Payloads(data, empty, empty)) for cid, _ in wanted}
    total = sum(counts)
    if total == 0:
        return out
    n = len(data)
    offsets_u = np.concatenate(entry_offsets) if len(entry_offsets) > 1 else entry_offsets[0]
    if n < 31 or np.any(offsets_u > np.uint64(n - 31)):
        raise CorruptRecord("a message index points outside the chunk")
    offsets = offsets_u.astype(np.int64)
    raw = np.frombuffer(data, dtype=np.uint8)
    heads = daq_proto.message_rows(raw, offsets, MESSAGE_RECORD_DTYPE.itemsize).copy().view(MESSAGE_RECORD_DTYPE).ravel()
    expected = np.repeat(np.array(entry_channels, dtype=np.uint16), counts)
    if not (np.array_equal(heads["opcode"], np.full(total, OP_MESSAGE, dtype=np.uint8))
            and np.array_equal(heads["channel"], expected)):
        raise CorruptRecord("a message index points at a record that is not a message of its channel")
    lengths = heads["length"]
    if lengths.min() < 22 or lengths.max() > np.uint64(n):
        raise CorruptRecord("a message has a bad record length")
    ends = offsets + 9 + lengths.astype(np.int64)
    if ends.max() > n:
        raise CorruptRecord("a message has a bad record length")
    log_times = heads["log_time"].astype(np.int64)
    starts = offsets + 31
    k = 0
    for channel_id, count in zip(entry_channels, counts):
        out[channel_id] = (log_times[k : k + count], _Payloads(data, starts[k : k + count], ends[k : k + count]))
        k += count
    return out


_CHUNK_INDEX_HEAD = struct.Struct("<QQQQI")  # start, end, chunk offset, chunk length, offsets map length
_SUMMARY_RECORDS = {OP_SCHEMA: Schema, OP_CHANNEL: Channel, OP_STATISTICS: Statistics,
                    OP_METADATA_INDEX: MetadataIndex, OP_ATTACHMENT_INDEX: AttachmentIndex}


def _chunk_index(data: bytes, body: int, end: int) -> ChunkIndex:
    """A chunk index record parsed with ``struct`` (``mcap``'s reader takes about 5x longer)."""
    start_ns, end_ns, chunk_start, chunk_length, map_length = _CHUNK_INDEX_HEAD.unpack_from(data, body)
    at = body + _CHUNK_INDEX_HEAD.size
    if map_length % 10 or at + map_length + 12 > end:
        raise CorruptRecord(f"a chunk index at {body - RECORD_HEAD.size} has a bad message index map ({map_length} bytes)")
    offsets = dict(struct.iter_unpack("<HQ", data[at : at + map_length]))
    at += map_length
    index_length, compression_length = struct.unpack_from("<QI", data, at)
    at += 12
    if at + compression_length + 16 > end:
        raise CorruptRecord(f"a chunk index at {body - RECORD_HEAD.size} runs past its record")
    compression = data[at : at + compression_length].decode("utf-8")
    compressed_size, uncompressed_size = struct.unpack_from("<QQ", data, at + compression_length)
    return ChunkIndex(message_start_time=start_ns, message_end_time=end_ns, chunk_start_offset=chunk_start,
                      chunk_length=chunk_length, message_index_offsets=offsets, message_index_length=index_length,
                      compression=compression, compressed_size=compressed_size, uncompressed_size=uncompressed_size)


_CHUNK_INDEX_FIXED = np.dtype([("start_ns", "<u8"), ("end_ns", "<u8"), ("offset", "<u8"), ("length", "<u8"),
                               ("map_length", "<u4")])
"""The fixed start of a chunk index record's body (36 bytes): :data:`_CHUNK_INDEX_HEAD` as a numpy dtype."""
_CHUNK_INDEX_TAIL = np.dtype([("index_length", "<u8"), ("compression_length", "<u4")])
_CHUNK_INDEX_SIZES = np.dtype([("compressed_size", "<u8"), ("uncompressed_size", "<u8")])
_MAP_ENTRY = np.dtype([("channel", "<u2"), ("at", "<u8")])


def _gather(raw: np.ndarray, starts: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """The records of `dtype` at the byte offsets `starts` of `raw` (uint8), one array."""
    if starts.size == 0:
        return np.empty(0, dtype=dtype)
    if dtype.itemsize > raw.size:
        raise ValueError(f"a record of {dtype.itemsize} bytes cannot lie in a buffer of {raw.size}")
    return daq_proto.values_at(raw, starts, dtype)


class _ChunkTable:
    """The summary's chunk indexes as numpy columns, one row per chunk index in file order.

    ``start_ns``, ``end_ns`` (log times, ns), ``offset``, ``length`` (the chunk record's file
    offset and length, bytes), ``index_length`` (its message index records, bytes),
    ``compressed_size``, ``uncompressed_size`` (bytes): one int64 (times uint64) array each;
    ``compression`` a code per row into ``compression_names``; the message index offsets map
    flattened: ``map_row`` (the row), ``map_channel`` (channel id), ``map_at`` (the message
    index record's file offset). :meth:`to_indexes` gives the ``ChunkIndex`` records mcap's
    reader would.
    """

    __slots__ = ("start_ns", "end_ns", "offset", "length", "index_length", "compression", "compression_names",
                 "compressed_size", "uncompressed_size", "map_row", "map_channel", "map_at")

    def __init__(self, **columns) -> None:
        for name in self.__slots__:
            setattr(self, name, columns[name])

    def __len__(self) -> int:
        return int(self.offset.size)

    @classmethod
    def from_indexes(cls, indexes: Sequence[ChunkIndex]) -> "_ChunkTable":
        """The table of ``ChunkIndex`` records (the one-by-one parse's)."""
        names = tuple(dict.fromkeys(c.compression for c in indexes))
        code = {name: k for k, name in enumerate(names)}

        def col(attr, dtype=np.int64):
            return np.array([getattr(c, attr) for c in indexes], dtype=object).astype(dtype) if indexes else np.array([], dtype=dtype)

        pairs = [(row, cid, at) for row, c in enumerate(indexes) for cid, at in c.message_index_offsets.items()]
        map_row, map_channel, map_at = (np.array(x, dtype=np.int64) for x in zip(*pairs)) if pairs else (np.array([], dtype=np.int64),) * 3
        return cls(start_ns=col("message_start_time", np.uint64), end_ns=col("message_end_time", np.uint64),
                   offset=_as_offsets(col("chunk_start_offset", np.uint64)), length=_as_offsets(col("chunk_length", np.uint64)),
                   index_length=_as_offsets(col("message_index_length", np.uint64)),
                   compression=np.array([code[c.compression] for c in indexes], dtype=np.int64), compression_names=names,
                   compressed_size=_as_offsets(col("compressed_size", np.uint64)),
                   uncompressed_size=_as_offsets(col("uncompressed_size", np.uint64)),
                   map_row=map_row, map_channel=map_channel, map_at=map_at)

    def to_indexes(self) -> list[ChunkIndex]:
        """The rows as mcap ``ChunkIndex`` records."""
        bounds = np.searchsorted(self.map_row, np.arange(len(self) + 1)).tolist()
        channels, ats = self.map_channel.tolist(), self.map_at.tolist()
        names = self.compression_names
        return [ChunkIndex(message_start_time=t0, message_end_time=t1, chunk_start_offset=o, chunk_length=n,
                           message_index_offsets=dict(zip(channels[bounds[k]:bounds[k + 1]], ats[bounds[k]:bounds[k + 1]])),
                           message_index_length=il, compression=names[cc], compressed_size=cs, uncompressed_size=us)
                for k, (t0, t1, o, n, il, cc, cs, us) in enumerate(zip(
                    self.start_ns.tolist(), self.end_ns.tolist(), self.offset.tolist(), self.length.tolist(),
                    self.index_length.tolist(), self.compression.tolist(), self.compressed_size.tolist(),
                    self.uncompressed_size.tolist()))]


def _as_offsets(values: np.ndarray) -> np.ndarray:
    """uint64 file offsets or sizes as int64; a value beyond 2**53 (9 PB: only a corrupt index
    holds one) becomes -1, which every bounds check refuses (so that sums of three of them, as
    ``offset + length + index_length``, cannot wrap)."""
    return np.where(values > np.uint64(2**53), np.int64(-1), values.astype(np.int64))


def _parse_chunk_indexes(data: bytes, bodies: Sequence[int], ends: Sequence[int]) -> _ChunkTable | None:
    """The chunk index records whose bodies are ``data[bodies[k]:ends[k]]``, parsed with numpy in one go.

    Returns None if any record does not fit the layout (the caller then parses them one by one
    with :func:`_chunk_index`, which names the bad one) or a map names a channel twice.
    """
    b = np.array(bodies, dtype=np.int64)
    e = np.array(ends, dtype=np.int64)
    n = int(b.size)
    raw = np.frombuffer(data, dtype=np.uint8)
    if n == 0:
        return _ChunkTable.from_indexes([])
    if np.any(e - b < _CHUNK_INDEX_FIXED.itemsize + _CHUNK_INDEX_TAIL.itemsize + _CHUNK_INDEX_SIZES.itemsize):
        return None
    fixed = _gather(raw, b, _CHUNK_INDEX_FIXED)
    map_length = fixed["map_length"].astype(np.int64)
    tail_at = b + _CHUNK_INDEX_FIXED.itemsize + map_length
    if np.any(map_length % 10) or np.any(tail_at + 12 > e):
        return None
    tail = _gather(raw, tail_at, _CHUNK_INDEX_TAIL)
    name_length = tail["compression_length"].astype(np.int64)
    sizes_at = tail_at + 12 + name_length
    if np.any(sizes_at + 16 > e):
        return None
    sizes = _gather(raw, sizes_at, _CHUNK_INDEX_SIZES)
    if np.any(name_length != name_length[0]):
        return None  # chunks of several compressions: one by one
    n_name = int(name_length[0])
    spelled = daq_proto.message_rows(raw, tail_at + 12, n_name) if n_name else np.zeros((n, 0), dtype=np.uint8)
    if np.any(spelled != spelled[0]):
        return None
    try:
        names = [bytes(spelled[0]).decode("utf-8")]
    except UnicodeDecodeError:
        return None
    code = np.zeros(n, dtype=np.int64)
    counts = map_length // 10
    total = int(counts.sum())
    map_row = np.repeat(np.arange(n, dtype=np.int64), counts)
    first = np.cumsum(counts) - counts
    at = np.repeat(b + _CHUNK_INDEX_FIXED.itemsize - 10 * first, counts) + 10 * np.arange(total, dtype=np.int64)
    entries = _gather(raw, at, _MAP_ENTRY) if total else np.empty(0, dtype=_MAP_ENTRY)
    map_channel = entries["channel"].astype(np.int64)
    keys = np.sort(map_row * 65536 + map_channel)
    if total and np.any(keys[1:] == keys[:-1]):
        return None  # a channel twice in one map: the dict of the one-by-one parse keeps the last
    return _ChunkTable(start_ns=fixed["start_ns"], end_ns=fixed["end_ns"], offset=_as_offsets(fixed["offset"]),
                       length=_as_offsets(fixed["length"]), index_length=_as_offsets(tail["index_length"]),
                       compression=code, compression_names=tuple(names),
                       compressed_size=_as_offsets(sizes["compressed_size"]),
                       uncompressed_size=_as_offsets(sizes["uncompressed_size"]),
                       map_row=map_row, map_channel=map_channel, map_at=_as_offsets(entries["at"]))


class _LogSummary(Summary):
    """mcap's ``Summary`` with the chunk indexes kept as a :class:`_ChunkTable` (``chunk_table``);
    the list of ``ChunkIndex`` records (``chunk_indexes``) is built only when asked for."""

    def __init__(self) -> None:
        self.chunk_table = _ChunkTable.from_indexes([])
        self._listed: list[ChunkIndex] | None = None
        super().__init__()

    @property
    def chunk_indexes(self) -> list[ChunkIndex]:
        if self._listed is None:
            self._listed = self.chunk_table.to_indexes()
        return self._listed

    @chunk_indexes.setter
    def chunk_indexes(self, value: list[ChunkIndex]) -> None:
        self._listed = None
        self.chunk_table = _ChunkTable.from_indexes(list(value))


def _read_summary(stream, size: int) -> Summary | None:
    """The summary section (as ``mcap``'s reader gives it), its chunk indexes parsed with
    numpy in one go (:func:`_parse_chunk_indexes`): a run log holds about 200 000 of them per
    hour. None without a summary.

    Raises
    ------
    CorruptRecord
        If a record does not fit in the summary section or is malformed.
    """
    footer_at = size - len(MCAP_MAGIC) - FOOTER.size
    stream.seek(footer_at)
    _opcode, _length, summary_start, _offsets_start, _crc = FOOTER.unpack(stream.read(FOOTER.size))
    if summary_start == 0:
        return None
    stream.seek(summary_start)
    data = stream.read(footer_at - summary_start)
    summary = _LogSummary()
    bodies: list[int] = []
    ends: list[int] = []
    for opcode, body, pos in iter_records(data, "runs past the end of the summary section"):
        if opcode == OP_CHUNK_INDEX:
            bodies.append(body)
            ends.append(pos)
            continue
        kind = _SUMMARY_RECORDS.get(opcode)
        if kind is None:
            continue  # summary offsets, and records this reader does not use
        record = kind.read(ReadDataStream(io.BytesIO(data[body:pos])))
        if opcode == OP_SCHEMA:
            summary.schemas[record.id] = record
        elif opcode == OP_CHANNEL:
            summary.channels[record.id] = record
        elif opcode == OP_STATISTICS:
            summary.statistics = record
        elif opcode == OP_METADATA_INDEX:
            summary.metadata_indexes.append(record)
        else:
            summary.attachment_indexes.append(record)
    table = _parse_chunk_indexes(data, bodies, ends)
    if table is None:  # one by one: names the bad record (or parses an unusual one)
        summary.chunk_indexes = [_chunk_index(data, body, end) for body, end in zip(bodies, ends)]
    else:
        summary.chunk_table = table
    return summary


def _table_fields(fields: Sequence[str]) -> tuple[str, ...]:
    """The columns of a topic table: ``time_s`` first, then `fields` in order, without repeats."""
    return tuple(dict.fromkeys(["time_s", *fields]))


def _log_order(times: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray | None]:
    """Concatenated log times and the stable order that sorts them (None if already sorted)."""
    t = np.concatenate(times) if times else np.array([], dtype=np.int64)
    if t.size > 1 and np.any(np.diff(t) < 0):  # chunks may overlap in time
        order = np.argsort(t, kind="stable")
        return t[order], order
    return t, None


class _RecordSink:
    """Collects a topic's decoded records (as dicts), for :meth:`RunLog.records`."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.times: list[np.ndarray] = []
        self.records: list[dict] = []

    def decode(self, log_times: np.ndarray, records: list[dict]):
        return np.asarray(log_times, dtype=np.int64), records

    @staticmethod
    def combine(pieces: list) -> tuple:
        return np.concatenate([p[0] for p in pieces]), list(chain.from_iterable(p[1] for p in pieces))

    def append(self, piece) -> None:
        self.times.append(piece[0])
        self.records.extend(piece[1])

    def finish(self) -> tuple[np.ndarray, list[dict]]:
        t, order = _log_order(self.times)
        recs = self.records if order is None else [self.records[i] for i in order]
        return t, recs


def _merge_parts(parts: list) -> list:
    """One numpy array for column parts that are all arrays of numbers (or all of strings), else the parts."""
    kinds = {p.dtype.kind for p in parts if isinstance(p, np.ndarray)}
    if len(parts) > 1 and all(isinstance(p, np.ndarray) for p in parts) and (kinds <= set("bif") or kinds == {"U"}):
        return [np.concatenate(parts)]
    return parts


class _TableSink:
    """Decodes a topic's records straight into columns: one numpy array per chunk and field.

    A chunk whose values of a field are plain numbers (or all strings) becomes a numpy array at
    once; otherwise (nulls, missing fields, mixed types, lists) its values are kept as a list and
    the whole column is built by :func:`_column` at the end, with the same result as building
    it from every record at once.
    """

    def __init__(self, path: str, names: tuple[str, ...]) -> None:
        self.path = path
        self.names = names
        self.times: list[np.ndarray] = []
        self.parts: dict[str, list] = {f: [] for f in names}

    def decode(self, log_times: np.ndarray, records: list[dict]):
        columns = {}
        for f in self.names:
            try:
                values = list(map(itemgetter(f), records))
            except KeyError:
                values = [r.get(f) for r in records]
            try:
                arr = np.array(values)
            except (ValueError, TypeError, OverflowError):
                arr = None
            ok = arr is not None and arr.ndim == 1 and arr.dtype.kind in "bifU"
            columns[f] = [arr if ok else values]
        return np.asarray(log_times, dtype=np.int64), columns

    def decode_raw(self, log_times: np.ndarray, payloads: _Payloads, codec):
        """A binary channel's messages straight into columns (a status codec of version 3), else
        through its records."""
        if isinstance(codec, record_proto.RecordCodec):
            columns = codec.columns(payloads.buf, payloads.starts, payloads.ends, self.names)
            if columns is not None:
                return np.asarray(log_times, dtype=np.int64), {f: [columns[f]] for f in self.names}
        return self.decode(log_times, _binary_records(payloads, codec))

    def combine(self, pieces: list) -> tuple:
        times = np.concatenate([p[0] for p in pieces])
        return times, {f: _merge_parts(list(chain.from_iterable(p[1][f] for p in pieces))) for f in self.names}

    def append(self, piece) -> None:
        self.times.append(piece[0])
        for f in self.names:
            self.parts[f].extend(piece[1][f])

    def finish(self) -> dict[str, np.ndarray]:
        _, order = _log_order(self.times)
        out: dict[str, np.ndarray] = {}
        for f in list(self.parts):
            parts = self.parts.pop(f)  # each column's parts go once it is merged: one column's copy at a time
            merged = _merge_parts(parts)
            del parts
            if len(merged) == 1 and isinstance(merged[0], np.ndarray):
                column = merged[0]
            else:
                column = _column(list(chain.from_iterable(p.tolist() if isinstance(p, np.ndarray) else p for p in merged)))
            out[f] = column if order is None else column[order]
        return out


class _AccelSink:
    """Decodes ``/daq/accel`` blocks chunk by chunk into preallocated numpy arrays.

    The capacity is the block count of the summary's statistics times the samples per block of
    the first chunk (grown by half if the blocks turn out longer), so an hour of samples never
    exists as Python objects and is never copied whole.
    """

    def __init__(self, path: str, names: tuple[str, ...], n_blocks_hint: int = 0) -> None:
        self.path = path
        self.names = names
        self.n_blocks_hint = n_blocks_hint
        self.out: dict[str, np.ndarray] | None = None
        self.n = 0
        # per block: first sample index, samples, time; allocated once for the hinted blocks
        self.first = np.empty(n_blocks_hint, dtype=np.int64)
        self.lengths = np.empty(n_blocks_hint, dtype=np.int64)
        self.block_t = np.empty(n_blocks_hint, dtype=float)
        self.n_blocks = 0
        self.rates: set = set()
        self.overruns = 0

    def decode(self, log_times: np.ndarray, blocks: list[dict]):
        """A chunk's blocks as ``(names, samples per channel, first indices, lengths, times, rates, overruns)``."""
        names = self.names
        if not names:
            names = self.names = tuple(k for k in blocks[0] if k.endswith(ACCEL_SUFFIX))
            if not names:
                raise run_log_error(self.path, f"a {DAQ_ACCEL} block has no channel (no field ending in {ACCEL_SUFFIX})")
        try:
            getter = itemgetter(*names) if len(names) > 1 else (lambda b, _n=names[0]: (b[_n],))
            try:  # every block of the chunk has the same length: one conversion for the chunk
                samples = np.array(list(map(getter, blocks)), dtype=float)
            except (ValueError, TypeError):
                samples = None
            if samples is not None and samples.ndim == 3 and samples.shape[:2] == (len(blocks), len(names)):
                channels = {name: samples[:, c, :].ravel() for c, name in enumerate(names)}
                lengths = np.full(len(blocks), samples.shape[2], dtype=np.int64)
            else:
                lengths_l = [len(b[names[0]]) for b in blocks]
                total = sum(lengths_l)
                channels = {}
                for name in names:
                    flat = list(chain.from_iterable(b[name] for b in blocks))
                    if len(flat) != total:
                        raise run_log_error(self.path, f"{DAQ_ACCEL} channel {name} has blocks of another length than {names[0]}")
                    try:
                        channels[name] = np.array(flat, dtype=float)
                    except TypeError:  # nulls (non-finite samples)
                        channels[name] = np.array([np.nan if x is None else x for x in flat], dtype=float)
                lengths = np.array(lengths_l, dtype=np.int64)
            first = np.array(list(map(itemgetter("first_sample_index"), blocks)), dtype=np.int64)
            block_t = np.array(list(map(itemgetter("time_s"), blocks)), dtype=float)
            rates = set(map(itemgetter("sample_rate_hz"), blocks))
            overruns = sum(1 for b in blocks if b.get("overrun"))
        except KeyError as e:
            raise run_log_error(self.path, f"a {DAQ_ACCEL} block lacks the field {e.args[0]}", e) from e
        return names, channels, first, lengths, block_t, rates, overruns

    def combine(self, pieces: list) -> tuple:
        names = pieces[0][0]
        if any(p[0] != names for p in pieces):
            raise run_log_error(self.path, f"{DAQ_ACCEL} blocks disagree on the channels")
        return (names, {n: np.concatenate([p[1][n] for p in pieces]) for n in names},
                *(np.concatenate([p[k] for p in pieces]) for k in (2, 3, 4)),
                set().union(*(p[5] for p in pieces)), sum(p[6] for p in pieces))

    def append(self, piece) -> None:
        names, channels, first, lengths, block_t, rates, overruns = piece
        if names != self.names:
            if self.out is not None or self.n_blocks:
                raise run_log_error(self.path, f"{DAQ_ACCEL} blocks disagree on the channels ({', '.join(names)} vs {', '.join(self.names)})")
            self.names = names
        n_new = int(lengths.sum())
        need = self.n + n_new
        if self.out is None:
            # room for the hinted blocks at 1.25x the longest block seen yet: numpy's empty
            # pages cost no memory until written, while growing copies (and doubles the peak)
            per_block = int(lengths.max()) if lengths.size else 0
            self.out = {name: np.empty(max(need, self.n_blocks_hint * per_block * 5 // 4 + 1024), dtype=float)
                        for name in names}
        elif need > next(iter(self.out.values())).size:
            capacity = next(iter(self.out.values())).size
            capacity = max(need + need // 4, capacity + capacity // 2)
            grown = {}
            for name, old in self.out.items():
                grown[name] = np.empty(capacity, dtype=float)
                grown[name][: self.n] = old[: self.n]
            self.out = grown
        for name in names:
            self.out[name][self.n : need] = channels[name]
        self.n = need
        k0, k1 = self.n_blocks, self.n_blocks + first.size
        if k1 > self.first.size:  # more blocks than the statistics said: grow by half
            capacity = max(k1, self.first.size + self.first.size // 2)
            for attr in ("first", "lengths", "block_t"):
                old = getattr(self, attr)
                grown = np.empty(capacity, dtype=old.dtype)
                grown[:k0] = old[:k0]
                setattr(self, attr, grown)
        self.first[k0:k1] = first
        self.lengths[k0:k1] = lengths
        self.block_t[k0:k1] = block_t
        self.n_blocks = k1
        self.rates |= rates
        self.overruns += overruns

    def finish(self) -> AccelSeries:
        names = self.names
        if not self.n_blocks:
            return AccelSeries(np.array([], dtype=float), {n: np.array([], dtype=float) for n in names}, float("nan"))
        if len(self.rates) != 1:
            raise run_log_error(self.path, f"{DAQ_ACCEL} blocks disagree on the sample rate ({sorted(self.rates)} Hz)")
        rate = float(next(iter(self.rates)))
        k = self.n_blocks
        first, lengths, block_t = self.first[:k], self.lengths[:k], self.block_t[:k]
        total = self.n
        channels = {}
        for name, arr in (self.out or {}).items():
            # a view: the unwritten tail of the buffer holds no memory; a copy would double the peak
            channels[name] = arr[:total].copy() if arr.size > 2 * total + 4096 else arr[:total]
        self.out = None
        starts = np.cumsum(lengths) - lengths
        if first.size > 1 and np.any(np.diff(first) < 0):  # blocks out of order: sort them
            order = np.argsort(first, kind="stable")
            take = np.concatenate([np.arange(starts[i], starts[i] + lengths[i]) for i in order])
            channels = {n: v[take] for n, v in channels.items()}
            first, lengths, block_t = first[order], lengths[order], block_t[order]
            starts = np.cumsum(lengths) - lengths
        offset_s = _median(block_t - first / rate)
        # time = offset + sample index / rate, computed piecewise: no run-long integer temporaries
        time_s = np.empty(total, dtype=float)
        shift = first - starts  # sample index minus position, per block
        runs = np.flatnonzero(np.diff(shift)) + 1  # blocks where the shift changes (gaps)
        bounds = np.concatenate(([0], runs, [first.size]))
        step = 1 << 16  # 0.5 MB temporaries: the time base costs no more than its own array
        for b0, b1 in zip(bounds[:-1].tolist(), bounds[1:].tolist()):
            pos0 = int(starts[b0])
            pos1 = int(starts[b1 - 1] + lengths[b1 - 1])
            s = int(shift[b0])
            for a in range(pos0, pos1, step):
                b = min(a + step, pos1)
                piece = time_s[a:b]
                np.divide(np.arange(a + s, b + s, dtype=np.int64), rate, out=piece)
                piece += offset_s
        gaps = int(np.count_nonzero(first[1:] != first[:-1] + lengths[:-1]))
        return AccelSeries(time_s, channels, rate, n_blocks=int(first.size), overrun_blocks=self.overruns, gaps=gaps)




class _ProtoAccelSink(_AccelSink):
    """Decodes version 2's protobuf ``/daq/accel`` blocks into the accel arrays, many chunks at a
    time (:func:`rig.log.daq_proto.decode_blocks`: a few numpy operations per batch, not per block)."""

    def __init__(self, path: str, names: tuple[str, ...], n_blocks_hint: int = 0) -> None:
        if not names:
            raise run_log_error(path, f"the run log is corrupt (its protobuf {DAQ_ACCEL} channel has no accel_channels metadata)")
        super().__init__(path, names, n_blocks_hint)

    def decode_raw(self, log_times: np.ndarray, payloads: _Payloads, codec) -> tuple:
        # decoded now: the payloads lie in the scan's reused buffer
        return daq_proto.decode_blocks_at(payloads.buf, payloads.starts, payloads.ends, len(self.names))

    def append(self, decoded: tuple) -> None:
        time_s, first, rate, overrun, samples, lengths = decoded
        super().append((self.names, dict(zip(self.names, samples)), first, lengths, time_s,
                        set(_distinct(rate).tolist()), int(np.count_nonzero(overrun))))


def _median(x: np.ndarray) -> float:
    """``float(np.median(x))`` of a 1-D float array, to the last digit, by the same partition and
    mean of the middle pair; nan if `x` is empty or holds a nan. (numpy's median imports
    ``numpy.ma`` on first use: 20 ms of a fresh interpreter.)"""
    n = int(x.size)
    if n == 0 or np.isnan(x).any():
        return float("nan")
    h = n // 2
    if n % 2:
        return float(np.partition(x, h)[h])
    part = np.partition(x, [h - 1, h])
    return float((part[h - 1] + part[h]) / 2.0)


def _distinct(x: np.ndarray) -> np.ndarray:
    """``np.unique(x)`` (sorted distinct values, nans as one), without ``numpy.ma`` (see :func:`_median`)."""
    s = np.sort(x.ravel())
    if s.size == 0:
        return s
    keep = np.empty(s.size, dtype=bool)
    keep[0] = True
    np.not_equal(s[1:], s[:-1], out=keep[1:])
    if s.dtype.kind == "f":
        nan = np.isnan(s)
        keep[1:] &= ~(nan[1:] & nan[:-1])
    return s[keep]


def _binary_records(payloads: _Payloads, codec) -> list[dict]:
    """A binary channel's messages as the records its JSON version holds: a status codec's
    records (version 3), or ``/daq/accel`` blocks (`codec` its channel names) as dicts of lists."""
    if isinstance(codec, record_proto.RecordCodec):
        return codec.records(payloads.buf, payloads.starts, payloads.ends)
    names = codec
    time_s, first, rate, overrun, samples, lengths = daq_proto.decode_blocks_at(payloads.buf, payloads.starts,
                                                                                payloads.ends, len(names))
    ends = np.cumsum(lengths)
    columns = [np.split(x, ends[:-1]) for x in samples]
    return [{"time_s": t, "first_sample_index": f, "sample_rate_hz": r, "overrun": o,
             **{name: columns[c][i].tolist() for c, name in enumerate(names)}}
            for i, (t, f, r, o) in enumerate(zip(time_s.tolist(), first.tolist(), rate.tolist(), overrun.tolist()))]


def _make_sinks(path: str, specs: Mapping[int, list[tuple]], proto: Mapping[int, tuple[str, ...]] | None = None) -> dict[int, list]:
    sinks: dict[int, list] = {}
    for cid, lst in specs.items():
        for spec in lst:
            if spec[0] == "accel" and proto and cid in proto:
                sink = _ProtoAccelSink(path, spec[2], spec[3])
            elif spec[0] == "accel":
                sink = _AccelSink(path, spec[2], spec[3])
            elif spec[0] == "records":
                sink = _RecordSink(path)
            else:
                sink = _TableSink(path, spec[2])
            sinks.setdefault(cid, []).append(sink)
    return sinks


def _chunk_record(raw, length: int) -> tuple[str, int, int, memoryview]:
    """The compression, uncompressed size, CRC-32 and compressed records of the chunk record
    ``raw[:length]`` (its message indexes may follow).

    Raises
    ------
    CorruptRecord
        If it is not a chunk record of `length` bytes or its fields do not fit it.
    """
    opcode, record_length = RECORD_HEAD.unpack_from(raw, 0)
    if opcode != OP_CHUNK or 9 + record_length != length:
        raise CorruptRecord(f"no chunk record of {length} bytes there (opcode {opcode:#x}, length {record_length})")
    _t0, _t1, uncompressed_size, crc, compression_length = CHUNK_HEAD.unpack_from(raw, 9)
    at = 9 + CHUNK_HEAD.size
    if at + compression_length + 8 > length:
        raise CorruptRecord(f"bad compression name length {compression_length}")
    compression = bytes(raw[at : at + compression_length]).decode("utf-8")
    at += compression_length
    (data_length,) = struct.unpack_from("<Q", raw, at)
    at += 8
    if at + data_length != length:
        raise CorruptRecord(f"its records length {data_length} does not fill the chunk record")
    return compression, uncompressed_size, crc, memoryview(raw)[at:length]


def _check_bounds(size: int, chunk: tuple) -> None:
    start, length, index_length = chunk[0], chunk[1], chunk[2]
    if start < 0 or length < 9 + CHUNK_HEAD.size + 8 or start + length + index_length > size:
        raise CorruptRecord("its index points outside the file")


def _read_chunk(fd: int, size: int, chunk: tuple, dctx) -> tuple[bytes, bytes]:
    """The checked, decompressed data of a chunk and the bytes of its message indexes.

    Raises
    ------
    CorruptRecord
        If the chunk record does not match its index, lies outside the file, does not
        decompress, or its data has another size or CRC-32 than the chunk declares.
    """
    _check_bounds(size, chunk)
    start, length, index_length = chunk[0], chunk[1], chunk[2]
    raw = os.pread(fd, length + index_length, start)  # the message indexes follow the chunk
    if len(raw) != length + index_length:
        raise CorruptRecord("the file ends inside the chunk")
    compression, uncompressed_size, crc, data = _chunk_record(raw, length)
    return chunk_data(compression, data, uncompressed_size, crc, dctx), (raw[length:] if index_length else b"")


_PREALLOCATE_MAX_BYTES = 64 * 1024 * 1024


CHUNK_RECORD_DTYPE = np.dtype([("opcode", "u1"), ("record_length", "<u8"), ("start_ns", "<u8"), ("end_ns", "<u8"),
                               ("uncompressed_size", "<u8"), ("crc", "<u4"), ("compression_length", "<u4")])
"""A Chunk record's head (:data:`RECORD_HEAD` then :data:`CHUNK_HEAD`) as a numpy dtype, 41 bytes."""
_MESSAGE_INDEX_RECORD = np.dtype([("opcode", "u1"), ("record_length", "<u8"), ("channel", "<u2"), ("entries_length", "<u4")])
_MIN_CHUNK_RECORD = 9 + CHUNK_HEAD.size + 8


class _ChunkPlan:
    """The chunks a scan reads, in order, as numpy columns (rows of a :class:`_ChunkTable`).

    ``offset``, ``length``, ``index_length``, ``uncompressed_size`` per chunk (int64); the
    wanted channels' message index records flattened in chunk order: ``w_chunk`` (position of
    the chunk in the plan), ``w_channel``, ``w_at`` (file offset), with ``w_first[k]:w_first[k+1]``
    the entries of chunk k. :meth:`chunk` gives one chunk as the tuple the one-by-one path reads.
    """

    def __init__(self, table: _ChunkTable, channels: Iterable[int]) -> None:
        ids = np.fromiter(channels, dtype=np.int64)
        keep = np.zeros(table.map_channel.size, dtype=bool)
        for cid in ids.tolist():  # a few channels
            keep |= table.map_channel == cid
        rows = np.flatnonzero(np.bincount(table.map_row[keep], minlength=len(table)))  # sorted, once each
        rows = rows[np.lexsort((table.offset[rows], table.start_ns[rows]))]  # stable: file order on ties
        self.offset, self.length = table.offset[rows], table.length[rows]
        self.index_length, self.uncompressed_size = table.index_length[rows], table.uncompressed_size[rows]
        place = np.full(len(table), -1, dtype=np.int64)
        place[rows] = np.arange(rows.size, dtype=np.int64)
        w_chunk = place[table.map_row[keep]]
        order = np.argsort(w_chunk, kind="stable")  # map order inside each chunk
        self.w_chunk = w_chunk[order]
        self.w_channel = table.map_channel[keep][order]
        self.w_at = table.map_at[keep][order]
        self.w_first = np.searchsorted(self.w_chunk, np.arange(rows.size + 1))

    def __len__(self) -> int:
        return int(self.offset.size)

    def chunk(self, k: int) -> tuple:
        """Chunk `k` as ``(offset, length, index length, ((channel, index offset), ...), uncompressed size)``."""
        a, b = int(self.w_first[k]), int(self.w_first[k + 1])
        return (int(self.offset[k]), int(self.length[k]), int(self.index_length[k]),
                tuple(zip(self.w_channel[a:b].tolist(), self.w_at[a:b].tolist())), int(self.uncompressed_size[k]))


def _batch_bounds(plan: "_ChunkPlan", batch: int) -> np.ndarray:
    """The first chunk of each batch of the plan: at most `batch` chunks, and a new batch where
    the running total of the uncompressed data announced before a chunk crosses a multiple of
    :data:`BATCH_MAX_BYTES` (so a batch holds at most that plus one chunk, whatever the chunks'
    size)."""
    n = len(plan)
    usable = np.where((plan.uncompressed_size >= 0) & (plan.uncompressed_size <= MAX_CHUNK_UNCOMPRESSED_BYTES),
                      plan.uncompressed_size, 0)
    group = (np.cumsum(usable) - usable) // BATCH_MAX_BYTES  # runs of at most BATCH_MAX_BYTES (+ a chunk)
    first = np.flatnonzero(np.concatenate(([True], group[1:] != group[:-1])))
    rank = np.arange(n, dtype=np.int64) - np.repeat(first, np.diff(np.append(first, n)))
    return np.flatnonzero(rank % batch == 0).astype(np.int64)


class _BatchBuffers:
    """The two buffers a scan reuses for every batch of chunks: the chunk records as read, and
    their decompressed data side by side (grown when a batch needs more, never shrunk), so
    reading allocates no bytes object per chunk and the scan's memory does not grow with the log."""

    def __init__(self, plan: _ChunkPlan, batch: int = 1) -> None:
        # sized for the largest batch the chunk index announces (its records, its data), so that
        # they are allocated once: a buffer grown and freed leaves its pages to the process
        raw_need = data_need = 0
        if len(plan):
            starts = _batch_bounds(plan, batch)
            span = plan.length + plan.index_length
            lo = np.minimum.reduceat(plan.offset, starts)
            hi = np.maximum.reduceat(plan.offset + span, starts)
            total = np.add.reduceat(span, starts)
            raw_need = int(np.max(np.where(hi - lo <= self._near(total), hi - lo, total)))
            usable = np.where((plan.uncompressed_size >= 0) & (plan.uncompressed_size <= MAX_CHUNK_UNCOMPRESSED_BYTES),
                              plan.uncompressed_size, 0)
            data_need = int(np.max(np.add.reduceat(usable, starts)))
        # an index that announces more than this is grown into by read() as the chunks come
        self.raw = np.empty(min(max(raw_need, 0), _PREALLOCATE_MAX_BYTES), dtype=np.uint8)  # not zero-filled:
        self.data = np.empty(min(data_need, _PREALLOCATE_MAX_BYTES), dtype=np.uint8)  # every byte used is written first

    @staticmethod
    def _near(total):
        """How far apart a batch's chunks may lie to be read at once, bytes (the gaps are read too)."""
        return 3 * total + (1 << 18)

    @staticmethod
    def view(buf: np.ndarray, n: int) -> tuple[np.ndarray, memoryview]:
        if buf.size < n:
            buf = np.empty(max(n, buf.size + buf.size // 2), dtype=np.uint8)
        return buf, memoryview(buf)

    def read(self, path: str, fd: int, size: int, plan: _ChunkPlan, b0: int, b1: int, dctx) -> "_Batch":
        """Read, decompress and check the chunks ``b0:b1`` of the plan.

        Every chunk record's head is checked against its index with a few numpy operations (a
        chunk that does not match is checked again alone, which names it); each chunk is then
        decompressed straight into the data buffer and CRC-checked.

        Raises
        ------
        RunLogError
            As :func:`_decode_chunks`, naming the chunk.
        """
        offset, length, index_length = plan.offset[b0:b1], plan.length[b0:b1], plan.index_length[b0:b1]
        span = length + index_length
        bad = (offset < 0) | (length < _MIN_CHUNK_RECORD) | (index_length < 0) | (offset + span > size)
        if bad.any():
            k = b0 + int(np.argmax(bad))
            with _chunk_errors(path, plan.chunk(k)):
                _check_bounds(size, plan.chunk(k))
        lo = int(offset.min())
        hi = int((offset + span).max())
        total = int(span.sum())
        if hi - lo <= self._near(total):  # the batch's chunks lie close together: one read
            self.raw, raw = self.view(self.raw, hi - lo)
            got = os.preadv(fd, [raw[: hi - lo]], lo) if hasattr(os, "preadv") else None
            if got is None:
                raw[: hi - lo] = os.pread(fd, hi - lo, lo)
                got = hi - lo
            places = offset - lo
        else:
            self.raw, raw = self.view(self.raw, total)
            places = np.cumsum(span) - span
            got = total
            for at, n, start in zip(places.tolist(), span.tolist(), offset.tolist()):
                piece = os.pread(fd, n, start)
                raw[at : at + len(piece)] = piece
                if len(piece) < n:
                    got = min(got, at + len(piece))
        raw_u8 = np.frombuffer(raw, dtype=np.uint8)
        heads = self._heads(path, raw, raw_u8, got, places, plan, b0, b1)
        compression, usize, crc, data_at = heads
        bases = np.cumsum(usize) - usize
        out_total = int(usize.sum())
        self.data, data = self.view(self.data, out_total)
        k = b0
        try:
            for k, (name, at, end, base, u, c) in enumerate(zip(compression, data_at.tolist(), (places + length).tolist(),
                                                               bases.tolist(), usize.tolist(), crc.tolist()), start=b0):
                chunk_data_into(name, raw[at:end], u, c, data[base : base + u], dctx)
        except Exception:
            with _chunk_errors(path, plan.chunk(k)):
                raise
        return _Batch(data[:out_total], raw, raw_u8, places, bases, usize, plan, b0, b1)

    @staticmethod
    def _heads(path, raw, raw_u8, got, places, plan, b0, b1):
        """Compression names, uncompressed sizes, CRC-32s and the compressed data's offsets in
        `raw` of the chunks ``b0:b1`` (their records checked against the index)."""
        length = plan.length[b0:b1]
        fast = bool(np.all(places + length + plan.index_length[b0:b1] <= got))
        if fast:
            heads = _gather(raw_u8, places, CHUNK_RECORD_DTYPE)
            name_length = heads["compression_length"].astype(np.int64)
            fast = (np.all(heads["opcode"] == OP_CHUNK) and np.array_equal(heads["record_length"].astype(np.int64) + 9, length)
                    and np.all(41 + name_length + 8 <= length)
                    and np.all(heads["uncompressed_size"] <= np.uint64(MAX_CHUNK_UNCOMPRESSED_BYTES))
                    and np.all(name_length == name_length[0]))
        if fast:
            n_name = int(name_length[0])
            spelled = daq_proto.message_rows(raw_u8, places + 41, n_name) if n_name else np.zeros((places.size, 0), np.uint8)
            data_length = _gather(raw_u8, places + 41 + n_name, np.dtype("<u8"))
            fast = (np.all(spelled == spelled[0]) and np.array_equal(data_length.astype(np.int64) + 49 + n_name, length))
        if fast:
            try:
                name = bytes(spelled[0]).decode("utf-8")
            except UnicodeDecodeError:
                fast = False
        if fast:
            return ([name] * places.size, heads["uncompressed_size"].astype(np.int64), heads["crc"].astype(np.int64),
                    places + 49 + n_name)
        # one by one: the chunk that does not check out is named
        names, usize, crc, data_at = [], [], [], []
        for k, at in zip(range(b0, b1), places.tolist()):
            chunk = plan.chunk(k)
            with _chunk_errors(path, chunk):
                if at + chunk[1] + chunk[2] > got:
                    raise CorruptRecord("the file ends inside the chunk")
                head = _chunk_record(raw[at : at + chunk[1]], chunk[1])
                if head[1] > MAX_CHUNK_UNCOMPRESSED_BYTES:
                    raise CorruptRecord(f"it declares {head[1]} bytes of uncompressed data, beyond the cap of "
                                        f"{MAX_CHUNK_UNCOMPRESSED_BYTES} bytes (64 MiB) of a run log's chunk")
            names.append(head[0])
            usize.append(head[1])
            crc.append(head[2])
            data_at.append(at + chunk[1] - len(head[3]))
        return names, np.array(usize, dtype=np.int64), np.array(crc, dtype=np.int64), np.array(data_at, dtype=np.int64)


class _Batch:
    """A batch of chunks read by :meth:`_BatchBuffers.read`: ``data`` (their decompressed
    records side by side, valid until the next batch), ``raw`` (their records as read),
    ``places`` (each chunk record's offset in `raw`), ``bases`` and ``sizes`` (each chunk's
    data in `data`), the plan and the chunks' range ``b0:b1`` in it."""

    __slots__ = ("data", "raw", "raw_u8", "places", "bases", "sizes", "plan", "b0", "b1")

    def __init__(self, data, raw, raw_u8, places, bases, sizes, plan, b0, b1) -> None:
        self.data, self.raw, self.raw_u8, self.places, self.bases, self.sizes = data, raw, raw_u8, places, bases, sizes
        self.plan, self.b0, self.b1 = plan, b0, b1

    def per_chunk(self) -> list[tuple]:
        """``(its data, its message index bytes, chunk tuple, offset of its data in data)`` per chunk."""
        out = []
        for k, at, base, n in zip(range(self.b0, self.b1), self.places.tolist(), self.bases.tolist(), self.sizes.tolist()):
            chunk = self.plan.chunk(k)
            out.append((self.data[base : base + n], self.raw[at + chunk[1] : at + chunk[1] + chunk[2]], chunk, base))
        return out


#: Chunks read and checked together by :func:`_decode_chunks` (one numpy gather of their message
#: records' heads, one JSON parse per channel): 6.4 s of a chunk stream's 50 ms chunks, about 2 MB
#: of a sine test's records, so that the buffers stay small beside an hour's arrays (64 and 128
#: give the same peak memory on a 67 s log, 128 half the per-batch numpy calls).
BATCH_CHUNKS = 128

#: A batch ends early where its chunks' uncompressed data would pass this (bytes), so that the
#: batches in memory stay small whatever the chunks' size (a sine test's 128 chunks: about 2 MB).
BATCH_MAX_BYTES = 8 * 1024 * 1024

#: Batches in memory at once when a scan reads ahead on a thread while it decodes
#: (:func:`_read_batches`); below 2: read and decode in turn on the caller's thread.
READ_AHEAD = 4


def _index_entries(index_bytes: bytes, wanted: Sequence[tuple[int, int]], base: int) -> list[np.ndarray]:
    """The message index entries (log time, offset pairs) of each wanted channel of a chunk.

    Raises
    ------
    CorruptRecord
        If an index record is not where the chunk index says, or has a bad length.
    """
    out = []
    for channel_id, at_abs in wanted:
        at = at_abs - base
        if at < 0 or at + 15 > len(index_bytes):
            raise CorruptRecord(f"message index at {at} lies outside the chunk's index records")
        opcode, length = RECORD_HEAD.unpack_from(index_bytes, at)
        (index_channel, entries_length) = MESSAGE_INDEX_HEAD.unpack_from(index_bytes, at + 9)
        if opcode != OP_MESSAGE_INDEX or index_channel != channel_id:
            raise CorruptRecord(f"expected a message index of channel {channel_id}, found opcode {opcode:#x} channel {index_channel}")
        if entries_length % 16 or at + 15 + entries_length > len(index_bytes) or length != 6 + entries_length:
            raise CorruptRecord(f"message index of channel {channel_id} has a bad length ({entries_length} bytes)")
        out.append(np.frombuffer(index_bytes, dtype="<u8", count=entries_length // 8, offset=at + 15)[1::2])
    return out


def _messages_of_batch(batch: _Batch) -> dict[int, tuple[np.ndarray, _Payloads]] | None:
    """The messages of a batch's wanted channels, their message indexes and message records
    checked with a few gathers for all the chunks at once.

    Returns, per channel, its log times and payloads (in ``batch.data``) in chunk order; None if
    anything does not check out (the caller then reads the chunks one by one, which names the
    failing chunk) or a chunk has no index.
    """
    plan, b0, b1 = batch.plan, batch.b0, batch.b1
    length, index_length = plan.length[b0:b1], plan.index_length[b0:b1]
    if np.any(index_length == 0):
        return None
    i0, i1 = int(plan.w_first[b0]), int(plan.w_first[b1])
    w_chunk = plan.w_chunk[i0:i1] - b0
    w_channel = plan.w_channel[i0:i1]
    rel = plan.w_at[i0:i1] - (plan.offset[b0:b1] + length)[w_chunk]  # inside the chunk's index records
    if np.any(rel < 0) or np.any(rel + 15 > index_length[w_chunk]):
        return None
    pos = batch.places[w_chunk] + length[w_chunk] + rel
    index_heads = _gather(batch.raw_u8, pos, _MESSAGE_INDEX_RECORD)
    entries_length = index_heads["entries_length"].astype(np.int64)
    if (np.any(index_heads["opcode"] != OP_MESSAGE_INDEX) or not np.array_equal(index_heads["channel"], w_channel)
            or np.any(entries_length % 16) or np.any(rel + 15 + entries_length > index_length[w_chunk])
            or not np.array_equal(index_heads["record_length"].astype(np.int64), entries_length + 6)):
        return None
    counts = entries_length // 16
    total = int(counts.sum())
    out: dict[int, tuple[np.ndarray, _Payloads]] = {}
    if total == 0:
        return out
    before = np.cumsum(counts) - counts
    entry_at = np.repeat(pos + 15 + 8 - 16 * before, counts) + 16 * np.arange(total, dtype=np.int64)
    offsets_u = _gather(batch.raw_u8, entry_at, np.dtype("<u8"))  # message offsets inside each chunk's data
    sizes = batch.sizes[w_chunk]
    if np.any(sizes < 31) or np.any(offsets_u > np.repeat(sizes - 31, counts).astype(np.uint64)):
        return None  # a message record's head must lie inside its chunk
    at = offsets_u.astype(np.int64) + np.repeat(batch.bases[w_chunk], counts)
    limit = np.repeat(batch.bases[w_chunk] + sizes, counts)
    big = batch.data
    heads = _gather(np.frombuffer(big, dtype=np.uint8), at, MESSAGE_RECORD_DTYPE)
    lengths = heads["length"]
    channel_of = np.repeat(w_channel, counts)
    if (np.any(heads["opcode"] != OP_MESSAGE) or not np.array_equal(heads["channel"], channel_of)
            or lengths.min() < 22 or lengths.max() > np.uint64(len(big))):
        return None
    ends = at + 9 + lengths.astype(np.int64)
    if np.any(ends > limit):
        return None
    log_times = heads["log_time"].astype(np.int64)
    starts = at + 31
    for cid in dict.fromkeys(w_channel[counts > 0].tolist()):  # each channel's messages, in chunk order
        rows = np.flatnonzero(channel_of == cid)
        out[cid] = (log_times[rows], _Payloads(big, starts[rows], ends[rows]))
    return out


def _decode_chunks(path: str, fd: int, size: int, plan: _ChunkPlan, sinks: Mapping[int, list], emit,
                   proto: Mapping[int, tuple[str, ...]] | None = None) -> None:
    """Read, check and decode chunks in order; ``emit(cid, piece, sink)`` for each sink of each channel.

    Chunks are read in batches (:func:`_batch_bounds`: :data:`BATCH_CHUNKS` chunks, about
    :data:`BATCH_MAX_BYTES` at most) into buffers reused for every batch (one read when they lie
    close together; zstd decompressed straight into place) and CRC-checked, the next batches on a
    reading thread while one is decoded (:func:`_read_batches`),
    then the batch's message indexes are checked with a few gathers and each channel's messages of
    the batch are decoded at once (pieces in chunk order). A batch that does not check out is
    read again chunk by chunk, which names the corrupt chunk.

    `proto` maps the ids of binary channels to their decoders: protobuf ``/daq/accel`` (versions
    2, 3) to its channel names, version 3's status channels to their
    :class:`rig.log.record_proto.RecordCodec`. Their messages go where they lie to sinks with a
    ``decode_raw``, as decoded dicts to the others. A sink must not keep a reference to the
    batch's buffer past its call: the next batch reuses it.

    Raises
    ------
    RunLogError
        ``"<path>: the run log is corrupt (chunk at offset N: ...)"`` for any failure of a chunk.
    """
    batches = _read_batches(path, fd, size, plan)
    try:
        for batch, messages in batches:
            if messages is not None:
                with _chunk_errors(path, (int(plan.offset[batch.b0]),)):
                    _emit_messages(messages, sinks, emit, proto)
                continue
            for data, index_bytes, chunk, _ in batch.per_chunk():
                with _chunk_errors(path, chunk):
                    if len(index_bytes):
                        per_chunk = _messages_by_index_many(data, index_bytes, chunk[3], chunk[0] + chunk[1])
                    else:
                        per_chunk = {}
                        for cid, _ in chunk[3]:
                            times, parts = _messages_by_walk(data, cid)
                            per_chunk[cid] = (np.array(times, dtype=np.int64), _Payloads.from_parts(parts))
                    _emit_messages(per_chunk, sinks, emit, proto)
    finally:
        batches.close()  # no read left running on the file once this returns or raises


def _read_checked(buffers: "_BatchBuffers", path: str, fd: int, size: int, plan: _ChunkPlan, b0: int, b1: int,
                  dctx) -> tuple["_Batch", dict | None]:
    """Batch ``b0:b1`` read, decompressed and CRC-checked into `buffers`, with its messages
    (:func:`_messages_of_batch`; None: to be read chunk by chunk)."""
    batch = buffers.read(path, fd, size, plan, b0, b1, dctx)
    return batch, _located(batch)


def _located(batch: "_Batch") -> dict | None:
    """:func:`_messages_of_batch`, or None where anything does not check out."""
    try:
        return _messages_of_batch(batch)
    except Exception:  # noqa: BLE001 - anything odd: the chunk-by-chunk path says what and where
        return None


def _usable_cpus() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


def _read_batches(path: str, fd: int, size: int, plan: _ChunkPlan):
    """The plan's batches (:func:`_batch_bounds`) in order, each ``(batch, messages)``
    as :func:`_read_checked` gives them.

    With more than one batch (:data:`READ_AHEAD` of at least 2, and more than one CPU), the next
    batches are read, decompressed and CRC-checked on a reading thread while the caller decodes
    the current one (zstd, the CRC-32 and the read release the interpreter lock; the messages are
    located on the caller's thread, which balances the two threads' CPU): :data:`READ_AHEAD`
    sets of buffers take turns, so at most that many batches are in memory, and a batch's
    buffers are refilled only after the caller has finished with it. Errors come in the order of
    the serial read: a failure of batch k+1 is raised when the caller asks for it, after batch k.
    """
    starts = _batch_bounds(plan, BATCH_CHUNKS).tolist() if len(plan) else []
    bounds = list(zip(starts, starts[1:] + [len(plan)]))
    depth = min(READ_AHEAD, len(bounds)) if _usable_cpus() > 1 else 0  # on one CPU a thread only costs
    if depth < 2:
        dctx = zstd_decompressor()
        buffers = _BatchBuffers(plan, BATCH_CHUNKS)
        for b0, b1 in bounds:
            yield _read_checked(buffers, path, fd, size, plan, b0, b1, dctx)
        return
    dctx = zstd_decompressor()  # the reading thread's alone (a decompressor is not thread-safe)
    sets = [_BatchBuffers(plan, BATCH_CHUNKS) for _ in range(depth)]
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="rig-log-read") as pool:  # reads in order
        pending = deque(pool.submit(sets[k].read, path, fd, size, plan, *bounds[k], dctx) for k in range(depth - 1))
        try:
            for k in range(len(bounds)):
                ahead = k + depth - 1
                if ahead < len(bounds):  # into the set of batch k - 1, which the caller is done with
                    pending.append(pool.submit(sets[ahead % depth].read, path, fd, size, plan, *bounds[ahead], dctx))
                batch = pending.popleft().result()
                yield batch, _located(batch)
        finally:
            for future in pending:
                future.cancel()  # a read already running is waited for by the pool's shutdown


def _emit_messages(messages, sinks, emit, proto) -> None:
    """Decode each channel's messages (binary ones with numpy, JSON ones with one parse per
    channel) and hand them to its sinks."""
    for cid, (log_times, payloads) in messages.items():
        if not len(payloads):
            continue
        codec = proto.get(cid) if proto else None
        if codec is not None:
            for sink in sinks[cid]:
                decode_raw = getattr(sink, "decode_raw", None)
                if decode_raw is not None:
                    emit(cid, decode_raw(log_times, payloads, codec), sink)
                else:
                    emit(cid, sink.decode(log_times, _binary_records(payloads, codec)), sink)
            continue
        decoded = _loads(b"[" + b",".join(payloads.parts()) + b"]")
        del payloads
        if set(map(type, decoded)) != {dict}:
            raise CorruptRecord(f"a message of channel {cid} is not a JSON object")
        for sink in sinks[cid]:
            emit(cid, sink.decode(log_times, decoded), sink)


@contextmanager
def _chunk_errors(path: str, chunk: tuple):
    """Any failure inside becomes ``"<path>: the run log is corrupt (chunk at offset N: ...)"``."""
    try:
        yield
    except RigError:
        raise
    except CompressionUnavailable as e:
        raise run_log_error(path, _unreadable(e), e) from e
    except Exception as e:  # bad lengths, JSON, ...: the chunk is corrupt
        detail = str(e) if isinstance(e, CorruptRecord) else f"{type(e).__name__}: {e}"
        raise run_log_error(path, f"the run log is corrupt (chunk at offset {chunk[0]}: {detail})", e) from e


def _unreadable(e: CompressionUnavailable) -> str:
    """What :meth:`RunLog` says about chunks it cannot decompress here."""
    if e.package is None:
        return f"unsupported chunk compression {e.compression!r}"
    return f"needs the {e.package} package to read its {e.compression} chunks"


def _reading(method):
    """Turn any exception but a RigError escaping a reading method into "the run log is corrupt"."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except RigError:
            raise
        except Exception as e:  # a file that is not as documented must give a RunLogError, nothing else
            raise run_log_error(self.path, _corrupt(e), e) from e

    return wrapper


def _corrupt(e: BaseException) -> str:
    detail = str(e) if isinstance(e, CorruptRecord) else f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
    return f"the run log is corrupt ({detail})"


@dataclass(frozen=True)
class PhaseMarker:
    """Start or end of a test phase.

    Attributes
    ----------
    time_s : float
        Time of the marker, s since the start of the run.
    name : str
        Phase name (``settle``, ``excite``, ``release``, ...).
    event : str
        ``"start"`` or ``"end"``.
    """

    time_s: float
    name: str
    event: str


@dataclass
class AccelSeries:
    """Accelerometer samples of a run at the full DAQ rate.

    Attributes
    ----------
    time_s : numpy.ndarray
        Sample times, s since the start of the run (``offset + first_sample_index / rate``).
    channels : dict of str to numpy.ndarray
        Samples of each channel, g, same length as `time_s`. Also readable as attributes
        (``series.body_accel_g``) and items (``series["body_accel_g"]``).
    sample_rate_hz : float
        DAQ sample rate, Hz (nan if the log has no block).
    n_blocks : int
        Number of DAQ blocks read.
    overrun_blocks : int
        Blocks flagged ``overrun`` by the DAQ.
    gaps : int
        Blocks whose first sample index did not follow the previous block (lost samples; the
        time base stays right across a gap because it comes from the sample indices).
    """

    time_s: np.ndarray
    channels: dict[str, np.ndarray]
    sample_rate_hz: float
    n_blocks: int = 0
    overrun_blocks: int = 0
    gaps: int = 0

    @property
    def channel_names(self) -> tuple[str, ...]:
        """Channel names in log order."""
        return tuple(self.channels)

    def __getattr__(self, name: str) -> np.ndarray:
        channels = self.__dict__.get("channels", {})
        if name in channels:
            return channels[name]
        raise AttributeError(f"AccelSeries has no channel or attribute {name!r} (channels: {', '.join(channels)})")

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "time_s":
            return self.time_s
        return self.channels[name]

    def __len__(self) -> int:
        return int(self.time_s.size)


def _column(values: list) -> np.ndarray:
    """A numpy column from JSON values; None (JSON null, or a missing field) becomes NaN."""
    if not values:
        return np.array([], dtype=float)
    if any(v is None for v in values):
        kinds = {type(v) for v in values if v is not None}
        if kinds <= {int, float, bool}:
            return np.array([np.nan if v is None else float(v) for v in values], dtype=float)
        return np.array(["" if v is None else v for v in values], dtype=object if kinds - {str} else str)
    try:
        arr = np.asarray(values)
    except ValueError:  # ragged lists
        arr = np.empty(len(values), dtype=object)
        arr[:] = values
    return arr


class RunLog:
    """A finished run log, opened for reading. Use :meth:`open`.

    Attributes
    ----------
    path : str
        The file.
    metadata : dict of str to str
        The ``run`` metadata record.
    config_yaml : str
        The resolved config of the run, YAML text.
    start_time_ns : int
        Start of the run, ns since the Unix epoch (log times are ``start_time_ns + time_s``).
    """

    def __init__(self, path: str, stream: io.BufferedReader, reader: SeekingReader, summary, metadata, config_yaml):
        self.path = path
        self._stream = stream
        self._reader = reader
        self._summary = summary
        self.metadata: dict[str, str] = metadata
        self.config_yaml: str = config_yaml
        self.start_time_ns: int = int(metadata.get("start_time_ns", "0") or 0)
        seed = metadata.get("seed", "")
        #: The run's ``sim.seed`` (``None`` when the metadata has none: hardware runs).
        self.seed: int | None = int(seed) if seed.isdigit() else None
        self._extra_metadata: dict[str, dict[str, str]] = {}
        self._cache: dict[str, tuple[np.ndarray, list[dict]]] = {}
        self._accel: AccelSeries | None = None
        self._tables: dict[tuple[str, tuple[str, ...]], dict[str, np.ndarray]] = {}
        self._topic_ids = {ch.topic: cid for cid, ch in summary.channels.items()}

    # -- opening ------------------------------------------------------------------------------
    @classmethod
    def open(cls, path: str | os.PathLike) -> "RunLog":
        """Open a run log and check that it is one.

        Parameters
        ----------
        path : str or os.PathLike
            The MCAP file.

        Returns
        -------
        RunLog
            The open log (a context manager; :meth:`close` releases the file).

        Raises
        ------
        RunLogError
            If the file is missing, empty, not MCAP, truncated (its writer did not finish it),
            corrupt, or MCAP but not a run log of this project (no ``run`` metadata, or another
            ``rig_log_version``).
        """
        path = os.fspath(path)
        stream = open_log_file(path)
        try:
            return cls._open_stream(path, stream)
        except BaseException:
            stream.close()
            raise

    @classmethod
    def _open_stream(cls, path: str, stream) -> "RunLog":
        size = os.fstat(stream.fileno()).st_size
        if size == 0:
            raise run_log_error(path, "is empty, not a run log")
        head = stream.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            raise run_log_error(path, "is not an MCAP file (no MCAP magic at its start)")
        stream.seek(-len(MCAP_MAGIC), io.SEEK_END)
        if size < 2 * len(MCAP_MAGIC) or stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            # the mcap reader would fail with a misleading RecordLengthLimitExceeded
            raise run_log_error(
                path,
                "the log is truncated (the writer did not finish it); "
                f"rebuild it with: rig recover {shlex.quote(path)} --out FIXED.mcap",
            )
        try:
            check_footer(stream, size)
            stream.seek(0)
            reader = SeekingReader(stream, record_size_limit=size)
            summary = reader._summary = _read_summary(stream, size)  # mcap's iter_metadata uses it
            if summary is None:
                raise CorruptRecord("the file has no summary section")
            metadata_records = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            run = metadata_records.get("run")
            if run is None or "rig_log_version" not in run:
                raise run_log_error(path, "is an MCAP file but not a run log of this project (no 'run' metadata with rig_log_version)")
            if run["rig_log_version"] not in WRITABLE_VERSIONS:
                raise run_log_error(
                    path,
                    f"run log version {run['rig_log_version']!r} is not supported (this version reads "
                    f"{' and '.join(map(repr, WRITABLE_VERSIONS))})",
                )
            config_yaml = metadata_records.get("config", {}).get("yaml", "")
            log = cls(path, stream, reader, summary, run, config_yaml)
            log._size = size
            log._extra_metadata = {k: v for k, v in metadata_records.items() if k not in ("run", "config")}
        except RigError:
            raise
        except Exception as e:  # McapError, struct.error, EOFError, UnicodeDecodeError, ...: all corruption
            raise run_log_error(path, _corrupt(e), e) from e
        return log

    _size: int = 0

    def close(self) -> None:
        """Release the file (idempotent)."""
        self._stream.close()

    def __enter__(self) -> "RunLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- raw access ---------------------------------------------------------------------------
    @property
    def topics(self) -> dict[str, int]:
        """Message count of each topic in the log."""
        counts = self._summary.statistics.channel_message_counts if self._summary.statistics else {}
        return {ch.topic: int(counts.get(cid, 0)) for cid, ch in self._summary.channels.items()}

    def channel_metadata(self, topic: str) -> dict[str, str]:
        """The MCAP channel metadata of a topic (empty if the topic is absent)."""
        cid = self._topic_ids.get(topic)
        return dict(self._summary.channels[cid].metadata) if cid is not None else {}

    @_reading
    def attachments(self) -> dict[str, tuple[str, bytes]]:
        """Every attachment: name -> (media type, data)."""
        return {a.name: (a.media_type, a.data) for a in self._reader.iter_attachments()}

    @_reading
    def preload(self, topics: Iterable[str] = (), tables: Mapping[str, Sequence[str]] | None = None) -> None:
        """Read and decode several topics in one pass over the file (then cached).

        Every chunk that holds one of the topics is read, checked (CRC-32) and decompressed
        once, whatever the number of topics.

        Parameters
        ----------
        topics : iterable of str
            Topics that will be asked for next. ``/daq/accel`` is decoded straight into the
            numpy arrays of :meth:`accel`; any other topic is cached as decoded records (for
            :meth:`records`, :meth:`phases`, :meth:`topic_table` without `fields`).
        tables : mapping of str to sequence of str, optional
            Topics to decode straight into numpy columns, with their fields, for later
            :meth:`topic_table` calls with those fields (or fewer): no record is kept as a
            Python object, so long status topics cost only their columns.
        """
        topics = list(topics)
        want_accel = DAQ_ACCEL in topics and self._accel is None
        records = [t for t in topics if t != DAQ_ACCEL and t not in self._cache]
        todo_tables = {}
        for topic, fields in (tables or {}).items():
            names = _table_fields(fields)
            if topic not in self._cache and self._cached_table(topic, names) is None:
                todo_tables[topic] = names
        if want_accel or records or todo_tables:
            self._scan(accel=want_accel, records=records, tables=todo_tables)

    @_reading
    def records(self, topic: str) -> list[dict]:
        """Every record of a topic, decoded, in log-time order (empty if the topic is absent)."""
        if topic not in self._cache:
            self._scan(records=[topic])
        return self._cache[topic][1]

    def extra_metadata(self, name: str) -> dict[str, str] | None:
        """A metadata record of the log other than ``run`` and ``config``.

        Parameters
        ----------
        name : str
            The record's name, e.g. ``recorder`` (the recorder's final counters) or
            ``recovery`` (written by ``rig recover``, see docs/run-log-format.md).

        Returns
        -------
        dict of str to str or None
            A copy of the record's key/value strings; None if the log has no such record.
        """
        record = self._extra_metadata.get(name)
        return dict(record) if record is not None else None

    @property
    def extra_metadata_names(self) -> tuple[str, ...]:
        """Names of the metadata records other than ``run`` and ``config``, in file order."""
        return tuple(self._extra_metadata)

    def _cached_table(self, topic: str, names: tuple[str, ...]) -> dict[str, np.ndarray] | None:
        for key, table in self._tables.items():
            if key[0] == topic and set(names) <= set(key[1]):
                return {f: table[f] for f in names}
        return None

    def _scan(self, accel: bool = False, records: Sequence[str] = (), tables: Mapping[str, tuple[str, ...]] | None = None) -> None:
        """One pass over the chunks: fill the accel series, record caches and column tables asked for.

        Each chunk holding a wanted channel is read, decompressed and CRC-checked once; its
        messages are decoded topic by topic (one JSON parse per chunk and topic) and turned into
        numpy at once, so nothing but the returned arrays grows with the length of the log.
        """
        specs: dict[int, list[tuple]] = {}
        if accel:
            names_meta = self.channel_metadata(DAQ_ACCEL).get("accel_channels", "")
            cid = self._topic_ids.get(DAQ_ACCEL)
            counts = self._summary.statistics.channel_message_counts if self._summary.statistics else {}
            names = tuple(names_meta.split(",")) if names_meta else ()
            hint = int(counts.get(cid, 0)) if cid is not None else 0
            specs.setdefault(cid, []).append(("accel", DAQ_ACCEL, names, hint))
        for topic in records:
            specs.setdefault(self._topic_ids.get(topic), []).append(("records", topic))
        for topic, names in (tables or {}).items():
            specs.setdefault(self._topic_ids.get(topic), []).append(("table", topic, names))
        present = {cid: s for cid, s in specs.items() if cid is not None}
        chunks = _ChunkPlan(self._summary.chunk_table, present)
        proto: dict[int, Any] = {}
        for cid in present:
            channel = self._summary.channels[cid]
            if channel.message_encoding == daq_proto.MESSAGE_ENCODING and channel.topic == DAQ_ACCEL:
                names_meta = channel.metadata.get("accel_channels", "")
                proto[cid] = tuple(names_meta.split(",")) if names_meta else ()
            elif channel.message_encoding == record_proto.MESSAGE_ENCODING:
                schema = self._summary.schemas.get(channel.schema_id)
                codec = record_proto.CODECS.get(schema.name) if schema is not None else None
                if codec is None:
                    raise run_log_error(self.path, f"{channel.topic}: no decoder for its protobuf schema "
                                        f"{schema.name if schema is not None else channel.schema_id!r}")
                proto[cid] = codec
        sinks = _make_sinks(self.path, present, proto)
        _decode_chunks(self.path, self._stream.fileno(), self._size, chunks, sinks,
                       lambda cid, piece, s: s.append(piece), proto)
        by_spec = {(cid, i): sink for cid, lst in sinks.items() for i, sink in enumerate(lst)}
        for cid, lst in specs.items():
            for i, spec in enumerate(lst):
                sink = by_spec.get((cid, i)) or _make_sinks(self.path, {0: [spec]})[0][0]
                if spec[0] == "accel":
                    self._accel = sink.finish()
                elif spec[0] == "records":
                    self._cache[spec[1]] = sink.finish()
                else:
                    self._tables[(spec[1], spec[2])] = sink.finish()

    # -- the run's data -----------------------------------------------------------------------
    @_reading
    def accel(self) -> AccelSeries:
        """The accelerometer samples of the run at the full DAQ rate.

        Returns
        -------
        AccelSeries
            ``time_s`` and one array per channel (g), concatenated from the ``/daq/accel``
            blocks. Sample times are ``offset + first_sample_index / sample_rate_hz`` with the
            offset (median over blocks of ``time_s - first_sample_index / rate``) putting them
            on the time base of the records: s since ``start_time_ns``.

        Raises
        ------
        RunLogError
            If blocks disagree on the sample rate or on the channels, or the log is corrupt.
            Non-finite samples (JSON null) are NaN here; :func:`rig.analysis.rig_tests.analyze_run`
            refuses a window that holds any.
        """
        if self._accel is None:
            self._scan(accel=True)
        return self._accel

    @_reading
    def phases(self) -> list[PhaseMarker]:
        """The phase markers of the run, in time order."""
        return [PhaseMarker(float(r["time_s"]), str(r["name"]), str(r["event"])) for r in self.records(PHASE)]

    @_reading
    def phase_span(self, name: str) -> tuple[float, float | None] | None:
        """Start and end of the first phase called `name`, s.

        Returns
        -------
        tuple of (float, float or None), or None
            ``(start_s, end_s)``; ``end_s`` is None if the phase has no end marker; None if the
            phase never started.
        """
        start = None
        for m in self.phases():
            if m.name != name:
                continue
            if m.event == "start" and start is None:
                start = m.time_s
            elif m.event == "end" and start is not None:
                return start, m.time_s
        return (start, None) if start is not None else None

    @_reading
    def topic_table(self, topic: str, fields: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """Fields of a topic's records as numpy columns (statuses, commands, timing).

        Parameters
        ----------
        topic : str
            E.g. ``/motor/status``.
        fields : sequence of str, optional
            Fields to return; default every field of the first record. ``time_s`` is always
            included.

        Returns
        -------
        dict of str to numpy.ndarray
            One array per field, one element per record in time order. Numbers become float or
            int arrays, strings str arrays; a field missing from a record (or null) is NaN
            (numbers) or "" (strings). A topic absent from the log gives empty arrays. With
            `fields` given, the records are decoded straight into these columns (no record is
            kept) and the table is cached: do not modify its arrays.
        """
        if fields is None or topic in self._cache:  # every field of the first record: from the records
            records = self.records(topic)
            if fields is None:
                fields = list(records[0]) if records else ["time_s"]
            return {f: _column([r.get(f) for r in records]) for f in _table_fields(fields)}
        names = _table_fields(fields)
        table = self._cached_table(topic, names)
        if table is None:
            self._scan(tables={topic: names})
            table = self._cached_table(topic, names)
        return table

    @_reading
    def summary(self) -> dict[str, Any]:
        """The ``/run/summary`` record (the last one), with the recorder's final counters.

        Returns
        -------
        dict
            The summary record, empty if the run wrote none. Its ``recorder`` entry holds the
            recorder's final ``written_records``, ``dropped_records`` and ``max_queue_depth``.
        """
        records = self.records(RUN_SUMMARY)
        result = dict(records[-1]) if records else {}
        final = self._extra_metadata.get("recorder")
        if final:
            result["recorder"] = {k: int(v) if v.lstrip("-").isdigit() else v for k, v in final.items()}
        return result
