"""The reader's bulk paths (session 7, second round): the summary's chunk indexes parsed with numpy
in one go, and a batch's chunk records and message indexes checked with a few gathers. Each must
give what the one-by-one parses give (mcap's own reader for the summary), and a file they decline
must still be refused with the one-line error naming the bad record."""

from __future__ import annotations

import re
import struct
import threading
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from rig.config import load_config
from rig.errors import RunLogError
from rig.log import reader as reader_module
from rig.log.reader import RunLog
from rig.log.records import FOOTER, MCAP_MAGIC
from rig.run.runner import run_experiment

DATA = Path(__file__).parent / "data"
SHORT_DROP = {"tests": {"drop": {"settle_s": 0.2, "lock_s": 0.1, "lift_s": 0.3, "record_s": 0.6}}}


@pytest.fixture(scope="module")
def engine_log(tmp_path_factory) -> Path:
    """A short drop test written by the engine (version 3, the default)."""
    path = tmp_path_factory.mktemp("engine") / "drop.mcap"
    run_experiment(load_config(overrides=SHORT_DROP), "drop", "passive", path)
    return path


def _logs(engine_log):
    return [DATA / "v1-sine-synthetic.mcap", DATA / "v2-sine-synthetic-adb89da.mcap", engine_log]


def test_the_numpy_chunk_index_parse_equals_mcaps(engine_log):
    for path in _logs(engine_log):
        with RunLog.open(path) as log, open(path, "rb") as f:
            theirs = make_reader(f).get_summary().chunk_indexes
            table = log._summary.chunk_table
            assert len(table) == len(theirs) > 10
            assert log._summary.chunk_indexes == theirs  # the ChunkIndex records built from the columns
            np.testing.assert_array_equal(table.offset, [c.chunk_start_offset for c in theirs])
            np.testing.assert_array_equal(table.uncompressed_size, [c.uncompressed_size for c in theirs])
            pairs = [(k, cid, at) for k, c in enumerate(theirs) for cid, at in c.message_index_offsets.items()]
            assert list(zip(table.map_row.tolist(), table.map_channel.tolist(), table.map_at.tolist())) == pairs


def test_a_table_from_records_and_back_is_the_same(engine_log):
    with open(engine_log, "rb") as f:
        theirs = make_reader(f).get_summary().chunk_indexes
    table = reader_module._ChunkTable.from_indexes(theirs)
    assert table.to_indexes() == theirs


def test_the_bulk_and_the_one_by_one_paths_read_the_same(engine_log, monkeypatch):
    """Every batch declined (as for a file the gathers do not accept) gives the same arrays."""
    with RunLog.open(engine_log) as log:
        fast = log.accel()
        status = log.topic_table("/motor/status", ("crank_angle_rad", "age_s"))
    monkeypatch.setattr(reader_module, "_messages_of_batch", lambda batch: None)
    with RunLog.open(engine_log) as log:
        slow = log.accel()
        slow_status = log.topic_table("/motor/status", ("crank_angle_rad", "age_s"))
    assert len(fast) > 1000
    np.testing.assert_array_equal(fast.time_s, slow.time_s)
    for name in fast.channels:
        np.testing.assert_array_equal(fast.channels[name], slow.channels[name])
    for name in status:
        np.testing.assert_array_equal(status[name], slow_status[name])


def _summary_bytes(data: bytes) -> tuple[int, int]:
    footer_at = len(data) - len(MCAP_MAGIC) - FOOTER.size
    _op, _len, summary_start, _offsets, _crc = FOOTER.unpack_from(data, footer_at)
    return summary_start, footer_at


def test_a_malformed_chunk_index_is_refused_naming_it(engine_log, tmp_path):
    """A chunk index whose offsets map is not a whole number of entries (the summary's CRC cleared,
    so that only the parse can notice) is refused with the one-by-one parse's message."""
    data = bytearray(engine_log.read_bytes())
    summary_start, footer_at = _summary_bytes(data)
    at = summary_start
    while data[at] != 0x08:  # walk the summary's records to the first chunk index
        at += 9 + struct.unpack_from("<Q", data, at + 1)[0]
        assert at < footer_at
    map_length_at = at + 9 + 32
    struct.pack_into("<I", data, map_length_at, struct.unpack_from("<I", data, map_length_at)[0] + 1)
    struct.pack_into("<I", data, footer_at + FOOTER.size - 4, 0)  # no summary CRC: not checked
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(RunLogError, match=r"bad\.mcap: the run log is corrupt \(a chunk index at \d+ has a bad message index map") as info:
        RunLog.open(bad)
    assert "\n" not in str(info.value)


