"""The MCAP record layer shared by the reader and recover: rig.log.records."""

from __future__ import annotations

import io
import struct
import zlib

import lz4.frame
import pytest
import zstandard

from rig.errors import RunLogError
from rig.log.records import (
    FOOTER,
    MCAP_MAGIC,
    MESSAGE_HEAD,
    MESSAGE_RECORD_DTYPE,
    OP_FOOTER,
    OP_MESSAGE,
    RECORD_HEAD,
    CompressionUnavailable,
    CorruptRecord,
    check_footer,
    chunk_data,
    iter_records,
    open_log_file,
    run_log_error,
)


def _record(opcode: int, body: bytes) -> bytes:
    return RECORD_HEAD.pack(opcode, len(body)) + body


def _message(channel: int, log_time_ns: int, payload: bytes) -> bytes:
    return _record(OP_MESSAGE, MESSAGE_HEAD.pack(channel, 1, log_time_ns, log_time_ns) + payload)


def test_the_message_dtype_is_the_record_head_then_the_message_head():
    assert MESSAGE_RECORD_DTYPE.itemsize == RECORD_HEAD.size + MESSAGE_HEAD.size == 31


def test_iter_records_walks_every_record_and_names_the_one_that_overruns():
    data = _message(1, 5, b"{}") + _record(0x42, b"xyz")
    assert [(op, data[a:b]) for op, a, b in iter_records(data)] == [
        (OP_MESSAGE, MESSAGE_HEAD.pack(1, 1, 5, 5) + b"{}"), (0x42, b"xyz")]
    first = len(_message(1, 5, b"{}"))
    with pytest.raises(CorruptRecord, match=rf"^a record at {first} runs past the end of the chunk \(length 3\)$"):
        list(iter_records(data[:-1]))
    with pytest.raises(CorruptRecord, match=rf"^a record header at {first} of its data runs past its end$"):
        list(iter_records(data[: first + 4], past_end="of its data runs past its end"))


@pytest.mark.parametrize("compression", ["", "zstd", "lz4"])
def test_chunk_data_decompresses_and_checks_size_and_crc(compression):
    records = _message(1, 5, b'{"a":1}') * 3
    if compression == "zstd":
        payload = zstandard.ZstdCompressor().compress(records)
    elif compression == "lz4":
        payload = lz4.frame.compress(records)
    else:
        payload = records
    crc = zlib.crc32(records)
    assert chunk_data(compression, memoryview(payload), len(records), crc) == records
    assert chunk_data(compression, payload, len(records), 0) == records  # CRC 0: none written
    with pytest.raises(CorruptRecord, match="CRC mismatch of its data"):
        chunk_data(compression, payload, len(records), crc ^ 1)
    if compression != "zstd":  # zstd stops at the declared size itself
        with pytest.raises(CorruptRecord, match=rf"decompress to {len(records)} bytes, not the {len(records) + 1}"):
            chunk_data(compression, payload, len(records) + 1, crc)


def test_undecodable_and_unknown_compressions():
    with pytest.raises(CorruptRecord, match="^zstd decompression failed: "):
        chunk_data("zstd", b"not zstd at all", 10, 0)
    with pytest.raises(CompressionUnavailable) as info:
        chunk_data("brotli", b"", 0, 0)
    assert (info.value.compression, info.value.package) == ("brotli", None)


def _file_with_summary(summary: bytes, crc: int | None = None) -> bytes:
    summary_start = len(MCAP_MAGIC) + 100
    body = MCAP_MAGIC + b"\0" * 100 + summary
    footer_head = FOOTER.pack(OP_FOOTER, FOOTER.size - RECORD_HEAD.size, summary_start, 0, 0)[:-4]
    if crc is None:
        crc = zlib.crc32(summary + footer_head)
    return body + footer_head + struct.pack("<I", crc) + MCAP_MAGIC


def test_check_footer_checks_the_summary_crc():
    good = _file_with_summary(b"summary records")
    check_footer(io.BytesIO(good), len(good))
    bad = _file_with_summary(b"summary records", crc=1)
    with pytest.raises(CorruptRecord, match="^CRC mismatch of the summary section$"):
        check_footer(io.BytesIO(bad), len(bad))
    with pytest.raises(CorruptRecord, match="too short for an MCAP footer"):
        check_footer(io.BytesIO(MCAP_MAGIC * 2), 16)


def test_run_log_error_is_one_line_naming_the_file(tmp_path):
    cause = ValueError("x")
    err = run_log_error("a.mcap", "two\nlines  here", cause)
    assert isinstance(err, RunLogError) and str(err) == "a.mcap: two lines here" and err.__cause__ is cause
    with pytest.raises(RunLogError, match="no such run log"):
        open_log_file(str(tmp_path / "missing.mcap"))
    with pytest.raises(RunLogError, match="is a directory, not a run log"):
        open_log_file(str(tmp_path))
