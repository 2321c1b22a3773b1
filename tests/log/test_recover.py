"""Recovering run logs whose writer died: rig.log.recover.recover_log and ``rig recover``."""

from __future__ import annotations

import argparse
import io
import json
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.data_stream import ReadDataStream
from mcap.stream_reader import breakup_chunk

from rig.analysis.rig_tests import analyze_run
from rig.cli.main import main
from rig.errors import RunLogError
from rig.log.recorder import RunRecorder
from rig.log.recover import RECOVERY_METADATA_NAME, add_recover_parser, cmd_recover, recover_log
from rig.log.reader import RunLog
from rig.log.records import MCAP_MAGIC, OP_CHUNK, RECORD_HEAD

REPO = Path(__file__).resolve().parents[2]
START_NS = 1_700_000_000_000_000_000
CONFIG = "backend: sim\n"
META = {"test": "sine", "case": "passive", "seed": 3, "clock": "virtual", "control_rate_hz": 1000, "daq_rate_hz": 5000}
RATE_HZ = 5000.0
PER_BLOCK = 5


def _block(k: int) -> dict:
    """The deterministic DAQ block of tick k: sample i of channel c is c * 1e6 + i."""
    i0 = k * PER_BLOCK
    rec = {"first_sample_index": i0, "sample_rate_hz": RATE_HZ, "overrun": False}
    for c, name in enumerate(("body_accel_g", "wheel_accel_g", "road_accel_g")):
        rec[name] = [c * 1e6 + i0 + j for j in range(PER_BLOCK)]
    return rec


def _write_log(path, ticks: int = 600, flush_period_s: float = 0.1) -> Path:
    with RunRecorder(path, START_NS, META, CONFIG, flush_period_s=flush_period_s, on_full="block") as rec:
        rec.write("/phase", 0.0, {"name": "settle", "event": "start"})
        for k in range(ticks):
            t = k / 1000
            rec.write("/daq/accel", t, _block(k))
            rec.write("/motor/status", t, {"crank_angle_rad": 0.01 * k, "age_s": 0.0, "counter": k % 16})
            rec.write("/loop/timing", t, {"tick": k, "lateness_s": 0.0, "compute_s": 1e-4, "overrun": False})
        rec.write("/phase", ticks / 1000, {"name": "settle", "event": "end"})
        rec.write("/run/summary", ticks / 1000, {"ticks": ticks})
    return Path(path)


def _messages(path):
    """(topic, log_time, sequence, data) of every message, in file order, read by the plain mcap library."""
    with open(path, "rb") as f:
        return [(ch.topic, m.log_time, m.sequence, m.data) for _, ch, m in make_reader(f).iter_messages(log_time_order=False)]


