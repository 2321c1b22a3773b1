"""What the log commands read and write (issue 13, inputs and outputs).

Only regular files are read (a FIFO is refused at once, never waited on); outputs go only onto a
regular file or a new path (a device node, FIFO or socket is refused and left as it is); an
existing output is replaced only with ``--force``; a chunk declaring more than the documented
cap of uncompressed data is refused before it is decompressed; a chunk whose data fail its
CRC-32 is never called intact.
"""

from __future__ import annotations

import os
import socket
import stat
import struct
import threading
from pathlib import Path

import pytest
from mcap.reader import make_reader

import rig.log.recorder
import rig.log.records
from rig.cli.main import main
from rig.errors import RunLogError
from rig.log.export import export_run
from rig.log.reader import RunLog
from rig.log.recorder import RunRecorder
from rig.log.records import MAX_CHUNK_UNCOMPRESSED_BYTES
from rig.log.recover import recover_log

START_NS = 1_700_000_000_000_000_000
META = {"test": "sine", "case": "passive", "seed": 3, "clock": "virtual", "control_rate_hz": 1000, "daq_rate_hz": 5000}


def _write_log(path: Path, ticks: int = 400) -> Path:
    with RunRecorder(path, START_NS, META, "backend: sim\n", flush_period_s=0.05, on_full="block") as rec:
        rec.write("/phase", 0.0, {"name": "settle", "event": "start"})
        for k in range(ticks):
            t = k / 1000
            rec.write("/daq/accel", t, {"first_sample_index": 5 * k, "sample_rate_hz": 5000.0, "overrun": False,
                                        "body_accel_g": [0.1] * 5, "wheel_accel_g": [0.2] * 5, "road_accel_g": [0.3] * 5})
            rec.write("/loop/timing", t, {"tick": k, "lateness_s": 0.0, "compute_s": 1e-4, "overrun": False})
        rec.write("/phase", ticks / 1000, {"name": "settle", "event": "end"})
    return path


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    return _write_log(tmp_path_factory.mktemp("io") / "run.mcap")


def _chunk_indexes(path):
    with open(path, "rb") as f:
        return sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)


def _rig(argv, capsys) -> tuple[int, list[str]]:
    """Run ``rig argv`` in a thread; fail (not hang) if it waits on a FIFO."""
    result = {}
    thread = threading.Thread(target=lambda: result.setdefault("code", main([str(a) for a in argv])), daemon=True)
    thread.start()
    thread.join(30)  # returns at once when the input is refused; 30 s only bounds a hang
    if thread.is_alive():
        for a in argv:  # release a reader blocked in open() or read() on a FIFO
            if os.path.exists(a) and stat.S_ISFIFO(os.stat(a).st_mode):
                fd = os.open(a, os.O_WRONLY | os.O_NONBLOCK)
                os.close(fd)
        thread.join(10)
        pytest.fail(f"rig {' '.join(map(str, argv))} waited on a FIFO instead of refusing it")
    return result["code"], capsys.readouterr().err.splitlines()


def _refused(code, err, *parts):
    assert code == 2 and len(err) == 1 and err[0].startswith("rig: error: "), err
    for part in parts:
        assert part in err[0], err


# -- 1. outputs only onto a regular file or a new path -----------------------------------------


def _nodes(tmp_path: Path) -> list[tuple[Path, str]]:
    fifo = tmp_path / "out.fifo"
    os.mkfifo(fifo)
    sock_path = tmp_path / "out.sock"
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(sock_path))
    sock.close()
    nodes = [(fifo, "is a FIFO"), (sock_path, "is a socket")]
    try:  # a character device of our own (the null device's numbers), never the system's /dev/null
        os.mknod(tmp_path / "out.chr", 0o666 | stat.S_IFCHR, os.makedev(1, 3))
        nodes.append((tmp_path / "out.chr", "is a character device"))
    except (PermissionError, OSError):  # not root: FIFO and socket only
        pass
    return nodes


