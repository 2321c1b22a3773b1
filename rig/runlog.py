"""Reading a run log back (format: docs/run-log-format.md).

:meth:`RunLog.open` checks that a file is a finished run log of this project and raises
:class:`~rig.errors.RunLogError` with a one-line message naming the file and the problem
otherwise. Topics are read chunk by chunk straight from the MCAP index and decoded in bulk
(one ``json.loads`` per chunk and topic), which is several times faster than iterating
``mcap``'s messages one by one.
"""

from __future__ import annotations

import io
import json
import os
import struct
from dataclasses import dataclass
from itertools import chain
from typing import Any, Iterable, Sequence

import numpy as np

from rig.errors import RunLogError
from rig.recorder import ACCEL_SUFFIX, RIG_LOG_VERSION

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Chunk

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
_OP_MESSAGE = 0x05
_OP_MESSAGE_INDEX = 0x07
_HEAD = struct.Struct("<BQ")  # opcode, record length
_MSG = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _messages_by_index(data: bytes, index_bytes: bytes, at: int) -> tuple[list[int], list[bytes]]:
    """Log times and payloads of one channel's messages in a chunk, from its MessageIndex record.

    `at` is the offset of the MessageIndex record in `index_bytes`; its entries are
    ``(log_time u64, offset u64)`` pairs, offsets of the Message records in the chunk's data.
    """
    opcode, _length = _HEAD.unpack_from(index_bytes, at)
    if opcode != _OP_MESSAGE_INDEX:
        raise ValueError(f"expected a message index record, found opcode {opcode:#x}")
    (entries_length,) = struct.unpack_from("<I", index_bytes, at + 11)
    entries = np.frombuffer(index_bytes, dtype="<u8", count=entries_length // 8, offset=at + 15).reshape(-1, 2)
    if entries.size == 0:
        return [], []
    offsets = entries[:, 1].astype(np.int64)
    raw = np.frombuffer(data, dtype=np.uint8)
    lengths = raw[(offsets + 1)[:, None] + np.arange(8)].copy().view("<u8").ravel().astype(np.int64)
    starts = (offsets + 9 + 22).tolist()
    ends = (offsets + 9 + lengths).tolist()
    return entries[:, 0].tolist(), [data[a:b] for a, b in zip(starts, ends)]


def _messages_by_walk(data: bytes, channel_id: int) -> tuple[list[int], list[bytes]]:
    """Log times and payloads of one channel's messages in a chunk, walking every record."""
    times: list[int] = []
    parts: list[bytes] = []
    pos, end = 0, len(data)
    unpack_head, unpack_msg = _HEAD.unpack_from, _MSG.unpack_from
    while pos < end:
        opcode, length = unpack_head(data, pos)
        body = pos + 9
        pos = body + length
        if opcode == _OP_MESSAGE:
            cid, _seq, log_time, _pub = unpack_msg(data, body)
            if cid == channel_id:
                times.append(log_time)
                parts.append(data[body + 22 : pos])
    return times, parts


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
                "recovering the completed chunks of such a log is not supported yet",
            )
        stream.seek(0)
        try:
            reader = SeekingReader(stream)
            summary = reader.get_summary()
            if summary is None:
                raise McapError("the file has no summary section")
            metadata_records = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except (McapError, struct.error, EOFError, ValueError, UnicodeDecodeError) as e:
            raise _fail(path, f"the MCAP file is corrupt ({e})", e) from e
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
        log._extra_metadata = {k: v for k, v in metadata_records.items() if k not in ("run", "config")}
        return log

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

    def attachments(self) -> dict[str, tuple[str, bytes]]:
        """Every attachment: name -> (media type, data)."""
        try:
            return {a.name: (a.media_type, a.data) for a in self._reader.iter_attachments()}
        except (McapError, struct.error) as e:
            raise _fail(self.path, f"the MCAP file is corrupt ({e})", e) from e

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
        stream = self._stream
        try:
            for ci in chunk_indexes:
                stream.seek(ci.chunk_start_offset + 9)
                chunk = Chunk.read(ReadDataStream(stream))
                data = self._decompress(chunk)
                index_bytes = b""
                if ci.message_index_length:
                    stream.seek(ci.chunk_start_offset + ci.chunk_length)
                    index_bytes = stream.read(ci.message_index_length)
                base = ci.chunk_start_offset + ci.chunk_length
                for cid in ids:
                    at = ci.message_index_offsets.get(cid)
                    if at is None:
                        continue
                    if index_bytes:
                        log_times, parts = _messages_by_index(data, index_bytes, at - base)
                    else:
                        log_times, parts = _messages_by_walk(data, cid)
                    if parts:
                        yield cid, log_times, _loads(b"[" + b",".join(parts) + b"]")
        except (McapError, struct.error, ValueError, EOFError, IndexError) as e:
            raise _fail(self.path, f"the MCAP file is corrupt ({type(e).__name__}: {e})", e) from e

    def _decompress(self, chunk: Chunk) -> bytes:
        if chunk.compression == "zstd":
            if zstandard is None:
                raise _fail(self.path, "needs the zstandard package to read its zstd chunks")
            return zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        if chunk.compression == "lz4":
            if lz4_frame is None:
                raise _fail(self.path, "needs the lz4 package to read its lz4 chunks")
            return lz4_frame.decompress(chunk.data)
        if chunk.compression == "":
            return chunk.data
        raise _fail(self.path, f"unsupported chunk compression {chunk.compression!r}")

    # -- the run's data -----------------------------------------------------------------------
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
            If blocks disagree on the sample rate or on the channels.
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

    def phases(self) -> list[PhaseMarker]:
        """The phase markers of the run, in time order."""
        return [PhaseMarker(float(r["time_s"]), str(r["name"]), str(r["event"])) for r in self.records("/phase")]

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
