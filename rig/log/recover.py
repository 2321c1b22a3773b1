"""Recovering a run log whose writer died (SIGKILL, power loss, crash): ``rig recover``.

A killed :class:`rig.log.recorder.RunRecorder` leaves an MCAP file that ends after its last
completed chunk (or in the middle of the chunk it was writing) and lacks the summary section
and footer, so :class:`rig.log.reader.RunLog` refuses it. :func:`recover_log` walks the file's
records from the start, checks each one (bounds, lengths, the CRC-32 of every chunk and
attachment) and stops at the first record that is incomplete or corrupt. Every record before
it is re-written with ``mcap``'s :class:`~mcap.writer.Writer` into a finished, indexed file:
the header, schemas, channels (same ids, topics, encodings and metadata), metadata records,
attachments, and every message of every complete chunk (same log and publish times and
sequence numbers, same order, same chunk boundaries, zstd-compressed). A metadata record
``recovery`` says what was recovered and what was discarded (format: docs/run-log-format.md,
section Recovery).

A finished file whose every record checks out is copied byte for byte; its report says
nothing was lost. The output is written to a temporary file next to it and renamed onto it
(``os.replace``) only when complete; it must be a new path, or an existing regular file with
``--force`` (a device node, a FIFO or a socket is refused).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import struct
import zlib
from dataclasses import dataclass
from typing import Any, Callable

from mcap.writer import CompressionType, Writer

from rig.errors import RunLogError
from rig.files import atomic_output, check_output_path
from rig.log.records import (
    FOOTER,
    MCAP_MAGIC,
    MESSAGE_HEAD,
    OP_ATTACHMENT,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_METADATA,
    OP_SCHEMA,
    RECORD_HEAD,
    SUMMARY_OPCODES,
    ZSTD_AVAILABLE,
    CompressionUnavailable,
    CorruptRecord,
    check_footer,
    chunk_data,
    iter_records,
    open_log_file,
    run_log_error,
)

RECOVERY_METADATA_NAME = "recovery"
"""Name of the metadata record :func:`recover_log` adds to a rebuilt file."""


class _Body:
    """A bounds-checked little-endian cursor over the body of one record."""

    __slots__ = ("data", "pos")

    def __init__(self, data: bytes):
        self.data = data
        self.pos = 0

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise CorruptRecord(f"a field of {n} bytes runs past the end of the record")
        out = self.data[self.pos : self.pos + n]
        self.pos += n
        return out

    def u16(self) -> int:
        return struct.unpack("<H", self.take(2))[0]

    def u32(self) -> int:
        return struct.unpack("<I", self.take(4))[0]

    def u64(self) -> int:
        return struct.unpack("<Q", self.take(8))[0]

    def string(self) -> str:
        try:
            return self.take(self.u32()).decode("utf-8")
        except UnicodeDecodeError as e:
            raise CorruptRecord(f"a string is not UTF-8 ({e})") from e

    def string_map(self) -> dict[str, str]:
        inner = _Body(self.take(self.u32()))
        out: dict[str, str] = {}
        while inner.pos < len(inner.data):
            key = inner.string()
            out[key] = inner.string()
        return out

    def rest(self) -> bytes:
        out = self.data[self.pos :]
        self.pos = len(self.data)
        return out


@dataclass(frozen=True)
class _Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class _Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: tuple


@dataclass(frozen=True)
class _Message:
    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


def _parse_schema(b: _Body) -> _Schema:
    sid = b.u16()
    name, encoding = b.string(), b.string()
    data = b.take(b.u32())
    if sid == 0:
        raise CorruptRecord("a schema record has the reserved id 0")
    return _Schema(sid, name, encoding, data)


def _parse_channel(b: _Body) -> _Channel:
    cid, sid = b.u16(), b.u16()
    topic, encoding = b.string(), b.string()
    return _Channel(cid, sid, topic, encoding, tuple(b.string_map().items()))


def _parse_message(b: _Body) -> _Message:
    cid, seq, log_time, publish_time = MESSAGE_HEAD.unpack(b.take(MESSAGE_HEAD.size))
    return _Message(cid, seq, log_time, publish_time, b.rest())


def _parse_chunk(b: _Body) -> tuple[int, int, list[tuple[int, Any]]]:
    """Start and end time of a chunk and its records ``(opcode, parsed)``, all checked."""
    start, end, size, crc = b.u64(), b.u64(), b.u64(), b.u32()
    compression = b.string()
    payload = b.take(b.u64())
    try:
        data = chunk_data(compression, payload, size, crc)
    except CompressionUnavailable as e:
        if e.package is None:
            raise CorruptRecord(f"unsupported compression {e.compression!r}") from e
        raise RunLogError(f"recovering {e.compression} chunks needs the {e.package} package") from e
    records: list[tuple[int, Any]] = []
    for opcode, body_at, body_end in iter_records(data, past_end="of its data runs past its end"):
        body = _Body(data[body_at:body_end])
        if opcode == OP_SCHEMA:
            records.append((opcode, _parse_schema(body)))
        elif opcode == OP_CHANNEL:
            records.append((opcode, _parse_channel(body)))
        elif opcode == OP_MESSAGE:
            records.append((opcode, _parse_message(body)))
        # other records inside a chunk are not defined by the spec: skipped
    return start, end, records


def _parse_attachment(b: _Body) -> dict[str, Any]:
    log_time, create_time = b.u64(), b.u64()
    name, media_type = b.string(), b.string()
    data = b.take(b.u64())
    covered = b.pos
    crc = b.u32()
    if crc and zlib.crc32(b.data[:covered]) != crc:
        raise CorruptRecord("CRC mismatch of the attachment")
    return {"log_time": log_time, "create_time": create_time, "name": name, "media_type": media_type, "data": data}


@dataclass(frozen=True)
class RecoveryReport:
    """What :func:`recover_log` recovered from a log and what it discarded.

    Attributes
    ----------
    source : str
        The broken (or intact) log.
    output : str
        The file written.
    source_bytes : int
        Size of the source file, bytes.
    bytes_read : int
        Bytes of the source used: up to the end of its last complete, valid record of the data
        section (the whole file when ``finished``).
    bytes_discarded : int
        Bytes of the data section after that record (an incomplete or corrupt record and
        everything after it). A summary section is rebuilt, not counted as lost.
    finished : bool
        The source was a finished file whose every record checks out: it was copied unchanged
        and nothing was lost.
    chunks : int
        Complete chunks recovered.
    messages : int
        Messages recovered.
    schemas, channels, metadata, attachments : int
        Records of each kind recovered (``metadata`` does not count the ``recovery`` record).
    start_time_ns : int
        Zero of ``*_time_s``: the ``run`` metadata's ``start_time_ns``, else the log time of
        the first message, ns.
    last_log_time_ns : int or None
        Latest log time of a recovered message, ns (None without messages).
    discarded : str
        What was discarded, one line (``"nothing"`` when nothing was).
    discarded_end_time_ns : int or None
        Latest message log time of an incomplete chunk whose header survived, ns: an upper
        bound of what was in the discarded bytes. None if there was no such chunk.
    """

    source: str
    output: str
    source_bytes: int
    bytes_read: int
    bytes_discarded: int
    finished: bool
    chunks: int
    messages: int
    schemas: int
    channels: int
    metadata: int
    attachments: int
    start_time_ns: int
    last_log_time_ns: int | None
    discarded: str
    discarded_end_time_ns: int | None = None

    @property
    def last_time_s(self) -> float | None:
        """Latest recovered log time, s since ``start_time_ns`` (None without messages)."""
        if self.last_log_time_ns is None:
            return None
        return (self.last_log_time_ns - self.start_time_ns) / 1e9

    @property
    def discarded_end_time_s(self) -> float | None:
        """:attr:`discarded_end_time_ns`, s since ``start_time_ns``."""
        if self.discarded_end_time_ns is None:
            return None
        return (self.discarded_end_time_ns - self.start_time_ns) / 1e9

    def line(self) -> str:
        """The one-line report of ``rig recover``."""
        up_to = f"{self.last_time_s:.3f} s" if self.last_time_s is not None else "the start (no message)"
        text = (f"{self.messages} messages in {self.chunks} chunks recovered up to t = {up_to}, "
                f"{self.bytes_discarded} bytes discarded")
        if self.finished:
            return text + " (the log was finished and intact: copied unchanged, nothing lost)"
        return f"{text} ({self.discarded})"

    def to_metadata(self) -> dict[str, str]:
        """The ``recovery`` metadata record (every value a str, as MCAP requires)."""
        def s(v: Any) -> str:
            return "" if v is None else repr(v) if isinstance(v, float) else str(v)

        return {
            "source": self.source,
            "source_bytes": s(self.source_bytes),
            "bytes_read": s(self.bytes_read),
            "bytes_discarded": s(self.bytes_discarded),
            "chunks_recovered": s(self.chunks),
            "messages_recovered": s(self.messages),
            "last_log_time_ns": s(self.last_log_time_ns),
            "last_time_s": s(self.last_time_s),
            "discarded": self.discarded,
            "discarded_end_time_ns": s(self.discarded_end_time_ns),
            "recovered_by": "rig.log.recover",
        }


class _Scan:
    """The result of walking a log's records; optionally re-writes them into `writer`."""

    def __init__(self, writer: Writer | None):
        self.writer = writer
        self.header: tuple[str, str] | None = None
        self.schemas: dict[int, _Schema] = {}
        self.channels: dict[int, _Channel] = {}
        self.schema_map: dict[int, int] = {}
        self.channel_map: dict[int, int] = {}
        self.run_metadata: dict[str, str] = {}
        self.n_metadata = self.n_attachments = self.n_chunks = self.n_messages = 0
        self.first_log_time: int | None = None
        self.last_log_time: int | None = None
        self.good_end = len(MCAP_MAGIC)  # end offset of the last accepted record
        self.data_end = False
        self.stop = ""  # why the walk stopped before the data end ("" if it reached it)
        self.incomplete_end_time: int | None = None

    # -- re-writing (no-ops when only checking) -----------------------------------------------
    def _schema(self, s: _Schema) -> None:
        known = self.schemas.get(s.id)
        if known is not None:
            if known != s:
                raise CorruptRecord(f"schema {s.id} is defined twice, differently")
            return
        self.schemas[s.id] = s
        if self.writer is not None:
            self.schema_map[s.id] = self.writer.register_schema(name=s.name, encoding=s.encoding, data=s.data)

    def _channel(self, c: _Channel) -> None:
        known = self.channels.get(c.id)
        if known is not None:
            if known != c:
                raise CorruptRecord(f"channel {c.id} is defined twice, differently")
            return
        if c.schema_id and c.schema_id not in self.schemas:
            raise CorruptRecord(f"channel {c.id} ({c.topic}) uses schema {c.schema_id}, defined nowhere before it")
        self.channels[c.id] = c
        if self.writer is not None:
            self.channel_map[c.id] = self.writer.register_channel(
                topic=c.topic, message_encoding=c.message_encoding,
                schema_id=self.schema_map.get(c.schema_id, 0), metadata=dict(c.metadata),
            )

    def _check_message(self, m: _Message, known_channels) -> None:
        if m.channel_id not in known_channels:
            raise CorruptRecord(f"a message of channel {m.channel_id}, defined nowhere before it")

    def _message(self, m: _Message) -> None:
        if self.writer is not None:
            self.writer.add_message(self.channel_map[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
        self.n_messages += 1
        if self.first_log_time is None:
            self.first_log_time = m.log_time
        if self.last_log_time is None or m.log_time > self.last_log_time:
            self.last_log_time = m.log_time

    def chunk(self, records: list[tuple[int, Any]]) -> None:
        # check the whole chunk before using any of it: a chunk is recovered whole or not at all
        schemas, channels = set(self.schemas), set(self.channels)
        for opcode, rec in records:
            if opcode == OP_SCHEMA:
                known = self.schemas.get(rec.id)
                if known is not None and known != rec:
                    raise CorruptRecord(f"schema {rec.id} is defined twice, differently")
                schemas.add(rec.id)
            elif opcode == OP_CHANNEL:
                known = self.channels.get(rec.id)
                if known is not None and known != rec:
                    raise CorruptRecord(f"channel {rec.id} is defined twice, differently")
                if rec.schema_id and rec.schema_id not in schemas:
                    raise CorruptRecord(f"channel {rec.id} ({rec.topic}) uses schema {rec.schema_id}, defined nowhere before it")
                channels.add(rec.id)
            else:
                self._check_message(rec, channels)
        for opcode, rec in records:
            if opcode == OP_SCHEMA:
                self._schema(rec)
            elif opcode == OP_CHANNEL:
                self._channel(rec)
            else:
                self._message(rec)
        if self.writer is not None:
            self.writer.flush()  # keep the source's chunk boundaries
        self.n_chunks += 1

    def record(self, opcode: int, body: bytes) -> bool:
        """Check and use one record of the data section; False once the data section ends."""
        b = _Body(body)
        if self.header is None:
            if opcode != OP_HEADER:
                raise CorruptRecord(f"the first record is not a header (opcode {opcode:#x})")
            self.header = (b.string(), b.string())
            if self.writer is not None:
                profile, library = self.header
                self.writer.start(profile=profile, library=f"{library} + recovered by rig.log.recover".lstrip(" +"))
            return True
        if opcode == OP_CHUNK:
            _start, _end, records = _parse_chunk(b)
            self.chunk(records)
        elif opcode == OP_SCHEMA:
            s = _parse_schema(b)
            self._schema(s)
        elif opcode == OP_CHANNEL:
            c = _parse_channel(b)
            self._channel(c)
        elif opcode == OP_MESSAGE:  # a message outside chunks (unchunked files)
            m = _parse_message(b)
            self._check_message(m, self.channels)
            self._message(m)
        elif opcode == OP_METADATA:
            name, data = b.string(), b.string_map()
            if self.writer is not None:
                self.writer.add_metadata(name, data)
            if name == "run":
                self.run_metadata = data
            self.n_metadata += 1
        elif opcode == OP_ATTACHMENT:
            a = _parse_attachment(b)
            if self.writer is not None:
                self.writer.add_attachment(**a)
            self.n_attachments += 1
        elif opcode == OP_DATA_END:
            self.data_end = True
            return False
        elif opcode == OP_FOOTER or opcode == OP_HEADER:
            raise CorruptRecord(f"a {'footer' if opcode == OP_FOOTER else 'second header'} inside the data section")
        elif opcode in SUMMARY_OPCODES:
            raise CorruptRecord(f"a summary record (opcode {opcode:#x}) before the data end")
        # message indexes are rebuilt by the writer; unknown opcodes are skipped (MCAP spec)
        return True


def _walk(f, size: int, scan: _Scan) -> None:
    """Walk the data section of an MCAP file from after its magic; fill `scan`."""
    pos = len(MCAP_MAGIC)
    f.seek(pos)
    while True:
        if pos == size:
            scan.stop = f"the file ends after the record at offset {scan.good_end}: no data end, summary or footer"
            if scan.good_end == pos:
                scan.stop = "the file ends without data end, summary or footer (after its last complete record)"
            return
        if size - pos < RECORD_HEAD.size:
            scan.stop = f"an incomplete record header at offset {pos} ({size - pos} of 9 bytes)"
            return
        opcode, length = RECORD_HEAD.unpack(f.read(RECORD_HEAD.size))
        if length > size - pos - RECORD_HEAD.size:
            have = size - pos - RECORD_HEAD.size
            what = "chunk" if opcode == OP_CHUNK else f"record (opcode {opcode:#x})"
            scan.stop = f"an incomplete {what} at offset {pos} ({have} of {length} bytes on disk)"
            if opcode == OP_CHUNK and have >= 16:
                _t0, t1 = struct.unpack("<QQ", f.read(16))
                scan.incomplete_end_time = t1
            return
        body = f.read(length)
        try:
            more = scan.record(opcode, body)
        except CorruptRecord as e:
            what = "chunk" if opcode == OP_CHUNK else f"record (opcode {opcode:#x})"
            scan.stop = f"a corrupt {what} at offset {pos} ({e})"
            return
        pos += RECORD_HEAD.size + length
        scan.good_end = pos
        if not more:
            return


def _footer_ok(f, size: int) -> bool:
    """True if the file ends with a footer and magic and its summary CRC (if any) checks out."""
    if size - len(MCAP_MAGIC) - FOOTER.size < 2 * len(MCAP_MAGIC):
        return False
    f.seek(size - len(MCAP_MAGIC))
    if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        return False
    try:
        check_footer(f, size)
    except CorruptRecord:
        return False
    return True


def _same_file(a: str, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def _check_folder(out: str) -> None:
    folder = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(folder):
        raise run_log_error(out, f"cannot write the recovered log: the folder {folder} does not exist")


@contextlib.contextmanager
def _atomic_output(out: str, force: bool):
    """``rig.files.atomic_output`` for the recovered log (its folder must exist)."""
    _check_folder(out)
    with atomic_output(out, "the recovered log", overwrite=force) as dst:
        yield dst


def recover_log(broken_path: str | os.PathLike, out_path: str | os.PathLike, force: bool = False) -> RecoveryReport:
    """Rebuild a finished, indexed run log from every complete record of a broken one.

    Parameters
    ----------
    broken_path : str or os.PathLike
        An MCAP file whose writer died (it ends mid-record or lacks its summary and footer),
        or a finished one.
    out_path : str or os.PathLike
        The file to write: a new path, or with `force` an existing regular file (never the
        source, a device node, a FIFO or a socket).
    force : bool
        Replace an existing `out_path` (``rig recover --force``); else it is refused.

    Returns
    -------
    RecoveryReport
        What was recovered and discarded. A rebuilt file also holds it as the metadata record
        ``recovery``; an intact finished source is copied unchanged (``finished`` True).

    Raises
    ------
    RunLogError
        One line naming the file: the source is missing, a directory, not a regular file, not
        MCAP, holds no complete chunk (and is not finished), or is the output itself; the
        output is not a regular file or a new path, exists without `force`, or cannot be
        written. The output is then left unchanged.
    """
    src, out = os.fspath(broken_path), os.fspath(out_path)
    with open_log_file(src) as f:
        size = os.fstat(f.fileno()).st_size
        if size < len(MCAP_MAGIC) or f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise run_log_error(src, "is not an MCAP file (no MCAP magic at its start); nothing to recover")
        if os.path.exists(out) and _same_file(src, out):
            raise run_log_error(out, f"the recovered log would overwrite the log being recovered {src}; choose another --out")
        if os.path.isdir(out):
            raise run_log_error(out, "is a directory; --out must name the recovered MCAP file")
        check_output_path(out, "the recovered log", overwrite=force)
        _check_folder(out)

        if _footer_ok(f, size):
            check = _Scan(None)
            _walk(f, size, check)
            if check.data_end and check.header is not None:
                return _copy_intact(f, src, out, size, check, force)

        with _atomic_output(out, force) as dst:
            writer = Writer(dst, chunk_size=1 << 40,
                            compression=CompressionType.ZSTD if ZSTD_AVAILABLE else CompressionType.NONE)
            scan = _Scan(writer)
            _walk(f, size, scan)
            if scan.header is None:
                raise run_log_error(src, f"is not a readable MCAP file ({scan.stop}); nothing to recover")
            if scan.n_chunks == 0 and scan.n_messages == 0 and not scan.data_end:
                raise run_log_error(src, f"holds no complete chunk, nothing to recover ({scan.stop})")
            report = _report(src, out, size, scan)
            writer.add_metadata(RECOVERY_METADATA_NAME, report.to_metadata())
            writer.finish()
    return report


def _start_ns(scan: _Scan) -> int:
    text = scan.run_metadata.get("start_time_ns", "")
    if text.lstrip("-").isdigit():
        return int(text)
    return scan.first_log_time or 0


def _report(src: str, out: str, size: int, scan: _Scan) -> RecoveryReport:
    if scan.data_end:
        discarded, n_discarded = "nothing (the data section was complete; its summary or footer was missing or corrupt and is rebuilt)", 0
    else:
        n_discarded = size - scan.good_end
        discarded = scan.stop + (f"; {n_discarded} bytes from offset {scan.good_end} discarded" if n_discarded else "")
        start = _start_ns(scan)
        if scan.incomplete_end_time is not None:
            discarded += f"; the incomplete chunk held messages up to t = {(scan.incomplete_end_time - start) / 1e9:.3f} s"
        discarded += "; records the writer had not written to the file yet are not in it"
    return RecoveryReport(
        source=src, output=out, source_bytes=size, bytes_read=scan.good_end, bytes_discarded=n_discarded,
        finished=False, chunks=scan.n_chunks, messages=scan.n_messages, schemas=len(scan.schemas),
        channels=len(scan.channels), metadata=scan.n_metadata, attachments=scan.n_attachments,
        start_time_ns=_start_ns(scan), last_log_time_ns=scan.last_log_time, discarded=discarded,
        discarded_end_time_ns=scan.incomplete_end_time,
    )


def _copy_intact(f, src: str, out: str, size: int, scan: _Scan, force: bool) -> RecoveryReport:
    with _atomic_output(out, force) as dst:
        f.seek(0)
        shutil.copyfileobj(f, dst, 1 << 20)
    return RecoveryReport(
        source=src, output=out, source_bytes=size, bytes_read=size, bytes_discarded=0, finished=True,
        chunks=scan.n_chunks, messages=scan.n_messages, schemas=len(scan.schemas), channels=len(scan.channels),
        metadata=scan.n_metadata, attachments=scan.n_attachments, start_time_ns=_start_ns(scan),
        last_log_time_ns=scan.last_log_time, discarded="nothing",
    )


# -- command line ------------------------------------------------------------------------------
def add_recover_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``rig recover BROKEN.mcap --out FIXED.mcap [--force]`` to the ``rig`` subcommands.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        What ``ArgumentParser.add_subparsers`` returned.

    Returns
    -------
    argparse.ArgumentParser
        The ``recover`` parser (its ``func`` default is :func:`cmd_recover`).
    """
    p = subparsers.add_parser(
        "recover", help="rebuild a finished, indexed run log from one whose writer died",
        description="Rebuild a finished, indexed run log from every complete record of a log whose "
                    "writer was killed or lost power. The broken file is left unchanged.",
    )
    p.add_argument("broken", metavar="BROKEN.mcap", help="the log to recover")
    p.add_argument("--out", required=True, metavar="FIXED.mcap",
                   help="the recovered log to write: a new path, or an existing regular file with --force")
    p.add_argument("--force", action="store_true", help="replace an existing --out file")
    p.set_defaults(func=cmd_recover)
    return p


def cmd_recover(args, print_fn: Callable[[str], None] = print) -> int:
    """Run ``rig recover``: print the output path and the one-line report; return 0.

    Raises
    ------
    RunLogError
        From :func:`recover_log` (the CLI prints it as one line).
    """
    report = recover_log(args.broken, args.out, force=args.force)
    print_fn(report.output)
    print_fn(report.line())
    return 0


__all__ = ["RECOVERY_METADATA_NAME", "RecoveryReport", "add_recover_parser", "cmd_recover", "recover_log"]
