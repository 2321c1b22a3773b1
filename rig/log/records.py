"""The MCAP record layer of the run log, shared by :mod:`rig.log.reader` and :mod:`rig.log.recover`.

The opcodes and binary layouts of the MCAP records the two read by hand (from the MCAP
specification that docs/run-log-format.md links to), chunk decompression with its size and CRC-32 checks, the
walk over the records inside a chunk, the check of the footer and the summary CRC-32, and the
one-line :class:`~rig.errors.RunLogError` that names a file. Every integer is little-endian; a
record is an opcode (1 byte), a body length (8 bytes) and the body.

A structural check that fails raises :class:`CorruptRecord`; a chunk compression that cannot be
read here raises :class:`CompressionUnavailable`. Each caller words these for its own purpose
(the reader refuses the file, recover stops at that record).
"""

from __future__ import annotations

import os
import struct
import zlib
from typing import BinaryIO, Iterator

import numpy as np

from rig.errors import RunLogError
from rig.files import non_regular_kind

try:  # POSIX: to clear O_NONBLOCK after opening a log (see open_log_file)
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None
try:  # optional: run logs are zstd-compressed when it is installed (it is, with the recorder)
    import zstandard
except ImportError:  # pragma: no cover
    zstandard = None
try:  # optional: only for lz4 chunks written by other MCAP tools
    import lz4.frame as lz4_frame
except ImportError:  # pragma: no cover
    lz4_frame = None

MCAP_MAGIC = b"\x89MCAP0\r\n"
"""The 8 bytes at the start and at the end of every MCAP file."""

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 0x07, 0x09, 0x0C, 0x0F
OP_CHUNK_INDEX, OP_ATTACHMENT_INDEX, OP_STATISTICS, OP_METADATA_INDEX, OP_SUMMARY_OFFSET = 0x08, 0x0A, 0x0B, 0x0D, 0x0E
SUMMARY_OPCODES = frozenset({0x08, 0x0A, 0x0B, 0x0D, 0x0E})
"""Opcodes of the summary section's records: chunk, attachment and metadata indexes, statistics, summary offsets."""

RECORD_HEAD = struct.Struct("<BQ")
"""Head of every record: opcode, body length in bytes."""
MESSAGE_HEAD = struct.Struct("<HIQQ")
"""Start of a Message record's body: channel id, sequence, log time (ns), publish time (ns); the payload follows."""
MESSAGE_INDEX_HEAD = struct.Struct("<HI")
"""Start of a MessageIndex record's body: channel id, byte length of the (log time, offset) u64 pairs that follow."""
CHUNK_HEAD = struct.Struct("<QQQII")
"""Start of a Chunk record's body: start and end log time (ns), uncompressed size (bytes),
uncompressed CRC-32 (0: none), byte length of the compression name that follows."""
FOOTER = struct.Struct("<BQQQI")
"""The whole Footer record: opcode, body length, summary start, summary offset start (file offsets), summary CRC-32."""

MESSAGE_RECORD_DTYPE = np.dtype([("opcode", "u1"), ("length", "<u8"), ("channel", "<u2"), ("sequence", "<u4"),
                                 ("log_time", "<u8"), ("publish_time", "<u8")])
"""A Message record's head (:data:`RECORD_HEAD` then :data:`MESSAGE_HEAD`) as a numpy dtype, 31 bytes."""

MAX_CHUNK_UNCOMPRESSED_BYTES = 64 * 1024 * 1024
"""The largest uncompressed size a chunk may declare, bytes (64 MiB); a chunk declaring more is
refused as corrupt before anything is decompressed. The recorder closes a chunk every 50 ms of
log time or at 4 MiB, whichever comes first; the largest chunk of a normal run log is about
92 KB (docs/run-log-format.md, section Chunks)."""

ZSTD_AVAILABLE = zstandard is not None
"""True if zstd chunks can be read (and written) here."""


class CorruptRecord(Exception):
    """A record does not parse or does not check out (bounds, lengths, CRC-32, decompression)."""


class CompressionUnavailable(Exception):
    """A chunk compression that cannot be read here.

    Attributes
    ----------
    compression : str
        The chunk's compression name, e.g. ``lz4``.
    package : str or None
        The Python package that would read it (not installed), or None if the compression is
        unknown.
    """

    def __init__(self, compression: str, package: str | None):
        super().__init__(compression, package)
        self.compression = compression
        self.package = package


def zstd_decompressor():
    """A reusable ``zstandard.ZstdDecompressor``, or None if zstandard is not installed."""
    return zstandard.ZstdDecompressor() if zstandard is not None else None