def test_a_chunk_record_that_does_not_match_its_index_is_refused_naming_it(engine_log, tmp_path):
    """The chunk records are checked in bulk; one whose opcode is wrong is named by its offset."""
    with RunLog.open(engine_log) as log:
        daq = log._topic_ids["/daq/accel"]
        chunks = [c for c in log._summary.chunk_indexes if daq in c.message_index_offsets]
    target = chunks[len(chunks) // 2]
    data = bytearray(engine_log.read_bytes())
    data[target.chunk_start_offset] = 0x05  # a message opcode where the chunk record starts
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with RunLog.open(bad) as log, pytest.raises(
            RunLogError, match=rf"bad\.mcap: the run log is corrupt \(chunk at offset {target.chunk_start_offset}: "
                               r"no chunk record of \d+ bytes there \(opcode 0x5"):
        log.accel()


def _reader_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.startswith("rig-log-read")]


def test_the_read_ahead_thread_reads_the_same_and_names_a_corrupt_chunk_of_a_later_batch(engine_log, tmp_path,
                                                                                        monkeypatch):
    """Batches of 4 chunks: the next batch is read on a thread while one is decoded. The arrays
    are those of the serial read; a chunk flipped in a later batch is refused with the serial
    read's one-line message naming it, and no reading thread is left running."""
    monkeypatch.setattr(reader_module, "BATCH_CHUNKS", 4)
    monkeypatch.setattr(reader_module, "_usable_cpus", lambda: 2)  # the thread also on a 1-CPU machine
    read, readers = reader_module._BatchBuffers.read, set()

    def noted(self, *args):
        readers.add(threading.current_thread().name.startswith("rig-log-read"))
        return read(self, *args)

    monkeypatch.setattr(reader_module._BatchBuffers, "read", noted)
    results = {}
    for ahead in (False, True):
        monkeypatch.setattr(reader_module, "READ_AHEAD", 3 if ahead else 0)
        readers.clear()
        with RunLog.open(engine_log) as log:
            results[ahead] = (log.accel(), log.topic_table("/motor/status", ("crank_angle_rad", "age_s")))
            daq = log._topic_ids["/daq/accel"]
            chunks = [c for c in log._summary.chunk_indexes if daq in c.message_index_offsets]
        assert readers == {ahead}  # every batch read on the reading thread, or none
    assert len(chunks) > 3 * 4  # several batches
    np.testing.assert_array_equal(results[True][0].time_s, results[False][0].time_s)
    for name in results[False][0].channels:
        np.testing.assert_array_equal(results[True][0].channels[name], results[False][0].channels[name])
    for name in results[False][1]:
        np.testing.assert_array_equal(results[True][1][name], results[False][1][name])
    target = chunks[len(chunks) * 2 // 3]
    data = bytearray(engine_log.read_bytes())
    middle = target.chunk_start_offset + target.chunk_length // 2
    data[middle : middle + 8] = bytes(b ^ 0xFF for b in data[middle : middle + 8])
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    messages = {}
    for ahead in (False, True):
        monkeypatch.setattr(reader_module, "READ_AHEAD", 3 if ahead else 0)
        with RunLog.open(bad) as log, pytest.raises(RunLogError) as info:
            log.accel()
        messages[ahead] = str(info.value)
        assert not _reader_threads()
    assert messages[True] == messages[False]
    assert re.fullmatch(rf".*bad\.mcap: the run log is corrupt \(chunk at offset {target.chunk_start_offset}: .*\)",
                        messages[True])


def test_batches_end_at_their_chunk_count_or_their_bytes():
    class Plan:
        uncompressed_size = np.array([3, 3, 3, 3, 3, 3, 3, 10, 1, 1, 1, 1, 1, -1, 2**62], dtype=np.int64)

        def __len__(self):
            return self.uncompressed_size.size

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(reader_module, "BATCH_MAX_BYTES", 8)
        starts = reader_module._batch_bounds(Plan(), 4)
    # a new batch where the bytes before a chunk reach the next multiple of 8, and after 4 chunks
    assert starts.tolist() == [0, 3, 6, 8, 9, 13]
    usable = np.clip(Plan.uncompressed_size, 0, 2**26)
    for b0, b1 in zip(starts.tolist(), starts[1:].tolist() + [len(Plan())]):
        assert b1 - b0 <= 4 and usable[b0:b1].sum() <= 8 + usable[b1 - 1]
    assert reader_module._batch_bounds(Plan(), 4).tolist() == [0, 4, 8, 12]  # 8 MiB: by the count alone


def test_a_median_and_distinct_values_as_numpys():
    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 10, 11, 1000, 1001):
        x = rng.normal(size=n) * 1e3
        assert reader_module._median(x) == float(np.median(x))
        np.testing.assert_array_equal(reader_module._distinct(np.round(x, 0)), np.unique(np.round(x, 0)))
    assert np.isnan(reader_module._median(np.array([1.0, np.nan, 2.0])))
    np.testing.assert_array_equal(reader_module._distinct(np.array([2.0, np.nan, 2.0, np.nan])), [2.0, np.nan])
