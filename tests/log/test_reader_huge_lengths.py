"""A chunk index whose lengths are huge (a corrupt summary with a valid CRC) is refused naming
the chunk, as before the numpy parse of the chunk indexes: the bounds check must not wrap."""

import struct
import zlib
from pathlib import Path

import pytest

from rig.errors import RunLogError
from rig.log.reader import RunLog

V2_LOG = Path(__file__).parent / "data" / "v2-sine-synthetic-adb89da.mcap"
FOOTER_BYTES = 1 + 8 + 8 + 8 + 4  # opcode, length, summary start, summary offset start, CRC


def test_a_chunk_index_with_lengths_near_2_62_is_refused_naming_the_chunk(tmp_path):
    data = bytearray(V2_LOG.read_bytes())
    footer = len(data) - 8 - FOOTER_BYTES  # the trailing magic is 8 bytes
    _, _, summary_start, _, _ = struct.unpack_from("<BQQQI", data, footer)
    pos, chunk_indexes = summary_start, []
    while pos < footer:
        opcode, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if opcode == 0x08:  # chunk index
            chunk_indexes.append(pos)
        pos += 9 + length
    body = chunk_indexes[len(chunk_indexes) // 2] + 9
    map_length = struct.unpack_from("<I", data, body + 32)[0]
    struct.pack_into("<Q", data, body + 24, 2**62)  # chunk length
    struct.pack_into("<Q", data, body + 36 + map_length, 2**62)  # message index length
    struct.pack_into("<I", data, footer + 25, zlib.crc32(data[summary_start:footer + 25]))
    path = tmp_path / "huge.mcap"
    path.write_bytes(bytes(data))
    with pytest.raises(RunLogError, match=r"chunk at offset \d+: its index points outside the file"):
        with RunLog.open(path) as log:
            for topic in log.topics:
                log.records(topic)
            log.accel()
