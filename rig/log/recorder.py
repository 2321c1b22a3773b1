"""The run recorder: one self-describing MCAP file per run (format: docs/run-log-format.md).

The run loop calls :meth:`RunRecorder.write` once per item. ``write`` only appends the record
to a bounded in-memory queue; a background thread encodes it and writes it to the MCAP file
(with :class:`rig.log.mcap_writer.McapWriter`, about 1 us per message). The loop never waits for
the disk: when the queue is full, records are dropped and counted (``on_full="drop"``, for
wall-clock runs), or the caller waits for room (``on_full="block"``, for virtual-clock runs,
where nothing must be lost and there is no deadline to miss). With ``writer="process"``
(``log.writer``) the thread only feeds a child process through a pipe and the child encodes and
writes (:mod:`rig.log.writer_process`): the same file, off this process's interpreter lock.

Format version 3 (the default): as version 2, but ``/motor/status`` is a protobuf message per
record (:mod:`rig.log.record_proto`) and the DAQ blocks share the records' chunks, so the
analysis of a sine test reads one chunk stream and no JSON. Format version 2:
``/daq/accel`` blocks are protobuf messages with packed float64
arrays (:mod:`rig.log.daq_proto`) in chunks of their own; every other channel has a named
jsonschema schema (:data:`rig.log.topics.TOPIC_SCHEMAS`) and message encoding ``json``, the
per-tick bulk topics (``/can/frames``, ``/loop/timing``, ``/controller/state``, ``/sim/truth``)
in chunks of their own too. Version 1 (``rig_log_version="1"``) writes ``/daq/accel`` as JSON
and one chunk stream, as before. Chunks are zstd-compressed when :mod:`zstandard` is importable
(else uncompressed) and closed at least every ``flush_period_s`` of log time, so a killed
process loses at most about that much of the log.
"""

from __future__ import annotations

import collections
import json
import math
import os
import struct
import threading
import time
import warnings
from typing import Any, Mapping, Sequence

from rig.errors import RunLogError
from rig.log import daq_proto, record_proto
from rig.log.mcap_writer import McapWriter
from rig.log.records import ZSTD_AVAILABLE
from rig.log.writer_process import CLOSE, RECORDS, RECORDS_MARKED, WriterProcess, pack
from rig.log.topics import (
    ACCEL_SUFFIX,
    CAN_FRAMES,
    CONTROLLER_STATE,
    DAQ_ACCEL,
    DEFAULT_ACCEL_CHANNELS,
    LOOP_TIMING,
    MOTOR_COMMAND,
    MOTOR_STATUS,
    RUN_SUMMARY,
    SIM_TRUTH,
    STRUT_COMMAND,
    STRUT_DRIVE,
    STRUT_STATUS,
    TOPIC_SCHEMAS,
    accel_schema,
    generic_schema,
)

_HAVE_ZSTD = ZSTD_AVAILABLE  # chunks are zstd-compressed when zstandard is installed, else stored

RIG_LOG_VERSION = "3"
"""Version of the run-log format written by default (metadata ``run.rig_log_version``)."""

WRITERS = ("thread", "process")
"""Where :class:`RunRecorder` encodes, compresses and writes (``writer``): a thread of the
caller's process, or a child process (:mod:`rig.log.writer_process`)."""

FRAME_RECORDS = 64
"""The writer process's feeder packs at most this many records into one frame (a short hold
of the interpreter lock: about 40 us)."""

WRITABLE_VERSIONS = ("1", "2", "3")
"""Versions :class:`RunRecorder` can write (``rig_log_version``); the reader reads them all."""

#: Version 3's binary status channels: topic -> codec (:mod:`rig.log.record_proto`).
PROTO_TOPICS = {MOTOR_STATUS: record_proto.MOTOR_STATUS}

#: Chunk streams of version 2 (docs/run-log-format.md, section Chunks): the DAQ samples, the
#: per-tick bulk that the rig tests' analysis does not read (frames, timings, commands, the
#: strut's statuses, estimator and truth), and everything else (the motor's status, phases,
#: safety events, setpoints, the summary, any other topic), so a reader of one kind skips the
#: chunks of the others. At every flush the streams' chunks are written in this order (samples
#: first: a file cut after any complete chunk holds the DAQ channel's definition). Version 3
#: writes the DAQ samples in the records stream (the samples stream stays empty): the analysis
#: of a sine test then reads one stream.
STREAM_SAMPLES, STREAM_RECORDS, STREAM_TICKS = 0, 1, 2
TICK_STREAM_TOPICS = frozenset({CAN_FRAMES, LOOP_TIMING, CONTROLLER_STATE, SIM_TRUTH,
                                MOTOR_COMMAND, STRUT_COMMAND, STRUT_STATUS, STRUT_DRIVE})

PROFILE = "quarter-car-rig"
"""MCAP header profile of our run logs."""

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"

CONFIG_ATTACHMENT_NAME = "config.yaml"
CONFIG_MEDIA_TYPE = "application/yaml"