@pytest.mark.parametrize("force", [False, True])
def test_export_and_recover_never_write_onto_a_device_fifo_or_socket(log, tmp_path, capsys, force):
    for node, kind in _nodes(tmp_path):
        before = os.lstat(node)
        flags = ["--force"] if force else []
        for argv in (["export", log, "--format", "csv", "--out", node, *flags],
                     ["export", log, "--format", "mat", "--out", node, *flags],
                     ["recover", log, "--out", node, *flags]):
            code, err = _rig(argv, capsys)
            _refused(code, err, str(node), kind, "not a regular file", "only to a regular file or a new path")
            after = os.lstat(node)
            assert (after.st_ino, after.st_mode) == (before.st_ino, before.st_mode)  # the node is not replaced
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_an_existing_output_is_replaced_only_with_force(log, tmp_path, capsys):
    for argv, name in ((["export", log, "--format", "csv"], "old.csv"), (["recover", log], "old.mcap")):
        out = tmp_path / name
        out.write_bytes(b"the previous file")
        code, err = _rig([*argv, "--out", out], capsys)
        _refused(code, err, f"{out}: exists;", "without --force")
        assert out.read_bytes() == b"the previous file"
        link = tmp_path / f"dangling-{name}"
        link.symlink_to(tmp_path / "nowhere")
        code, err = _rig([*argv, "--out", link], capsys)
        _refused(code, err, f"{link}: exists (a symbolic link)", "without --force")
        assert link.is_symlink() and not (tmp_path / "nowhere").exists()
        assert _rig([*argv, "--out", out, "--force"], capsys)[0] == 0
        assert out.read_bytes() != b"the previous file"
    assert recover_log(log, tmp_path / "old.mcap", force=True).finished
    with pytest.raises(RunLogError, match="exists; the recovered log does not overwrite it without --force"):
        recover_log(log, tmp_path / "old.mcap")
    with pytest.raises(RunLogError, match="exists; the export does not overwrite it without --force"):
        export_run(log, "csv", tmp_path / "old.csv")


def test_a_300_character_output_name_is_one_line(log, tmp_path, capsys):
    out = tmp_path / ("x" * 300 + ".csv")
    for argv in (["export", log, "--format", "csv", "--out", out], ["recover", log, "--out", out]):
        code, err = _rig(argv, capsys)
        _refused(code, err, "File name too long")


# -- 2. inputs only from a regular file ----------------------------------------------------------


def test_a_fifo_or_socket_as_input_is_refused_at_once(tmp_path, capsys):
    fifo = tmp_path / "run.mcap"
    os.mkfifo(fifo)
    sock_path = tmp_path / "run.sock"
    sock = socket.socket(socket.AF_UNIX)
    sock.bind(str(sock_path))
    sock.close()
    for source, kind in ((fifo, "is a FIFO"), (sock_path, None)):
        for argv in (["analyze", source], ["export", source, "--format", "csv", "--out", tmp_path / "x.csv"],
                     ["recover", source, "--out", tmp_path / "x.mcap"]):
            code, err = _rig(argv, capsys)
            _refused(code, err, str(source))
            if kind:
                _refused(code, err, kind, "a run log is read only from a regular file")
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "x.mcap").exists()
    with pytest.raises(RunLogError, match="is a FIFO, not a regular file"):
        RunLog.open(fifo)


# -- 4. the cap on a chunk's declared uncompressed size -----------------------------------------


