"""Reading a run log back (format: docs/run-log-format.md).

:meth:`RunLog.open` checks that a file is a finished run log of this project and raises
:class:`~rig.errors.RunLogError` with a one-line message naming the file and the problem
otherwise. Topics are read chunk by chunk straight from the MCAP index and decoded in bulk
(one ``json.loads`` per chunk and topic), which is several times faster than iterating
``mcap``'s messages one by one.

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
import zlib
from dataclasses import dataclass
from itertools import chain
from typing import Any, Iterable, Sequence

import numpy as np

from rig.errors import RigError, RunLogError
from rig.recorder import ACCEL_SUFFIX, RIG_LOG_VERSION

from mcap.reader import SeekingReader

try:  # optional: decodes JSON several times faster than the stdlib
    import orjson

    _loads = orjson.loads
except ImportError:  # pragma: no cover
    _loads = json.loads
try:
    import zstandard
except ImportError:  # pragma: no cover
    zstandard = None
try:
    import lz4.frame as lz4_frame
except ImportError:  # pragma: no cover
    lz4_frame = None

MCAP_MAGIC = b"\x89MCAP0\r\n"
_OP_FOOTER = 0x02
_OP_MESSAGE = 0x05
_OP_CHUNK = 0x06
_OP_MESSAGE_INDEX = 0x07
_HEAD = struct.Struct("<BQ")  # opcode, record length
_MSG = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQII")  # start time, end time, uncompressed size, uncompressed crc, compression length
_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, summary offset start, summary crc


class _Corrupt(Exception):
    """A check of the file's structure failed (turned into a RunLogError naming the file)."""