def _metadata(path) -> dict[str, dict[str, str]]:
    with open(path, "rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}


def _chunk_ends_and_counts(path):
    """(end offset of the chunk record, messages in it) of every chunk, from the file's own index."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        out = []
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(ci.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(io.BytesIO(f.read(ci.chunk_length - 9))))
            n = sum(1 for r in breakup_chunk(chunk, validate_crc=True) if type(r).__name__ == "Message")
            out.append((ci.chunk_start_offset + ci.chunk_length, n))
    return out


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    return _write_log(tmp_path_factory.mktemp("finished") / "run.mcap")


# -- a finished file ----------------------------------------------------------------------------


def test_an_intact_finished_log_is_copied_unchanged(finished, tmp_path):
    out = tmp_path / "copy.mcap"
    report = recover_log(finished, out)
    assert out.read_bytes() == finished.read_bytes()
    total = len(_messages(finished))
    assert report.finished and report.bytes_discarded == 0 and report.bytes_read == finished.stat().st_size
    assert report.messages == total == 3 * 600 + 3
    assert report.chunks == len(_chunk_ends_and_counts(finished))
    assert report.last_time_s == pytest.approx(0.6)
    assert "nothing lost" in report.line() and report.discarded == "nothing"


# -- cut at many offsets: what a killed writer or a lost disk cache leaves ------------------------


@pytest.mark.slow
def test_a_log_cut_anywhere_recovers_exactly_its_complete_chunks(finished, tmp_path):
    data = finished.read_bytes()
    original = _messages(finished)
    chunks = _chunk_ends_and_counts(finished)
    assert len(chunks) >= 6
    first_end = chunks[0][0]
    cuts = {first_end - 1, first_end, len(data) - 1, len(data) - 20}
    for end, _ in chunks:
        cuts.update((end - 1, end, end + 1, end + 40))
    cuts.update(range(first_end, len(data), max(1, (len(data) - first_end) // 40)))
    previous = -1
    for cut in sorted(cuts):
        broken = tmp_path / "cut.mcap"
        broken.write_bytes(data[:cut])
        out = tmp_path / f"fixed-{cut}.mcap"
        if cut < first_end:
            with pytest.raises(RunLogError, match=r"cut\.mcap: holds no complete chunk"):
                recover_log(broken, out)
            assert not out.exists()
            continue
        report = recover_log(broken, out)
        expected = sum(n for end, n in chunks if end <= cut)
        got = _messages(out)
        assert report.messages == expected == len(got), cut
        assert got == original[:expected], cut  # same topics, times, sequence numbers, bytes, order
        assert report.chunks == sum(1 for end, _ in chunks if end <= cut)
        assert report.bytes_read + report.bytes_discarded == cut or report.bytes_discarded == 0
        assert expected >= previous  # more bytes never give fewer messages
        previous = expected
        with RunLog.open(out) as log:  # a finished, indexed run log again
            assert log.metadata["test"] == "sine" and log.config_yaml == CONFIG
            assert log.attachments()["config.yaml"][1] == CONFIG.encode()
            accel = log.accel()
            assert accel.gaps == 0 and len(accel) == PER_BLOCK * log.topics.get("/daq/accel", 0)
            assert list(accel.body_accel_g) == [float(i) for i in range(len(accel))]
        meta = _metadata(out)[RECOVERY_METADATA_NAME]
        assert meta["messages_recovered"] == str(expected) and meta["source"] == str(broken)
        out.unlink()
    assert previous == len(original)  # the cut just before the end lost nothing


def test_a_cut_inside_a_chunk_reports_its_end_time(finished, tmp_path):
    data = finished.read_bytes()
    chunks = _chunk_ends_and_counts(finished)
    with open(finished, "rb") as f:
        index = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    third = index[2]
    cut = third.chunk_start_offset + third.chunk_length // 2
    broken = tmp_path / "mid.mcap"
    broken.write_bytes(data[:cut])
    report = recover_log(broken, tmp_path / "fixed.mcap")
    assert report.chunks == 2 and report.messages == chunks[0][1] + chunks[1][1]
    assert report.bytes_discarded == cut - third.chunk_start_offset
    assert report.discarded_end_time_ns == third.message_end_time
    assert f"incomplete chunk at offset {third.chunk_start_offset}" in report.discarded
    assert report.last_log_time_ns == max(c.message_end_time for c in index[:2])  # chunk streams overlap in time
    assert f"{report.bytes_discarded} bytes discarded" in report.line()


def test_a_corrupt_chunk_ends_the_recovery_there(finished, tmp_path):
    data = bytearray(finished.read_bytes())
    with open(finished, "rb") as f:
        index = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    bad = index[3]
    for i in range(bad.chunk_start_offset + bad.chunk_length - 30, bad.chunk_start_offset + bad.chunk_length - 20):
        data[i] ^= 0x5A
    broken = tmp_path / "flipped.mcap"
    broken.write_bytes(bytes(data))
    report = recover_log(broken, tmp_path / "fixed.mcap")
    chunks = _chunk_ends_and_counts(finished)
    assert not report.finished and report.chunks == 3
    assert report.messages == sum(n for _, n in chunks[:3])
    assert f"corrupt chunk at offset {bad.chunk_start_offset}" in report.discarded
    assert _messages(tmp_path / "fixed.mcap") == _messages(finished)[: report.messages]


# -- bad inputs: one RunLogError line, nothing written ------------------------------------------


def _one_line(info, *parts):
    text = str(info.value)
    assert "\n" not in text
    for part in parts:
        assert part in text


def test_bad_inputs_are_refused_with_one_line(finished, tmp_path):
    out = tmp_path / "out.mcap"
    with pytest.raises(RunLogError) as info:
        recover_log(tmp_path / "missing.mcap", out)
    _one_line(info, "missing.mcap", "no such run log")
    with pytest.raises(RunLogError) as info:
        recover_log(tmp_path, out)
    _one_line(info, "is a directory")
    text = tmp_path / "notes.mcap"
    text.write_text("time_s,body_accel_g\n0,1\n")
    with pytest.raises(RunLogError) as info:
        recover_log(text, out)
    _one_line(info, "notes.mcap", "is not an MCAP file")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(RunLogError) as info:
        recover_log(empty, out)
    _one_line(info, "empty.mcap", "is not an MCAP file")
    head_only = tmp_path / "head.mcap"
    head_only.write_bytes(finished.read_bytes()[: _chunk_ends_and_counts(finished)[0][0] - 1])
    with pytest.raises(RunLogError) as info:
        recover_log(head_only, out)
    _one_line(info, "head.mcap", "holds no complete chunk", "incomplete chunk at offset")
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.mcap")]  # no temporary left

    broken = tmp_path / "broken.mcap"
    broken.write_bytes(finished.read_bytes()[:-100])
    before = broken.read_bytes()
    for same in (broken, tmp_path / "." / "broken.mcap"):
        with pytest.raises(RunLogError) as info:
            recover_log(broken, same)
        _one_line(info, "would overwrite the log being recovered")
    link = tmp_path / "link.mcap"
    link.symlink_to(broken)
    with pytest.raises(RunLogError):
        recover_log(link, broken)
    assert broken.read_bytes() == before
    with pytest.raises(RunLogError) as info:
        recover_log(broken, tmp_path / "no-such-folder" / "x.mcap")
    _one_line(info, "does not exist")


def test_the_reader_tells_how_to_rebuild_a_truncated_log(finished, tmp_path):
    broken = tmp_path / "killed.mcap"
    broken.write_bytes(finished.read_bytes()[:-100])
    with pytest.raises(RunLogError) as info:
        RunLog.open(broken)
    _one_line(info, f"{broken}: the log is truncated (the writer did not finish it); "
                    f"rebuild it with: rig recover {broken} --out FIXED.mcap")


def test_the_command_prints_the_output_and_a_one_line_report(finished, tmp_path, capsys):
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(finished.read_bytes()[: _chunk_ends_and_counts(finished)[2][0] + 7])
    parser = argparse.ArgumentParser(prog="rig")
    add_recover_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["recover", str(broken), "--out", str(tmp_path / "fixed.mcap")])
    assert args.func(args) == 0 and args.func is cmd_recover
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == str(tmp_path / "fixed.mcap")
    m = re.fullmatch(r"(\d+) messages in (\d+) chunks recovered up to t = ([\d.]+) s, (\d+) bytes discarded \(.*\)", lines[1])
    assert m, lines[1]
    assert int(m[2]) == 3 and int(m[4]) == 7 and int(m[1]) == sum(n for _, n in _chunk_ends_and_counts(finished)[:3])


# -- killed writer processes --------------------------------------------------------------------

#: The child: a RunRecorder fed one /daq/accel block per ms of log time, paced at 5x real time.
#: After each write() it prints "k written_count": k is the tick just handed to write(),
#: written_count the records the writer thread has passed to the mcap Writer so far.
CHILD = r"""
import sys, time
sys.path.insert(0, {repo!r})
from tests.log.test_recover import START_NS, META, CONFIG, _block
from rig.log.recorder import RunRecorder
from rig.run.runner import RECORDER_FLUSH_PERIOD_S
# as rig.run.runner sets it up on the virtual clock: 50 ms chunks; a queue of about 40 ms of log
rec = RunRecorder({path!r}, START_NS, META, CONFIG, flush_period_s=RECORDER_FLUSH_PERIOD_S,
                  queue_size=40, on_full="block")
t0 = time.perf_counter()
k = 0
while True:
    rec.write("/daq/accel", k / 1000, _block(k))
    sys.stdout.write(f"{{k}} {{rec.written_count}}\n")
    sys.stdout.flush()
    k += 1
    while time.perf_counter() - t0 < k * 0.0002:
        time.sleep(0.0001)
"""


def _kill_child_writer(path: Path, kill_after_ticks: int, child: str = CHILD) -> tuple[int, int]:
    proc = subprocess.Popen([sys.executable, "-c", child.format(repo=str(REPO), path=str(path))],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and proc.poll() is None:
        if lines and int(lines[-1].split()[0]) >= kill_after_ticks:
            break
        time.sleep(0.01)
    assert proc.poll() is None, proc.stderr.read()
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    reader.join(10)
    handed, written = (int(x) for x in lines[-1].split())
    return handed, written


@pytest.mark.slow
@pytest.mark.parametrize("kill_after_ticks", [2500, 4321, 6007])
def test_a_killed_writer_process_loses_at_most_the_flush_period(tmp_path, kill_after_ticks):
    """SIGKILL a real writer process and recover its log.

    Reasoning: the child prints ``k w`` after handing tick k to write(); w is then the number
    of records the writer thread had given to the mcap Writer, i.e. ticks 0..w-1 (one record
    per tick, written in order). The recorder closes the open chunk (Writer.flush(), into the
    OS) as soon as a record is at least flush_period_s = 0.05 s of log time after the previous
    flush, so when tick w-1 had been written every tick up to (w-1) ms - 0.05 s - 1 tick was in
    a completed chunk in the OS, which a SIGKILL does not lose; the queue holds at most 40 ticks
    (40 ms), so against the last tick handed to write() at most 0.05 + 0.04 s + 2 ticks are lost:
    the issue's bound of 100 ms at 1 kHz. Ticks after the last printed line may also have been written; at
    most one tick beyond the printed k was handed over (the child prints after each write).
    The lag of the writer thread behind the loop (k - (w - 1)) is the queue's share of the loss.
    """
    broken = tmp_path / "killed.mcap"
    handed, written = _kill_child_writer(broken, kill_after_ticks)
    with pytest.raises(RunLogError, match="truncated"):
        RunLog.open(broken)
    fixed = tmp_path / "fixed.mcap"
    report = recover_log(broken, fixed)
    with RunLog.open(fixed) as log:
        blocks = log.records("/daq/accel")
        accel = log.accel()
    n = len(blocks)
    assert n == report.messages and n > 0
    # (i) every recovered block is intact and in order: ticks 0..n-1, exactly as written
    assert [b["first_sample_index"] for b in blocks] == [PER_BLOCK * k for k in range(n)]
    assert all(b == {"time_s": k / 1000, **_block(k)} for k, b in enumerate(blocks))
    assert [s for _, _, s, _ in _messages(fixed)] == list(range(1, n + 1))
    assert accel.gaps == 0 and accel.time_s[-1] == pytest.approx((n - 1) / 1000 + (PER_BLOCK - 1) / RATE_HZ)
    # (ii) the loss bound
    last_recovered_s = (n - 1) / 1000
    last_written_s = (written - 1) / 1000
    assert last_recovered_s >= last_written_s - 0.05 - 0.001 - 1e-9, (last_recovered_s, last_written_s, handed)
    assert last_recovered_s <= (handed + 1) / 1000 + 1e-9
    loss_s = handed / 1000 - last_recovered_s
    assert loss_s <= 0.1, (loss_s, handed, written)
    print(f"kill at tick {handed}: recovered up to {last_recovered_s:.3f} s, lost {loss_s * 1000:.0f} ms of "
          f"log time after the last handed record ({(handed - written + 1)} ticks still queued)")
    assert report.last_time_s == pytest.approx(last_recovered_s)


@pytest.mark.slow
def test_a_killed_rig_run_is_recovered_and_analysed(tmp_path):
    """SIGKILL the real ``rig run`` CLI mid-excitation; recover; RunLog and analyze_run cope."""
    broken = tmp_path / "run.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli.main", "run", "sine", "--case", "passive", "--duration", "60",
                             "--out", str(broken)], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 40
    while time.monotonic() < deadline and proc.poll() is None:
        if broken.exists() and broken.stat().st_size > 3_000_000:  # ~10 s of log: inside the excite phase
            break
        time.sleep(0.02)
    assert proc.poll() is None, proc.stderr.read().decode()
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    with pytest.raises(RunLogError, match=r"rebuild it with: rig recover .*run\.mcap --out FIXED\.mcap"):
        analyze_run(broken)
    fixed = tmp_path / "fixed.mcap"
    report = recover_log(broken, fixed)
    assert not report.finished and report.chunks > 20
    # nothing that reached the file is lost beyond the open chunk: the latest log time present in
    # the broken file's bytes is that of an incomplete chunk (its header holds its end time) if
    # there is one, else the last complete chunk's
    present_end_s = report.discarded_end_time_s if report.discarded_end_time_s is not None else report.last_time_s
    assert present_end_s - report.last_time_s <= 0.1 + 0.001 + 1e-9
    with RunLog.open(fixed) as log:
        assert log.summary() == {}  # a killed run wrote no /run/summary
        last = {t: log.topic_table(t)["time_s"][-1] for t in log.topics if t != "/phase"}
        assert {"/daq/accel", "/motor/command", "/motor/status", "/loop/timing"} <= set(last)
        assert max(last.values()) == pytest.approx(report.last_time_s)
        assert max(last.values()) - min(last.values()) <= 0.1  # every topic recovered up to the same time
        assert log.accel().gaps == 0
    meta = _metadata(fixed)
    assert meta["run"]["test"] == "sine" and "recorder" not in meta
    assert json.loads(json.dumps(meta[RECOVERY_METADATA_NAME]))["chunks_recovered"] == str(report.chunks)
    result = analyze_run(fixed)
    assert result.test == "sine" and result.n_cycles >= 2
    assert 6.5 <= result.window_s[0] < result.window_s[1] <= report.last_time_s  # excite starts at 6.5 s
    assert 0.2 < result.cba_gain < 1.0 and 0.5 < result.tda_gain < 1.5


@pytest.mark.slow
def test_a_recovered_drop_cut_before_it_settled_is_refused_not_misanalysed(tmp_path, capsys):
    """A drop log cut inside its record phase (before the body settled) and recovered: its
    release-to-settled window would silently shrink to what is left, so analyze refuses it in
    one line (a sine log cut the same way keeps its whole revolutions: see the test above)."""
    whole = tmp_path / "drop.mcap"
    assert main(["run", "drop", "--case", "fixed", "--out", str(whole)]) == 0
    capsys.readouterr()
    with RunLog.open(whole) as log:
        release_s = log.phase_span("release")[0]
    # cut where the log reaches 0.1 s after the release: inside the record phase
    data = whole.read_bytes()
    cut = tmp_path / "cut.mcap"
    for fraction in [i / 100 for i in range(40, 100)]:
        cut.write_bytes(data[: int(len(data) * fraction)])
        fixed = tmp_path / f"fixed-{fraction:.2f}.mcap"
        report = recover_log(cut, fixed)
        if report.last_time_s > release_s + 0.1:
            break
    assert release_s + 0.1 < report.last_time_s < release_s + 0.5
    with pytest.raises(RunLogError, match=r"ends .* into the 'record' phase of its 3 s: the run was cut short"):
        analyze_run(fixed)
    assert main(["analyze", str(fixed)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("rig: error:") and "cut short" in err and len(err.splitlines()) == 1


#: A config for the kill test on a loaded machine: the supervisor only indicates a late loop, a
#: DAQ gap or a stale status instead of stopping the run (the test is about the log; the
#: realtime loop's own figures are rig bench's), and latches nothing.
LOADED_MACHINE_CONFIG = """\
safety:
  latch_faults: false
  limits:
    loop_lateness_s:
      hard_action: indicate
  loop:
    overrun_action: indicate
  daq:
    gap_action: indicate
    overrun_action: indicate
  devices:
    stale_action: indicate
"""


def _first_chunk_end(path: Path) -> int | None:
    """The file offset just after the first complete chunk record of a log being written, or
    None while it holds none (the header and metadata alone: under load the poll can see the
    file before the recorder's first flush, and the header's growth is not a chunk)."""
    data = path.read_bytes()
    pos = len(MCAP_MAGIC)
    while pos + RECORD_HEAD.size <= len(data):
        opcode, length = RECORD_HEAD.unpack_from(data, pos)
        end = pos + RECORD_HEAD.size + length
        if end > len(data):
            return None
        if opcode == OP_CHUNK:
            return end
        pos = end
    return None


def _kill_realtime_run(tmp_path: Path, grown_bytes: int, then_s: float) -> tuple[float, Path]:
    """Start ``rig run sine --case passive --realtime`` on the CLI path, wait (polling the file)
    until its log holds a first chunk and has then grown beyond it by `grown_bytes` (0: the
    flush's next chunk), then `then_s` more
    (the moment of the kill inside a chunk's 50 ms: a growth is a chunk just written), SIGKILL
    it; returns the Unix time of the kill and the log's path."""
    config = tmp_path / "loaded.yaml"
    config.write_text(LOADED_MACHINE_CONFIG)
    broken = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli.main", "run", "sine", "--case", "passive", "--realtime",
                             "--config", str(config), "--out", str(broken)],
                            cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        size0 = None
        while time.monotonic() < deadline and proc.poll() is None:
            if broken.exists():
                if size0 is None:
                    size0 = _first_chunk_end(broken)  # the first flush's first chunk is on disk
                if size0 is not None and broken.stat().st_size > size0 + grown_bytes:
                    break
            time.sleep(0.005)
        time.sleep(then_s)  # where the kill falls against the chunk boundaries, not a wait for anything
        assert proc.poll() is None, proc.stderr.read().decode()
        kill_s = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    return kill_s, broken


@pytest.mark.slow
@pytest.mark.parametrize("grown_bytes, then_s", [(0, 0.045), (400_000, 0.02)])
def test_a_killed_realtime_run_loses_at_most_100_ms(tmp_path, grown_bytes, then_s):
    """Issue 12 goal 6: SIGKILL a real ``rig run ... --realtime`` (just before its second chunk
    closes, and about a second later inside a chunk) and recover its log: what is lost is at
    most 100 ms.

    What is asserted: the loss is the time from the kill back to when the loop produced the
    last recovered tick, on the wall clock. When the tick was produced is known from the log
    itself: ``/loop/clock`` gives the Unix time at which the loop published every 100th tick,
    and ``/loop/timing`` each tick's deadline and lateness, so tick k ran at
    ``wall(a) + (k - a) * period + lateness(k) - lateness(a)`` after the latest anchor a <= k.
    On a loaded 2-core machine the loop itself may run slower than real time (its lateness
    grows); the loss is then counted as the loop's own output that is missing: the wall-clock
    loss times the loop's measured rate (ticks per wall second over its last recovered second,
    at most the control rate), in log time. On an idle machine the two figures are the same.
    """
    kill_s, broken = _kill_realtime_run(tmp_path, grown_bytes, then_s)
    fixed = tmp_path / "fixed.mcap"
    report = recover_log(broken, fixed)
    assert not report.finished
    with RunLog.open(fixed) as log:
        timing = log.topic_table("/loop/timing", ["tick", "lateness_s"])
        clock = log.topic_table("/loop/clock", ["tick", "wall_time_ns"])
        period_s = 1.0 / float(log.metadata["control_rate_hz"])
    ticks, lateness_s = timing["tick"].astype(int), timing["lateness_s"]
    assert len(ticks) > 0 and list(ticks) == list(range(len(ticks)))  # every tick up to the last, once
    assert len(clock["tick"]) > 0 and clock["tick"][0] == 0

    def ran_at_s(k: int) -> float:
        a = int(clock["tick"][clock["tick"] <= k][-1])
        wall_a_s = int(clock["wall_time_ns"][clock["tick"] <= k][-1]) / 1e9
        return wall_a_s + (k - a) * period_s + lateness_s[k] - lateness_s[a]

    last = int(ticks[-1])
    wall_loss_s = kill_s - ran_at_s(last)
    first = max(0, last - int(round(1.0 / period_s)))
    rate_ticks_per_s = (last - first) / (ran_at_s(last) - ran_at_s(first)) if last > first else 1.0 / period_s
    loop_share = min(1.0, rate_ticks_per_s * period_s)
    loss_s = wall_loss_s * loop_share
    print(f"killed after tick {last}: {wall_loss_s * 1e3:.1f} ms of wall time since it ran, the loop at "
          f"{loop_share:.2f}x real time: {loss_s * 1e3:.1f} ms of the loop's output lost")
    assert wall_loss_s > -0.005  # the last recovered tick ran before the kill (5 ms: the clocks' reading)
    assert loss_s <= 0.1, (loss_s, wall_loss_s, loop_share, last)