#: Topics whose records wait for room in a full queue even with ``on_full="drop"``: they
#: are written after the control loop has ended, so waiting cannot make a tick late.
BLOCKING_TOPICS = frozenset({RUN_SUMMARY})


def _to_json_default(value: Any) -> Any:
    # numpy arrays and scalars (and anything with tolist/item) become plain JSON values
    tolist = getattr(value, "tolist", None)
    if tolist is not None:
        return tolist()
    raise TypeError(f"value of type {type(value).__name__} is not JSON serialisable")


def _finite_or_none(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite_or_none(v) for v in value]
    tolist = getattr(value, "tolist", None)
    if tolist is not None:
        return _finite_or_none(tolist())
    return value


_ENCODER = json.JSONEncoder(separators=(",", ":"), allow_nan=False, default=_to_json_default)

try:  # optional: encodes several times faster than the stdlib, same JSON values
    import orjson

    _ORJSON_OPTIONS = orjson.OPT_SERIALIZE_NUMPY
except ImportError:  # pragma: no cover
    orjson = None


def encode_record(record: Mapping[str, Any]) -> bytes:
    """Encode a record as compact, standard JSON (UTF-8).

    Parameters
    ----------
    record : mapping
        A plain record (str, int, float, bool, None, lists, dicts; numpy values allowed).

    Returns
    -------
    bytes
        The JSON text. Non-finite floats (NaN, inf), which standard JSON cannot hold, are
        written as ``null``.
    """
    if orjson is not None:
        try:
            return orjson.dumps(record, option=_ORJSON_OPTIONS)  # writes NaN and inf as null
        except TypeError:  # e.g. a non-str key or an int beyond 64 bits: the stdlib copes
            pass
    try:
        text = _ENCODER.encode(record)
    except ValueError:  # a NaN or inf somewhere: rare, so the walk costs nothing normally
        text = _ENCODER.encode(_finite_or_none(record))
    return text.encode("utf-8")