def decompress(compression: str, data, uncompressed_size: int, dctx=None) -> bytes:
    """The records of a chunk, decompressed (not checked: see :func:`chunk_data`).

    Parameters
    ----------
    compression : str
        The chunk's compression: ``""`` (none), ``zstd`` or ``lz4``.
    data : bytes-like
        The chunk's compressed records.
    uncompressed_size : int
        The uncompressed size the chunk declares, bytes (an upper bound for zstd).
    dctx : zstandard.ZstdDecompressor, optional
        A decompressor to reuse (see :func:`zstd_decompressor`).

    Returns
    -------
    bytes
        The decompressed records.

    Raises
    ------
    CorruptRecord
        If the data do not decompress.
    CompressionUnavailable
        If the compression is unknown or its package is not installed.
    """
    if compression == "zstd":
        if zstandard is None:
            raise CompressionUnavailable(compression, "zstandard")
        try:
            return (dctx or zstandard.ZstdDecompressor()).decompress(data, max_output_size=uncompressed_size)
        except (zstandard.ZstdError, MemoryError) as e:
            raise CorruptRecord(f"zstd decompression failed: {e}") from e
    if compression == "lz4":
        if lz4_frame is None:
            raise CompressionUnavailable(compression, "lz4")
        try:
            return lz4_frame.decompress(bytes(data))
        except (RuntimeError, MemoryError, ValueError) as e:
            raise CorruptRecord(f"lz4 decompression failed: {e}") from e
    if compression == "":
        return bytes(data)
    raise CompressionUnavailable(compression, None)


def chunk_data(compression: str, data, uncompressed_size: int, crc: int, dctx=None) -> bytes:
    """The records of a chunk, decompressed and checked against its declared size and CRC-32.

    Parameters
    ----------
    compression, data, uncompressed_size, dctx
        As for :func:`decompress`.
    crc : int
        The chunk's CRC-32 of its uncompressed records (0: none written, not checked).

    Returns
    -------
    bytes
        The checked records.

    Raises
    ------
    CorruptRecord
        If the chunk declares more than :data:`MAX_CHUNK_UNCOMPRESSED_BYTES` (checked before
        decompressing), the data do not decompress, or decompress to another size or CRC-32
        than declared.
    CompressionUnavailable
        As for :func:`decompress`.
    """
    if uncompressed_size > MAX_CHUNK_UNCOMPRESSED_BYTES:
        raise CorruptRecord(f"it declares {uncompressed_size} bytes of uncompressed data, beyond the cap of "
                            f"{MAX_CHUNK_UNCOMPRESSED_BYTES} bytes (64 MiB) of a run log's chunk")
    records = decompress(compression, data, uncompressed_size, dctx)
    if len(records) != uncompressed_size:
        raise CorruptRecord(f"its data decompress to {len(records)} bytes, not the {uncompressed_size} it declares")
    if crc and zlib.crc32(records) != crc:
        raise CorruptRecord("CRC mismatch of its data")
    return records


def chunk_data_into(compression: str, data, uncompressed_size: int, crc: int, out: memoryview, dctx=None) -> None:
    """:func:`chunk_data` written into `out` (a preallocated buffer of ``uncompressed_size`` bytes).

    zstd chunks are decompressed straight into `out` (no bytes object per chunk); other
    compressions go through :func:`chunk_data` and are copied. Raises as :func:`chunk_data`.
    """
    if uncompressed_size > MAX_CHUNK_UNCOMPRESSED_BYTES:
        raise CorruptRecord(f"it declares {uncompressed_size} bytes of uncompressed data, beyond the cap of "
                            f"{MAX_CHUNK_UNCOMPRESSED_BYTES} bytes (64 MiB) of a run log's chunk")
    if compression != "zstd" or zstandard is None:
        out[:] = chunk_data(compression, data, uncompressed_size, crc, dctx)
        return
    try:
        reader = (dctx or zstandard.ZstdDecompressor()).stream_reader(data)
        n = reader.readinto(out) if uncompressed_size else 0
        while n < uncompressed_size:  # readinto may return early: read on until the frame ends
            more = reader.readinto(out[n:])
            if not more:
                break
            n += more
        extra = reader.read(1)
    except (zstandard.ZstdError, MemoryError) as e:
        raise CorruptRecord(f"zstd decompression failed: {e}") from e
    if n != uncompressed_size or extra:
        raise CorruptRecord(f"its data decompress to {n if not extra else 'more than ' + str(n)} bytes, "
                            f"not the {uncompressed_size} it declares")
    if crc and zlib.crc32(out) != crc:
        raise CorruptRecord("CRC mismatch of its data")