def _messages_by_index(data: bytes, index_bytes: bytes, at: int, channel_id: int) -> tuple[list[int], list[bytes]]:
    """Log times and payloads of one channel's messages in a chunk, from its MessageIndex record.

    `at` is the offset of the MessageIndex record in `index_bytes`; its entries are
    ``(log_time u64, offset u64)`` pairs, offsets of the Message records in the chunk's data.
    The index is not covered by a CRC, so every offset is checked to point at a message record
    of `channel_id` inside the (CRC-checked) chunk data, and the log times are taken from those
    records, not from the index.

    Raises
    ------
    _Corrupt
        If the index record or an offset in it is bad.
    """
    if at < 0 or at + 15 > len(index_bytes):
        raise _Corrupt(f"message index at {at} lies outside the chunk's index records")
    opcode, length = _HEAD.unpack_from(index_bytes, at)
    (index_channel, entries_length) = struct.unpack_from("<HI", index_bytes, at + 9)
    if opcode != _OP_MESSAGE_INDEX or index_channel != channel_id:
        raise _Corrupt(f"expected a message index of channel {channel_id}, found opcode {opcode:#x} channel {index_channel}")
    if entries_length % 16 or at + 15 + entries_length > len(index_bytes) or length != 6 + entries_length:
        raise _Corrupt(f"message index of channel {channel_id} has a bad length ({entries_length} bytes)")
    entries = np.frombuffer(index_bytes, dtype="<u8", count=entries_length // 8, offset=at + 15).reshape(-1, 2)
    if entries.size == 0:
        return [], []
    n = len(data)
    if n < 31 or np.any(entries[:, 1] > np.uint64(n - 31)):
        raise _Corrupt(f"message index of channel {channel_id} points outside the chunk")
    offsets = entries[:, 1].astype(np.int64)
    raw = np.frombuffer(data, dtype=np.uint8)
    heads = raw[offsets[:, None] + np.arange(31)]  # opcode, length, channel id, sequence, log time
    lengths = heads[:, 1:9].copy().view("<u8").ravel()
    channels = heads[:, 9:11].copy().view("<u2").ravel()
    if np.any(heads[:, 0] != _OP_MESSAGE) or np.any(channels != channel_id):
        raise _Corrupt(f"message index of channel {channel_id} points at a record that is not its message")
    if np.any(lengths < 22) or np.any(lengths > np.uint64(n)) or np.any(offsets + 9 + lengths.astype(np.int64) > n):
        raise _Corrupt(f"a message of channel {channel_id} has a bad record length")
    log_times = heads[:, 15:23].copy().view("<u8").ravel()
    starts = (offsets + 9 + 22).tolist()
    ends = (offsets + 9 + lengths.astype(np.int64)).tolist()
    return log_times.tolist(), [data[a:b] for a, b in zip(starts, ends)]


def _messages_by_walk(data: bytes, channel_id: int) -> tuple[list[int], list[bytes]]:
    """Log times and payloads of one channel's messages in a chunk, walking every record."""
    times: list[int] = []
    parts: list[bytes] = []
    pos, end = 0, len(data)
    unpack_head, unpack_msg = _HEAD.unpack_from, _MSG.unpack_from
    while pos < end:
        if pos + 9 > end:
            raise _Corrupt(f"a record header at {pos} runs past the end of the chunk")
        opcode, length = unpack_head(data, pos)
        body = pos + 9
        pos = body + length
        if pos > end:
            raise _Corrupt(f"a record at {body - 9} runs past the end of the chunk (length {length})")
        if opcode == _OP_MESSAGE:
            if length < 22:
                raise _Corrupt(f"a message record at {body - 9} is too short ({length} bytes)")
            cid, _seq, log_time, _pub = unpack_msg(data, body)
            if cid == channel_id:
                times.append(log_time)
                parts.append(data[body + 22 : pos])
    return times, parts


def _reading(method):
    """Turn any exception but a RigError escaping a reading method into "the run log is corrupt"."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except RigError:
            raise
        except Exception as e:  # a file that is not as documented must give a RunLogError, nothing else
            raise _fail(self.path, _corrupt(e), e) from e

    return wrapper


def _corrupt(e: BaseException) -> str:
    detail = str(e) if isinstance(e, _Corrupt) else f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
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


def _fail(path: str, problem: str, cause: BaseException | None = None) -> RunLogError:
    problem = " ".join(str(problem).split())  # one line, whatever the cause's message holds
    err = RunLogError(f"{path}: {problem}")
    err.__cause__ = cause
    return err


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


def _check_summary_crc(stream, size: int) -> None:
    """Check the summary section against the footer's CRC-32 (0 means the writer wrote none).

    Raises
    ------
    _Corrupt
        If the footer is malformed or the CRC differs.
    """
    footer_at = size - len(MCAP_MAGIC) - _FOOTER.size
    if footer_at < len(MCAP_MAGIC):
        raise _Corrupt("the file is too short for an MCAP footer")
    stream.seek(footer_at)
    opcode, length, summary_start, _offsets_start, crc = _FOOTER.unpack(stream.read(_FOOTER.size))
    if opcode != _OP_FOOTER or length != _FOOTER.size - 9:
        raise _Corrupt(f"no footer record before the closing magic (opcode {opcode:#x})")
    if summary_start and not len(MCAP_MAGIC) <= summary_start <= footer_at:
        raise _Corrupt(f"the footer points at a summary at {summary_start}, outside the file")
    if crc and summary_start:
        stream.seek(summary_start)
        summary_bytes = stream.read(footer_at + _FOOTER.size - 4 - summary_start)
        if zlib.crc32(summary_bytes) != crc:
            raise _Corrupt("CRC mismatch of the summary section")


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
        self._extra_metadata: dict[str, dict[str, str]] = {}
        self._cache: dict[str, tuple[np.ndarray, list[dict]]] = {}
        self._accel: AccelSeries | None = None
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
        try:
            stream = open(path, "rb")
        except FileNotFoundError as e:
            raise _fail(path, "no such run log", e) from e
        except IsADirectoryError as e:
            raise _fail(path, "is a directory, not a run log", e) from e
        except OSError as e:
            raise _fail(path, f"cannot open the run log: {e.strerror or e}", e) from e
        try:
            return cls._open_stream(path, stream)
        except BaseException:
            stream.close()
            raise

    @classmethod
    def _open_stream(cls, path: str, stream) -> "RunLog":
        size = os.fstat(stream.fileno()).st_size
        if size == 0:
            raise _fail(path, "is empty, not a run log")
        head = stream.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            raise _fail(path, "is not an MCAP file (no MCAP magic at its start)")
        stream.seek(-len(MCAP_MAGIC), io.SEEK_END)
        if size < 2 * len(MCAP_MAGIC) or stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            # the mcap reader would fail with a misleading RecordLengthLimitExceeded
            raise _fail(
                path,
                "the log is truncated (the writer did not finish it); "
                f"rebuild it with: rig recover {shlex.quote(path)} --out FIXED.mcap",
            )
        try:
            _check_summary_crc(stream, size)
            stream.seek(0)
            reader = SeekingReader(stream, record_size_limit=size)
            summary = reader.get_summary()
            if summary is None:
                raise _Corrupt("the file has no summary section")
            metadata_records = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            run = metadata_records.get("run")
            if run is None or "rig_log_version" not in run:
                raise _fail(path, "is an MCAP file but not a run log of this project (no 'run' metadata with rig_log_version)")
            if run["rig_log_version"] != RIG_LOG_VERSION:
                raise _fail(
                    path,
                    f"run log version {run['rig_log_version']!r} is not supported (this version reads {RIG_LOG_VERSION!r})",
                )
            config_yaml = metadata_records.get("config", {}).get("yaml", "")
            log = cls(path, stream, reader, summary, run, config_yaml)
            log._size = size
            log._extra_metadata = {k: v for k, v in metadata_records.items() if k not in ("run", "config")}
        except RigError:
            raise
        except Exception as e:  # McapError, struct.error, EOFError, UnicodeDecodeError, ...: all corruption
            raise _fail(path, _corrupt(e), e) from e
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
    def preload(self, topics: Iterable[str]) -> None:
        """Read and decode several topics in one pass over the file (then cached).

        Parameters
        ----------
        topics : iterable of str
            Topics that will be asked for next (e.g. by the analysis). ``/daq/accel`` is
            skipped: :meth:`accel` reads it on its own, converting each chunk to numpy at once.
        """
        wanted = [t for t in topics if t not in self._cache and t != "/daq/accel"]  # accel(): own path
        if wanted:
            self._cache.update(self._read_topics(wanted))

    @_reading
    def records(self, topic: str) -> list[dict]:
        """Every record of a topic, decoded, in log-time order (empty if the topic is absent)."""
        return self._load(topic)[1]

    def _load(self, topic: str) -> tuple[np.ndarray, list[dict]]:
        if topic not in self._cache:
            self._cache.update(self._read_topics([topic]))
        return self._cache[topic]

    def _read_topics(self, topics: Sequence[str]) -> dict[str, tuple[np.ndarray, list[dict]]]:
        ids = {self._topic_ids[t]: t for t in topics if t in self._topic_ids}
        out: dict[str, tuple[np.ndarray, list[dict]]] = {t: (np.array([], dtype=np.int64), []) for t in topics}
        times: dict[int, list[int]] = {cid: [] for cid in ids}
        datas: dict[int, list[dict]] = {cid: [] for cid in ids}
        for cid, log_times, records in self._iter_chunks(ids):
            times[cid].extend(log_times)
            datas[cid].extend(records)
        for cid, topic in ids.items():
            t = np.asarray(times[cid], dtype=np.int64)
            recs = datas[cid]
            if t.size > 1 and np.any(np.diff(t) < 0):  # chunks may overlap in time
                order = np.argsort(t, kind="stable")
                t = t[order]
                recs = [recs[i] for i in order]
            out[topic] = (t, recs)
        return out

    def _iter_chunks(self, ids: Iterable[int]):
        """Yield ``(channel id, log times, decoded records)`` chunk by chunk, in chunk time order."""
        ids = list(ids)
        if not ids:
            return
        chunk_indexes = [c for c in self._summary.chunk_indexes if any(cid in c.message_index_offsets for cid in ids)]
        chunk_indexes.sort(key=lambda c: (c.message_start_time, c.chunk_start_offset))
        for ci in chunk_indexes:
            try:
                data, index_bytes = self._read_chunk(ci)
                base = ci.chunk_start_offset + ci.chunk_length
                decoded = []
                for cid in ids:
                    at = ci.message_index_offsets.get(cid)
                    if at is None:
                        continue
                    if index_bytes:
                        log_times, parts = _messages_by_index(data, index_bytes, at - base, cid)
                    else:
                        log_times, parts = _messages_by_walk(data, cid)
                    if parts:
                        records = _loads(b"[" + b",".join(parts) + b"]")
                        if not all(type(r) is dict for r in records):
                            raise _Corrupt(f"a message of channel {cid} is not a JSON object")
                        decoded.append((cid, log_times, records))
            except RigError:
                raise
            except Exception as e:  # bad lengths, JSON, ...: the chunk is corrupt
                where = f"chunk at offset {ci.chunk_start_offset}"
                detail = str(e) if isinstance(e, _Corrupt) else f"{type(e).__name__}: {e}"
                raise _fail(self.path, f"the run log is corrupt ({where}: {detail})", e) from e
            yield from decoded

    def _read_chunk(self, ci) -> tuple[bytes, bytes]:
        """The checked, decompressed data of a chunk and the bytes of its message indexes.

        Raises
        ------
        _Corrupt
            If the chunk record does not match its index, lies outside the file, does not
            decompress, or its data has another size or CRC-32 than the chunk declares.
        """
        start, length, index_length = ci.chunk_start_offset, ci.chunk_length, ci.message_index_length
        if start < 0 or length < 9 + _CHUNK_HEAD.size + 8 or start + length + index_length > self._size:
            raise _Corrupt("its index points outside the file")
        self._stream.seek(start)
        raw = self._stream.read(length)
        opcode, record_length = _HEAD.unpack_from(raw, 0)
        if opcode != _OP_CHUNK or 9 + record_length != length:
            raise _Corrupt(f"no chunk record of {length} bytes there (opcode {opcode:#x}, length {record_length})")
        _t0, _t1, uncompressed_size, crc, compression_length = _CHUNK_HEAD.unpack_from(raw, 9)
        at = 9 + _CHUNK_HEAD.size
        if at + compression_length + 8 > length:
            raise _Corrupt(f"bad compression name length {compression_length}")
        compression = raw[at : at + compression_length].decode("utf-8")
        at += compression_length
        (data_length,) = struct.unpack_from("<Q", raw, at)
        at += 8
        if at + data_length != length:
            raise _Corrupt(f"its records length {data_length} does not fill the chunk record")
        data = self._decompress(compression, raw[at:], uncompressed_size)
        if len(data) != uncompressed_size:
            raise _Corrupt(f"its data decompress to {len(data)} bytes, not the {uncompressed_size} it declares")
        if crc and zlib.crc32(data) != crc:
            raise _Corrupt("CRC mismatch of its data")
        index_bytes = b""
        if index_length:
            index_bytes = self._stream.read(index_length)  # the message indexes follow the chunk
        return data, index_bytes

    def _decompress(self, compression: str, data: bytes, uncompressed_size: int) -> bytes:
        if compression == "zstd":
            if zstandard is None:
                raise _fail(self.path, "needs the zstandard package to read its zstd chunks")
            try:
                return zstandard.ZstdDecompressor().decompress(data, max_output_size=uncompressed_size)
            except (zstandard.ZstdError, MemoryError) as e:
                raise _Corrupt(f"zstd decompression failed: {e}") from e
        if compression == "lz4":
            if lz4_frame is None:
                raise _fail(self.path, "needs the lz4 package to read its lz4 chunks")
            try:
                return lz4_frame.decompress(data)
            except (RuntimeError, MemoryError, ValueError) as e:
                raise _Corrupt(f"lz4 decompression failed: {e}") from e
        if compression == "":
            return data
        raise _fail(self.path, f"unsupported chunk compression {compression!r}")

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
            Non-finite samples (JSON null) are NaN here; :func:`rig.analysis.analyze_run`
            refuses a window that holds any.
        """
        if self._accel is not None:
            return self._accel
        names_meta = self.channel_metadata("/daq/accel").get("accel_channels", "")
        names: tuple[str, ...] = tuple(names_meta.split(",")) if names_meta else ()
        cid = self._topic_ids.get("/daq/accel")
        parts: dict[str, list[np.ndarray]] = {n: [] for n in names}
        first_l, length_l, time_l, rates = [], [], [], set()
        overruns = 0
        # converted to numpy chunk by chunk: an hour of blocks never exists as Python objects
        for _, _, blocks in self._iter_chunks([cid] if cid is not None else []):
            if not names:
                names = tuple(k for k in blocks[0] if k.endswith(ACCEL_SUFFIX))
                parts = {n: [] for n in names}
                if not names:
                    raise _fail(self.path, f"a /daq/accel block has no channel (no field ending in {ACCEL_SUFFIX})")
            try:
                lengths = [len(b[names[0]]) for b in blocks]
                for name in names:
                    flat = list(chain.from_iterable(b[name] for b in blocks))
                    if len(flat) != sum(lengths):
                        raise _fail(self.path, f"/daq/accel channel {name} has blocks of another length than {names[0]}")
                    try:
                        parts[name].append(np.array(flat, dtype=float))
                    except TypeError:  # nulls (non-finite samples)
                        parts[name].append(np.array([np.nan if x is None else x for x in flat], dtype=float))
                first_l.extend(b["first_sample_index"] for b in blocks)
                time_l.extend(b["time_s"] for b in blocks)
                rates.update(b["sample_rate_hz"] for b in blocks)
                overruns += sum(1 for b in blocks if b.get("overrun"))
            except KeyError as e:
                raise _fail(self.path, f"a /daq/accel block lacks the field {e.args[0]}", e) from e
            length_l.extend(lengths)
        if not first_l:
            self._accel = AccelSeries(np.array([], dtype=float), {n: np.array([], dtype=float) for n in names}, float("nan"))
            return self._accel
        if len(rates) != 1:
            raise _fail(self.path, f"/daq/accel blocks disagree on the sample rate ({sorted(rates)} Hz)")
        rate = float(rates.pop())
        first = np.array(first_l, dtype=np.int64)
        lengths = np.array(length_l, dtype=np.int64)
        block_t = np.array(time_l, dtype=float)
        channels = {n: np.concatenate(parts[n]) for n in names}
        starts = np.cumsum(lengths) - lengths
        if first.size > 1 and np.any(np.diff(first) < 0):  # blocks out of order: sort them
            order = np.argsort(first, kind="stable")
            take = np.concatenate([np.arange(starts[i], starts[i] + lengths[i]) for i in order])
            channels = {n: v[take] for n, v in channels.items()}
            first, lengths, block_t = first[order], lengths[order], block_t[order]
            starts = np.cumsum(lengths) - lengths
        offset_s = float(np.median(block_t - first / rate))
        index = np.repeat(first - starts, lengths) + np.arange(lengths.sum())
        time_s = offset_s + index / rate
        gaps = int(np.count_nonzero(first[1:] != first[:-1] + lengths[:-1]))
        self._accel = AccelSeries(time_s, channels, rate, n_blocks=int(first.size), overrun_blocks=overruns, gaps=gaps)
        return self._accel

    @_reading
    def phases(self) -> list[PhaseMarker]:
        """The phase markers of the run, in time order."""
        return [PhaseMarker(float(r["time_s"]), str(r["name"]), str(r["event"])) for r in self.records("/phase")]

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
            (numbers) or "" (strings). A topic absent from the log gives empty arrays.
        """
        records = self.records(topic)
        if fields is None:
            fields = list(records[0]) if records else ["time_s"]
        names = ["time_s", *[f for f in fields if f != "time_s"]]
        return {f: _column([r.get(f) for r in records]) for f in names}

    @_reading
    def summary(self) -> dict[str, Any]:
        """The ``/run/summary`` record (the last one), with the recorder's final counters.

        Returns
        -------
        dict
            The summary record, empty if the run wrote none. Its ``recorder`` entry holds the
            recorder's final ``written_records``, ``dropped_records`` and ``max_queue_depth``.
        """
        records = self.records("/run/summary")
        result = dict(records[-1]) if records else {}
        final = self._extra_metadata.get("recorder")
        if final:
            result["recorder"] = {k: int(v) if v.lstrip("-").isdigit() else v for k, v in final.items()}
        return result