def _plain(value: Any) -> Any:
    """`value` as plain Python values, which :mod:`marshal` writes faithfully and the writer's
    encoders see as they see `value`: numpy values and arrays by ``tolist``, subclasses of dict,
    list, float, int and str (an ``OrderedDict``, an ``IntEnum``, a str enum) as those, any other
    object orjson writes (a datetime, an Enum, a dataclass, a UUID) as the JSON value orjson
    writes for it (marshal would write a numpy value as its raw bytes and refuses the others)."""
    if isinstance(value, dict):
        return {_plain(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        items = [_plain(v) for v in value]
        return tuple(items) if isinstance(value, tuple) else items
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, float):
        return float.__float__(value)
    if isinstance(value, int):
        return int.__int__(value)
    if isinstance(value, str):
        return str.__str__(value)  # a str enum's text is its value, as orjson writes it (not str(): "Mode.A")
    tolist = getattr(value, "tolist", None)
    if tolist is not None:
        return _plain(tolist())
    if orjson is not None:
        try:
            return orjson.loads(orjson.dumps(value, option=_ORJSON_OPTIONS))
        except TypeError:
            pass  # not JSON either: the child counts it as the thread would (an encode error)
    return value


def _metadata_str(key: str, value: Any) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return ""
    if isinstance(value, (int, float)):
        return repr(value)
    raise TypeError(f"run metadata {key!r}: expected str, int, float, bool or None, got {type(value).__name__}")


class RunRecorder:
    """Writes one run's log: an MCAP file, off the control loop's thread.

    Parameters
    ----------
    path : str or os.PathLike
        The MCAP file to create (overwritten if it exists).
    start_time_ns : int
        Start of the run, ns since the Unix epoch. A record's log time is
        ``start_time_ns + round(time_s * 1e9)``.
    metadata : dict of str to str
        The ``run`` metadata record (test, case, seed, software_version, ...). Values that are
        int, float, bool or None are converted to str (``repr``, ``"true"``/``"false"``,
        ``""``). ``rig_log_version`` and ``start_time_ns`` are added.
    config_yaml : str
        The resolved config as YAML text; stored as metadata ``config`` (key ``yaml``) and as the
        attachment ``config.yaml``.
    flush_period_s : float
        The open chunk is closed (and written to the OS) at least every this much log time, s.
    queue_size : int
        Capacity of the queue between :meth:`write` and the writer thread, records.
    on_full : {"drop", "block"}
        What :meth:`write` does when the queue is full: ``"drop"`` counts the record in
        :attr:`dropped_count` and returns at once (wall-clock runs); ``"block"`` waits for room
        (virtual-clock runs, where losing data is worse than waiting).
    fsync : bool
        Also ``os.fsync`` the file at every flush (survives a power cut, costs disk latency on the
        writer thread only).
    exclusive : bool
        Refuse (``RunLogError``) a path that exists (the runs: a log never overwrites a file).
    accel_channels : sequence of str, optional
        Accelerometer channel names (keys of ``/daq/accel`` records). Default: the record keys
        ending in ``_accel_g`` of the first ``/daq/accel`` record.
    chunk_size : int
        Chunks are also closed when they exceed this many bytes (uncompressed).
    rig_log_version : {"3", "2", "1"}
        The format to write (see the module's notes); a ``rig_log_version`` in `metadata`
        takes precedence.
    writer : {"thread", "process"}
        Where the records are encoded, compressed and written: a thread of this process (the
        default), or a child process fed through a pipe (:mod:`rig.log.writer_process`: the
        encoding and compression then never hold this process's interpreter lock; the same
        file, byte for byte). With ``"process"``, :attr:`written_count`,
        :attr:`encode_errors` and :attr:`child_cpu_s` are known once :meth:`close` returned.

    Notes
    -----
    The recorder takes ownership of every record passed to :meth:`write`: it is encoded later, on
    the writer thread, so the caller must not modify it (or lists inside it) afterwards.
    Chunk boundaries depend only on log time and size, never on the wall clock, so the same
    records give the same file.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        start_time_ns: int,
        metadata: Mapping[str, Any],
        config_yaml: str,
        flush_period_s: float = 0.05,
        *,
        queue_size: int = 100_000,
        on_full: str = "drop",
        fsync: bool = False,
        accel_channels: Sequence[str] | None = None,
        chunk_size: int = 4 * 1024 * 1024,
        exclusive: bool = False,
        rig_log_version: str = RIG_LOG_VERSION,
        writer: str = "thread",
    ):
        if writer not in WRITERS:
            raise ValueError(f"writer must be {' or '.join(map(repr, WRITERS))}, got {writer!r}")
        if on_full not in ("drop", "block"):
            raise ValueError(f"on_full must be 'drop' or 'block', got {on_full!r}")
        if not flush_period_s > 0:
            raise ValueError(f"flush_period_s must be > 0, got {flush_period_s!r}")
        if queue_size < 1:
            raise ValueError(f"queue_size must be >= 1, got {queue_size!r}")
        self.path = os.fspath(path)
        self.start_time_ns = int(start_time_ns)
        self.flush_period_s = float(flush_period_s)
        self.queue_size = int(queue_size)
        self.on_full = on_full
        self.fsync = fsync
        self.accel_channels = tuple(accel_channels) if accel_channels is not None else None

        run_meta = {str(k): _metadata_str(str(k), v) for k, v in metadata.items()}
        version = run_meta.setdefault("rig_log_version", rig_log_version)
        if version not in WRITABLE_VERSIONS:
            raise ValueError(f"this recorder writes rig_log_version {' or '.join(map(repr, WRITABLE_VERSIONS))}, "
                             f"metadata says {version!r}")
        self.rig_log_version = version
        run_meta["start_time_ns"] = str(self.start_time_ns)
        self.metadata = run_meta

        try:
            self._file = open(self.path, "xb" if exclusive else "wb")
        except FileExistsError:
            raise RunLogError(f"{self.path}: exists; a run never overwrites a file") from None
        except OSError as e:
            raise RunLogError(f"{self.path}: cannot create the run log: {e.strerror or e}") from e
        self.writer = writer
        self._queue: collections.deque = collections.deque()
        self._dropped_by_caller = 0  # counted by the loop thread only
        self._dropped_by_writer = 0  # counted by the writer (or feeder) thread only (no shared counter, no lock)
        self.written_count = 0
        """Records written to the file (by the writer thread; ``writer="process"``: known after close)."""
        self.max_queue_depth = 0
        """Largest queue depth the writer thread saw, records."""
        self.encode_errors = 0
        """Records dropped because they could not be encoded as JSON or had no valid log time (counted in dropped_count too)."""
        self.first_encode_error: str | None = None
        """Topic, time and message of the first record that could not be encoded."""
        self.child_cpu_s: float | None = None
        """``writer="process"``: the child's CPU time, s (its start included), once closed."""
        self.child_start_cpu_s: float | None = None
        """``writer="process"``: the child's CPU time until it was ready (interpreter start, imports, header), s."""
        self._error: BaseException | None = None
        self._closing = False
        self._closed = False
        self._room = self.queue_size  # write's hot-path bound: 0 once closing or failed (then the full checks run)
        self._wake = threading.Event()
        self._process: WriterProcess | None = None
        # what the writer process's feeder sends as values, not as JSON text (packable)
        self._raw_topics = frozenset({DAQ_ACCEL, RUN_SUMMARY, *(PROTO_TOPICS if version == "3" else ())})
        self._sent_count = 0  # the writer process's feeder: records in the frames the child took
        if writer == "thread":
            self._set_up_file(config_yaml, chunk_size)
        else:
            # the feeder encodes a binary status record marshal refuses (_converted)
            self._proto_encoders = ({topic: codec.encoder(encode_record) for topic, codec in PROTO_TOPICS.items()}
                                    if version == "3" else {})
            self._start_process(config_yaml, chunk_size)
        self._thread = threading.Thread(target=self._run, name=f"RunRecorder({os.path.basename(self.path)})", daemon=True)
        self._thread.start()

    def _set_up_file(self, config_yaml: str, chunk_size: int) -> None:
        """Write the file's header, metadata and attachment; set up the encoding (the writer's state)."""
        version, run_meta = self.rig_log_version, self.metadata
        try:
            self._writer = McapWriter(self._file, PROFILE, f"rig.log.recorder (rig_log_version {version})",
                                      chunk_size=chunk_size, compress=_HAVE_ZSTD)
            for _ in (STREAM_SAMPLES, STREAM_RECORDS, STREAM_TICKS) if version != "1" else (0,):
                self._writer.add_stream()
            self._writer.add_metadata("run", run_meta)
            self._writer.add_metadata("config", {"yaml": config_yaml})
            self._writer.add_attachment(self.start_time_ns, self.start_time_ns, CONFIG_ATTACHMENT_NAME,
                                        CONFIG_MEDIA_TYPE, config_yaml.encode("utf-8"))
            self._file.flush()
        except OSError as e:
            try:
                self._file.close()
            except OSError:
                pass  # the first error is the one to report
            raise RunLogError(f"{self.path}: cannot write the run log: {e.strerror or e}") from e

        self._channels: dict[str, int] = {}
        self._daq_encode = None  # version 2: the protobuf encoder of /daq/accel, made with its channel
        self._proto_encoders = ({topic: codec.encoder(encode_record) for topic, codec in PROTO_TOPICS.items()}
                                if version == "3" else {})  # version 3: the binary status channels
        self._fast: dict[str, tuple] = {}  # topic -> (channel id, encoder) once its channel exists
        self._add_message = self._writer.add_message
        self._flush_after_s = self.flush_period_s - 1e-9  # not 101 ms by float rounding
        self._last_flush_time_s: float | None = None

    @classmethod
    def for_writer_process(cls, file, start_time_ns: int, metadata: Mapping[str, str], config_yaml: str,
                           flush_period_s: float, fsync: bool, accel_channels: Sequence[str] | None,
                           chunk_size: int) -> "RunRecorder":
        """The writing half of a recorder, for the writer process (:mod:`rig.log.writer_child`):
        no queue, no thread; :meth:`write_records` encodes and writes, :meth:`finish_file` ends.

        Parameters
        ----------
        file : binary file
            The run log, open for writing and empty.
        start_time_ns, metadata, config_yaml, flush_period_s, fsync, accel_channels, chunk_size
            As the parent recorder's (``metadata`` already converted, with its version and start).

        Raises
        ------
        RunLogError
            The header cannot be written.
        """
        rec = cls.__new__(cls)
        rec.path, rec.start_time_ns, rec.flush_period_s = getattr(file, "name", "run log"), int(start_time_ns), float(flush_period_s)
        rec.fsync, rec.writer, rec._file = fsync, "thread", file
        rec.accel_channels = tuple(accel_channels) if accel_channels is not None else None
        rec.metadata = dict(metadata)
        rec.rig_log_version = rec.metadata["rig_log_version"]
        rec._dropped_by_caller = rec._dropped_by_writer = rec.written_count = rec.max_queue_depth = rec.encode_errors = 0
        rec.first_encode_error, rec._error, rec._closed = None, None, True  # never the caller's to close
        rec._set_up_file(config_yaml, chunk_size)
        return rec

    def write_records(self, items: list, dropped_by_caller: int, max_queue_depth: int, marked: bool = False) -> None:
        """The writer process: encode and write `items` ``(topic, time_s, record)`` in order, as
        the writer thread does; the parent's counters go into the summary's ``recorder`` stats.

        Parameters
        ----------
        items : list
            The frame's records (:meth:`packable`).
        dropped_by_caller : int
            Records the parent's :meth:`write` dropped so far.
        max_queue_depth : int
            The parent's largest queue depth so far, records.
        marked : bool
            Some records are the feeder's error messages (str): counted as encode errors, in order.

        Raises
        ------
        OSError
            The file cannot be written (disk full, ...).
        """
        self._dropped_by_caller, self.max_queue_depth = dropped_by_caller, max_queue_depth
        if not marked:
            self._write_batch(len(items), iter(items).__next__)
            return
        start = 0
        for i, (topic, time_s, record) in enumerate(items):
            if type(record) is str:
                self._write_batch(i - start, iter(items[start:i]).__next__)
                self._encode_failed(topic, time_s, record)
                start = i + 1
        self._write_batch(len(items) - start, iter(items[start:]).__next__)

    def flush_mark(self):
        """The writer process: the log time of the last chunk flush, s (None before the first
        record); it changes when chunks were closed into the file."""
        return self._last_flush_time_s

    def discard(self, n_records: int) -> None:
        """The writer process, after an error: count `n_records` received records as dropped."""
        self._dropped_by_writer += n_records

    def finish_file(self) -> None:
        """Write the ``recorder`` metadata, the summary section and the footer; close the file.

        Raises
        ------
        OSError
            The file cannot be written.
        """
        try:
            self._writer.add_metadata("recorder", {k: str(v) for k, v in self.stats().items()})
            self._writer.finish()
            self._file.flush()
            if self.fsync:
                os.fsync(self._file.fileno())
        finally:
            self._file.close()

    def flush_file(self) -> None:
        """Close the open chunks into the file (the log stays unfinished, for ``rig recover``) and close it."""
        try:
            self._flush()
        finally:
            self._file.close()

    def _start_process(self, config_yaml: str, chunk_size: int) -> None:
        init = {"start_time_ns": self.start_time_ns, "metadata": self.metadata, "config_yaml": config_yaml,
                "flush_period_s": self.flush_period_s, "fsync": self.fsync, "accel_channels": self.accel_channels,
                "chunk_size": chunk_size}
        try:
            self._process = WriterProcess(self._file.fileno(), init, self._child_failed)
        except OSError as e:
            self._file.close()
            raise RunLogError(f"{self.path}: cannot start the writer process: {e.strerror or e}") from e
        self._file.close()  # the child writes through its own descriptor
        if self._process.start_error is not None:
            raise RunLogError(f"{self.path}: cannot write the run log: {self._process.start_error}")

    def _child_failed(self, message: str) -> None:
        if self.error is None:
            self.error = OSError(message)

    # -- the loop's side ------------------------------------------------------------------
    def write(self, topic: str, time_s: float, record: dict) -> bool:
        """Queue one record for the log; returns at once (see ``on_full``).

        Parameters
        ----------
        topic : str
            The topic, e.g. ``/daq/accel`` (see :data:`rig.log.topics.TOPIC_SCHEMAS`; other
            topics get a generic schema).
        time_s : float
            Time of the record, s since the start of the run (the virtual or wall clock of the
            run). It becomes the message's log time and the record's ``time_s`` field.
        record : dict
            The record: plain str/int/float/bool/list/dict values. Owned by the recorder from
            now on: do not modify it afterwards.

        Returns
        -------
        bool
            True if the record was queued, False if it was dropped (queue full, recorder closed
            or its writer thread failed).
        """
        queue = self._queue
        if len(queue) < self._room:  # the hot path: one length test and one append
            queue.append((topic, time_s, record))
            return True
        if self._closing or self.error is not None:
            self._dropped_by_caller += 1
            return False
        if len(queue) >= self.queue_size:
            if self.on_full == "drop" and topic not in BLOCKING_TOPICS:
                self._dropped_by_caller += 1
                return False
            while len(queue) >= self.queue_size and self.error is None and self._thread.is_alive():
                self._wake.set()
                time.sleep(0.0005)
            if self.error is not None or not self._thread.is_alive():
                self._dropped_by_caller += 1
                return False
        queue.append((topic, time_s, record))
        return True

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the writer thread, if any (once set, writes are refused)."""
        return self._error

    @error.setter
    def error(self, value: BaseException | None) -> None:
        self._error = value
        if value is not None:
            self._room = 0  # write's hot path is closed: its full checks see the error

    @property
    def writer_pid(self) -> int | None:
        """The writer process's id (``writer="process"``), else None."""
        return self._process.pid if self._process is not None else None

    @property
    def queue_depth(self) -> int:
        """Records waiting for the writer thread."""
        return len(self._queue)

    def stats(self) -> dict[str, int]:
        """Counters: ``written_records``, ``dropped_records``, ``max_queue_depth``, ``encode_errors``."""
        return {
            "written_records": self.written_count,
            "dropped_records": self.dropped_count,
            "max_queue_depth": self.max_queue_depth,
            "encode_errors": self.encode_errors,
        }

    # -- the writer thread ------------------------------------------------------------------
    def _run(self) -> None:
        """The writer thread (the writer process's feeder: :meth:`_send`): drain the queue as it
        fills; once closing and empty, end (the feeder first sends the CLOSE frame)."""
        queue, drain = self._queue, (self._write_batch if self._process is None else self._send)
        try:
            while True:
                if queue:
                    depth = len(queue)
                    if depth > self.max_queue_depth:
                        self.max_queue_depth = depth
                    drain(depth)  # what is queued now, in one tight loop
                elif self._closing:
                    if self._process is not None:
                        self._process.send(pack(CLOSE, None, self._dropped_by_caller, self.max_queue_depth))
                    break
                else:
                    # poll: an Event per write would cost the loop thread a lock round trip
                    self._wake.wait(0.002)
                    self._wake.clear()
        except BaseException as e:  # noqa: BLE001 - reported by close()
            if self.error is None:  # (the writer process: its own report may have come first)
                self.error = e if self._process is None else OSError(f"the writer process has gone ({e})")
            while queue:  # what the loop appends meanwhile is counted too, once
                queue.popleft()
                self._dropped_by_writer += 1

    def _send(self, depth: int) -> None:
        """The writer process's feeder: the next `depth` queued records to the child, in frames
        of at most :data:`FRAME_RECORDS` records. A frame the child did not take (it has gone)
        is counted as dropped."""
        popleft, send = self._queue.popleft, self._process.send
        while depth > 0:
            n = min(depth, FRAME_RECORDS)
            depth -= n
            frame = self._frame([popleft() for _ in range(n)])
            try:
                send(frame)
            except BaseException:
                self._dropped_by_writer += n  # the frame in hand: neither written nor queued
                raise
            self._sent_count += n

    def _frame(self, items: list) -> bytes:
        packed, marked = self.packable(items)
        try:
            return pack(RECORDS_MARKED if marked else RECORDS, packed, self._dropped_by_caller, self.max_queue_depth)
        except ValueError:  # a value marshal cannot write (an enum, a dict subclass, an object, a function)
            pass
        sendable = []
        for item in packed:  # one record that cannot be packed must not lose its neighbours
            try:
                pack(RECORDS, [item])
            except ValueError:
                item = self._converted(*item)
            sendable.append(item)
        return pack(RECORDS_MARKED, sendable, self._dropped_by_caller, self.max_queue_depth)

    def _converted(self, topic: str, time_s: float, record: Any) -> tuple:
        """The feeder: a record marshal refuses as the writer's encoders would see it: a binary
        status channel's record encoded here (its encoder tells a str subclass from a str),
        any other record as plain values (:func:`_plain`); a record that is still not plain
        becomes the child's mark of an encode error (its message, a str)."""
        if topic in self._proto_encoders and isinstance(record, Mapping):
            full = record if record.get("time_s") == time_s else {"time_s": time_s, **record, "time_s": time_s}
            try:
                return topic, time_s, self._proto_encoders[topic](full)
            except (TypeError, ValueError, OverflowError, KeyError, struct.error) as e:
                return topic, time_s, str(e)
        record = _plain(record)
        try:
            pack(RECORDS, [(topic, time_s, record)])
        except ValueError as e:
            try:
                encode_record(record)
            except (TypeError, ValueError, OverflowError) as why:  # the thread's message
                e = why
            return topic, time_s, str(e)
        return topic, time_s, record

    def packable(self, items: list) -> tuple[list, bool]:
        """The writer process's feeder: `items` ``(topic, time_s, record)`` as the frame carries
        them: a JSON channel's record that carries its time as its JSON text (what the writer
        would encode), any other record as plain values (numpy values and subclasses of
        builtins converted, so that :mod:`marshal` writes them faithfully). A JSON record that
        cannot be encoded becomes its error message (a str), which the child counts as the
        thread would (``encode_errors``, ``first_encode_error``, ``dropped_records``).

        Returns
        -------
        items : list
            The frame's items.
        marked : bool
            True when some item is an error message.
        """
        raw, dumps, out, marked = self._raw_topics, orjson.dumps, [], False
        for item in items:
            topic, time_s, record = item
            if type(time_s) is not float or type(topic) is not str:  # e.g. a numpy time
                topic, time_s = _plain(topic), _plain(time_s)
                item = (topic, time_s, record)
            try:
                data = dumps(record)  # without the numpy option: also the check of the values' types
            except TypeError:
                if topic in raw or not isinstance(record, dict) or record.get("time_s") != time_s:
                    out.append((topic, time_s, _plain(record)))
                    continue
                try:
                    data = encode_record(record)
                except (TypeError, ValueError, OverflowError) as e:
                    out.append((topic, time_s, str(e)))
                    marked = True
                    continue
                out.append((topic, time_s, data))
                continue
            if topic in raw or type(record) is not dict or record.get("time_s") != time_s:
                out.append(item)
            else:
                out.append((topic, time_s, data))
        return out, marked

    def _encode_failed(self, topic: str, time_s: Any, error: BaseException) -> None:
        self._dropped_by_writer += 1
        self.encode_errors += 1
        if self.first_encode_error is None:
            self.first_encode_error = f"{topic} at {time_s} s: {error}"

    def _channel_id(self, topic: str, record: Mapping[str, Any]) -> int:
        channel_id = self._channels.get(topic)
        if channel_id is not None:
            return channel_id
        channel_metadata: dict[str, str] = {}
        v2 = self.rig_log_version != "1"
        stream = STREAM_RECORDS if v2 else 0
        if topic == DAQ_ACCEL:
            names = self.accel_channels or tuple(k for k in record if k.endswith(ACCEL_SUFFIX))
            if not names:
                names = DEFAULT_ACCEL_CHANNELS
            self.accel_channels = tuple(names)
            channel_metadata["accel_channels"] = ",".join(names)
        v3 = self.rig_log_version == "3"
        if topic == DAQ_ACCEL and v2:
            # version 3: the samples share the records' chunks (half the chunks for the analysis)
            schema_id = self._writer.register_schema(daq_proto.SCHEMA_NAME, daq_proto.SCHEMA_ENCODING,
                                                     daq_proto.schema_data(self.accel_channels))
            channel_id = self._writer.register_channel(topic, daq_proto.MESSAGE_ENCODING, schema_id,
                                                       channel_metadata, stream=STREAM_RECORDS if v3 else STREAM_SAMPLES)
            self._channels[topic] = channel_id
            return channel_id
        if v3 and topic in PROTO_TOPICS:
            codec = PROTO_TOPICS[topic]
            schema_id = self._writer.register_schema(codec.schema_name, record_proto.SCHEMA_ENCODING, codec.schema_data())
            channel_id = self._writer.register_channel(topic, record_proto.MESSAGE_ENCODING, schema_id,
                                                       channel_metadata, stream=STREAM_RECORDS)
            self._channels[topic] = channel_id
            return channel_id
        if topic == DAQ_ACCEL:
            name, schema = TOPIC_SCHEMAS[DAQ_ACCEL][0], accel_schema(self.accel_channels)
        elif topic in TOPIC_SCHEMAS:
            name, schema = TOPIC_SCHEMAS[topic]
        else:
            name, schema = generic_schema(topic)
        if v2 and topic in TICK_STREAM_TOPICS:
            stream = STREAM_TICKS
        schema_id = self._writer.register_schema(name, SCHEMA_ENCODING, json.dumps(schema, indent=1).encode("utf-8"))
        channel_id = self._writer.register_channel(topic, MESSAGE_ENCODING, schema_id, channel_metadata, stream=stream)
        self._channels[topic] = channel_id
        return channel_id

    def _write_batch(self, n: int, popleft=None) -> None:
        """Write the next `n` queued records: the hot path (known channels, records that carry
        their time) is encoded here and handed to the MCAP writer in runs
        (:meth:`McapWriter.add_batch`); anything else goes through :meth:`_write_one`, in order.
        Chunks are closed at the same records as one by one (log time only). `popleft` gives
        the next record (default: the queue's; the writer process: the received frame's)."""
        popleft = popleft or self._queue.popleft
        fast, start_ns = self._fast, self.start_time_ns
        add_batch, after = self._writer.add_batch, self._flush_after_s
        last = self._last_flush_time_s
        cids: list[int] = []
        times: list[int] = []
        payloads: list[bytes] = []
        written = 0
        for _ in range(n):
            topic, time_s, record = popleft()
            lane = fast.get(topic)
            if lane is not None and (type(record) is bytes or record.get("time_s") == time_s):
                try:  # (bytes: the writer process, a JSON channel's record encoded by the feeder)
                    data = record if type(record) is bytes else lane[1](record)
                    log_time_ns = start_ns + round(time_s * 1e9)
                except (TypeError, ValueError, OverflowError, KeyError, struct.error):
                    data = None  # the slow path below says what failed
                if data is not None and 0 <= log_time_ns < 18446744073709551616:
                    cids.append(lane[0])
                    times.append(log_time_ns)
                    payloads.append(data)
                    written += 1
                    if last is None:
                        last = time_s
                    elif time_s - last >= after:
                        add_batch(cids, times, payloads)
                        cids, times, payloads = [], [], []
                        self._flush()
                        last = time_s
                    continue
            if cids:  # keep the order: what is pending goes first
                add_batch(cids, times, payloads)
                cids, times, payloads = [], [], []
            self.written_count += written
            written = 0
            self._last_flush_time_s = last
            self._write_one(topic, time_s, record)
            last = self._last_flush_time_s
        if cids:
            add_batch(cids, times, payloads)
        self.written_count += written
        self._last_flush_time_s = last

    def _write_one(self, topic: str, time_s: float, record: Mapping[str, Any]) -> None:
        if type(record) is bytes:  # the writer process: a JSON channel's record, encoded by the feeder
            try:
                log_time_ns = self.start_time_ns + int(round(time_s * 1e9))
                if not 0 <= log_time_ns < 2**64:
                    raise ValueError(f"time_s {time_s} is outside the log's time range")
            except (TypeError, ValueError, OverflowError) as e:
                self._encode_failed(topic, time_s, e)
                return
            channel_id = self._channel_id(topic, {})
            self._fast[topic] = (channel_id, self._proto_encoders.get(topic, encode_record))
            self._append(channel_id, log_time_ns, record, time_s)
            return
        fast = self._fast.get(topic)
        if fast is not None and record.get("time_s") == time_s:
            # the hot path: a known channel and a record that carries its time (the engine's)
            try:
                log_time_ns = self.start_time_ns + round(time_s * 1e9)
                data = fast[1](record)
            except (TypeError, ValueError, OverflowError, KeyError, struct.error):
                pass  # the slow path below says what failed
            else:
                if 0 <= log_time_ns < 18446744073709551616:
                    self._append(fast[0], log_time_ns, data, time_s)
                    return
        if topic == RUN_SUMMARY or record.get("time_s") != time_s:
            full = {"time_s": time_s}
            full.update(record)
            full["time_s"] = time_s
            if topic == RUN_SUMMARY:
                full["recorder"] = self.stats()
        else:  # records that carry their time are encoded as they are
            full = record
        try:
            log_time_ns = self.start_time_ns + int(round(time_s * 1e9))
            if not 0 <= log_time_ns < 2**64:  # MCAP log times: unsigned 64-bit nanoseconds
                raise ValueError(f"time_s {time_s} is outside the log's time range")
            encode = encode_record
            if topic == DAQ_ACCEL and self.rig_log_version != "1":
                if self._daq_encode is None:
                    self._channel_id(topic, full)
                    self._daq_encode = daq_proto.encoder(self.accel_channels)
                encode = self._daq_encode
            elif topic in self._proto_encoders:
                encode = self._proto_encoders[topic]
            data = encode(full)
        except (TypeError, ValueError, OverflowError, KeyError, struct.error) as e:  # one bad record must not end the log
            self._dropped_by_writer += 1
            self.encode_errors += 1
            if self.first_encode_error is None:
                self.first_encode_error = f"{topic} at {time_s} s: {e}"
            return
        channel_id = self._channel_id(topic, full)
        if topic != RUN_SUMMARY:
            self._fast[topic] = (channel_id, encode)
        self._append(channel_id, log_time_ns, data, time_s)

    def _append(self, channel_id: int, log_time_ns: int, data: bytes, time_s: float) -> None:
        """Write one encoded message; close the open chunks every flush period of log time."""
        self._add_message(channel_id, log_time_ns, data)
        self.written_count += 1
        last = self._last_flush_time_s
        if last is None:
            self._last_flush_time_s = time_s
        elif time_s - last >= self._flush_after_s:
            self._flush()
            self._last_flush_time_s = time_s

    def _flush(self) -> None:
        self._writer.flush()
        if self.fsync:
            os.fsync(self._file.fileno())

    # -- ending -----------------------------------------------------------------------------
    def close(self) -> None:
        """Write every queued record, finish the file (summary and index) and close it.

        Idempotent. Records passed to :meth:`write` after ``close`` are dropped and counted.

        Raises
        ------
        RunLogError
            If the writer thread failed (e.g. the disk is full); the file is then unfinished.
        """
        if self._closed:
            return
        self._closing = True
        self._room = 0
        self._wake.set()
        if self._process is None:
            self._thread.join()
        self._closed = True
        if self._process is not None:
            self._end_process()
        else:
            try:
                if self.error is None:
                    self._writer.add_metadata("recorder", {k: str(v) for k, v in self.stats().items()})
                    self._writer.finish()
                    self._file.flush()
                    if self.fsync:
                        os.fsync(self._file.fileno())
            except OSError as e:
                self.error = e
            finally:
                try:
                    self._file.close()
                except OSError as e:  # a full disk may refuse the last bytes here
                    self.error = self.error or e
        if self.encode_errors:
            warnings.warn(f"{self.path}: {self.encode_errors} record(s) could not be encoded and were dropped; "
                          f"first: {self.first_encode_error}", RuntimeWarning, stacklevel=2)
        if self.error is not None:
            raise RunLogError(f"{self.path}: writing the run log failed: {self.error}") from self.error

    def _end_process(self) -> None:
        """Wait for the child to finish the file (killing it if its pipe stays full); take its
        counters: its final report, or, if it died, its last progress report (every record the
        child took but did not report written is counted as dropped)."""
        self._thread.join(self._process.end_timeout_s)
        if self._thread.is_alive():  # the child stopped reading: its pipe is full
            self._child_failed(f"the writer process did not take the log within {self._process.end_timeout_s:g} s")
            self._process.kill()  # the feeder's write then fails (EPIPE) and it ends
            self._thread.join(self._process.end_timeout_s)
        result = self._process.close()
        if result is None:
            self._child_failed("the writer process ended without finishing the log")
            progress = self._process.progress
            self.written_count = int(progress["written_records"])
            self.encode_errors = int(progress["encode_errors"])
            self.first_encode_error = progress["first_encode_error"]
            self._dropped_by_writer += self._sent_count - self.written_count
            return
        self.written_count = int(result["written_records"])
        self._dropped_by_writer += int(result["dropped_by_writer"])
        self.encode_errors = int(result["encode_errors"])  # the feeder's too (its marks)
        self.first_encode_error = result["first_encode_error"]
        self.child_cpu_s = float(result["cpu_s"])
        self.child_start_cpu_s = float(result["start_cpu_s"])
        if result["error"] is not None:
            self._child_failed(result["error"])

    @property
    def dropped_count(self) -> int:
        """Records dropped: the queue was full, the recorder closed or failed, or a record could
        not be encoded (or had a time before the Unix epoch)."""
        return self._dropped_by_caller + self._dropped_by_writer

    @property
    def closed(self) -> bool:
        """True once :meth:`close` has run."""
        return self._closed

    def __enter__(self) -> "RunRecorder":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc is None:
            self.close()
            return
        try:
            self.close()
        except RunLogError as err:  # the run's own error stays the one the caller sees
            exc.add_note(str(err))

    def __del__(self):
        if not getattr(self, "_closed", True):
            warnings.warn(f"RunRecorder({self.path!r}) was not closed; the log is unfinished", ResourceWarning, stacklevel=2)