def iter_records(data: bytes, past_end: str = "runs past the end of the chunk") -> Iterator[tuple[int, int, int]]:
    """Walk the records of a chunk's (decompressed) data in order.

    Parameters
    ----------
    data : bytes
        The records, e.g. from :func:`chunk_data`.
    past_end : str
        How the error message says that a record runs past the end of `data`.

    Yields
    ------
    tuple of (int, int, int)
        ``(opcode, body start, body end)``, offsets into `data`, bytes.

    Raises
    ------
    CorruptRecord
        ``"a record header at N <past_end>"`` or ``"a record at N <past_end> (length L)"`` when
        a record does not fit in `data` (raised when the walk reaches it).
    """
    pos, end = 0, len(data)
    unpack_head = RECORD_HEAD.unpack_from
    while pos < end:
        if pos + RECORD_HEAD.size > end:
            raise CorruptRecord(f"a record header at {pos} {past_end}")
        opcode, length = unpack_head(data, pos)
        body = pos + RECORD_HEAD.size
        pos = body + length
        if pos > end:
            raise CorruptRecord(f"a record at {body - RECORD_HEAD.size} {past_end} (length {length})")
        yield opcode, body, pos


def check_footer(stream: BinaryIO, size: int) -> None:
    """Check the footer record before the closing magic and the summary section against its CRC-32.

    Parameters
    ----------
    stream : binary file
        The MCAP file, seekable (its position is changed).
    size : int
        The file's size, bytes.

    Raises
    ------
    CorruptRecord
        If the file is too short for a footer, the footer is malformed or points outside the
        file, or the summary's CRC-32 (0: none written, not checked) differs.
    """
    footer_at = size - len(MCAP_MAGIC) - FOOTER.size
    if footer_at < len(MCAP_MAGIC):
        raise CorruptRecord("the file is too short for an MCAP footer")
    stream.seek(footer_at)
    opcode, length, summary_start, _offsets_start, crc = FOOTER.unpack(stream.read(FOOTER.size))
    if opcode != OP_FOOTER or length != FOOTER.size - RECORD_HEAD.size:
        raise CorruptRecord(f"no footer record before the closing magic (opcode {opcode:#x})")
    if summary_start and not len(MCAP_MAGIC) <= summary_start <= footer_at:
        raise CorruptRecord(f"the footer points at a summary at {summary_start}, outside the file")
    if crc and summary_start:
        stream.seek(summary_start)
        summary_bytes = stream.read(footer_at + FOOTER.size - 4 - summary_start)
        if zlib.crc32(summary_bytes) != crc:
            raise CorruptRecord("CRC mismatch of the summary section")


def run_log_error(path: str, problem: str, cause: BaseException | None = None) -> RunLogError:
    """The one-line error ``"<path>: <problem>"`` about a run log file (to raise).

    Parameters
    ----------
    path : str
        The file.
    problem : str
        What is wrong; its whitespace (newlines of a cause's message, say) is collapsed to
        single spaces.
    cause : BaseException, optional
        Set as the error's ``__cause__``.

    Returns
    -------
    RunLogError
        The error, not raised.
    """
    problem = " ".join(str(problem).split())
    err = RunLogError(f"{path}: {problem}")
    err.__cause__ = cause
    return err


def open_log_file(path: str | os.PathLike):
    """Open a run log's file for reading (binary).

    Parameters
    ----------
    path : str or os.PathLike
        The file.

    Returns
    -------
    io.BufferedReader
        The open file.

    Raises
    ------
    RunLogError
        One line naming the file: missing, a directory, not a regular file (a FIFO, a device,
        a socket: refused at once, never waited on), or unreadable.
    """
    try:
        # O_NONBLOCK: opening a FIFO without a writer returns at once instead of hanging
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
    except FileNotFoundError as e:
        raise run_log_error(path, "no such run log", e) from e
    except IsADirectoryError as e:
        raise run_log_error(path, "is a directory, not a run log", e) from e
    except OSError as e:
        raise run_log_error(path, f"cannot open the run log: {e.strerror or e}", e) from e
    try:
        kind = non_regular_kind(os.fstat(fd))
        if kind == "a directory":
            raise run_log_error(path, "is a directory, not a run log")
        if kind is not None:
            raise run_log_error(path, f"is {kind}, not a regular file; a run log is read only from a regular file")
        if fcntl is not None and hasattr(os, "O_NONBLOCK"):
            fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