def _declaring(log: Path, out: Path, uncompressed_size: int) -> tuple[Path, int]:
    """A copy of `log` whose middle chunk declares `uncompressed_size` (its summary CRC still holds)."""
    data = bytearray(log.read_bytes())
    chunk = _chunk_indexes(log)[len(_chunk_indexes(log)) // 2]
    at = chunk.chunk_start_offset + 9 + 16  # record head, then start and end time
    struct.pack_into("<Q", data, at, uncompressed_size)
    out.write_bytes(bytes(data))
    return out, chunk.chunk_start_offset


def test_the_cap_is_far_above_what_the_recorder_writes(log):
    # the recorder closes a chunk at 4 MiB (its mcap chunk_size) or every 50 ms, whichever first
    assert MAX_CHUNK_UNCOMPRESSED_BYTES == 64 * 1024 * 1024
    assert max(c.uncompressed_size for c in _chunk_indexes(log)) < 4 * 1024 * 1024 < MAX_CHUNK_UNCOMPRESSED_BYTES


def test_a_chunk_declaring_more_than_the_cap_is_refused_before_decompressing(log, tmp_path, monkeypatch, capsys):
    bomb, offset = _declaring(log, tmp_path / "bomb.mcap", 512 * 1024 * 1024)
    real = rig.log.records.decompress
    sizes = []

    def watched(compression, data, uncompressed_size, dctx=None):
        sizes.append(uncompressed_size)
        return real(compression, data, uncompressed_size, dctx)

    monkeypatch.setattr(rig.log.records, "decompress", watched)
    beyond = f"declares {512 * 1024 * 1024} bytes of uncompressed data, beyond the cap of {MAX_CHUNK_UNCOMPRESSED_BYTES}"
    with RunLog.open(bomb) as run, pytest.raises(RunLogError) as info:
        run.accel()
    assert f"chunk at offset {offset}: it {beyond}" in str(info.value) and "\n" not in str(info.value)
    code, err = _rig(["export", bomb, "--format", "csv", "--out", tmp_path / "bomb.csv"], capsys)
    _refused(code, err, "bomb.mcap", beyond)
    report = recover_log(bomb, tmp_path / "fixed.mcap")
    assert not report.finished and f"corrupt chunk at offset {offset}" in report.discarded and beyond in report.discarded
    assert report.chunks == len(_chunk_indexes(log)) // 2
    assert 512 * 1024 * 1024 not in sizes  # never handed to the decompressor
    at_cap, _ = _declaring(log, tmp_path / "at_cap.mcap", MAX_CHUNK_UNCOMPRESSED_BYTES)
    with RunLog.open(at_cap) as run, pytest.raises(RunLogError, match="not the 67108864 it declares"):
        run.accel()  # at the cap it is decompressed (and then found not to be that size)


# -- 5. recover's chunk CRC check ----------------------------------------------------------------


def _holds(path, chunk, topic) -> bool:
    """Whether a chunk (a ChunkIndex of the file) holds messages of `topic`."""
    with open(path, "rb") as f:
        channels = make_reader(f).get_summary().channels
    return any(channels[cid].topic == topic for cid in chunk.message_index_offsets)


def test_a_chunk_whose_data_fail_its_crc_is_not_called_intact(tmp_path, monkeypatch):
    monkeypatch.setattr(rig.log.recorder, "_HAVE_ZSTD", False)  # uncompressed chunks: a flip decompresses fine
    path = _write_log(tmp_path / "plain.mcap")
    chunks = _chunk_indexes(path)
    assert chunks[0].compression == "" and len(chunks) >= 4
    timing = [i for i, c in enumerate(chunks) if _holds(path, c, "/loop/timing")]
    k = timing[1]  # not the first: it holds the schema too (its JSON text has "tick": {...})
    bad = chunks[k]
    data = bytearray(path.read_bytes())
    at = data.index(b'"tick":', bad.chunk_start_offset, bad.chunk_start_offset + bad.chunk_length) + len(b'"tick":')
    assert chr(data[at]).isdigit()
    data[at] = ord("7") if data[at] != ord("7") else ord("8")  # still valid JSON, same length: only the CRC knows
    flipped = tmp_path / "flipped.mcap"
    flipped.write_bytes(bytes(data))
    report = recover_log(flipped, tmp_path / "fixed.mcap")
    assert not report.finished and "intact" not in report.line()
    assert report.chunks == k and f"corrupt chunk at offset {bad.chunk_start_offset} (CRC mismatch" in report.discarded
    with RunLog.open(flipped) as run, pytest.raises(RunLogError, match="CRC mismatch of its data"):
        run.topic_table("/loop/timing")
    assert recover_log(path, tmp_path / "copy.mcap").finished  # the unflipped file is intact
