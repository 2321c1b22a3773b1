"""The run log's writer process (``RunRecorder(writer="process")``, ``log.writer``): the same file
as the writer thread, its errors in one line, its end with the run, and a killed parent's log."""

from __future__ import annotations

import collections
import dataclasses
import datetime
import enum
import json
import os
import resource
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from rig.config import load_config
from rig.errors import RunLogError
from rig.log import writer_process
from rig.log.reader import RunLog
from rig.log.recorder import RunRecorder
from rig.log.recover import recover_log
from rig.studies.bench_log import recorder_cost
from tests.log.test_recorder import CONFIG, META, START_NS, _write_all_topics
from tests.log.test_recover import CHILD, PER_BLOCK, _block, _kill_child_writer



def _gone(pid: int) -> bool:
    """True when process `pid` has ended (exited, or a zombie waiting for its reaper)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True


def test_the_writer_process_writes_the_writer_threads_file_byte_for_byte(tmp_path):
    """Every channel, schema, chunk, the summary's and metadata's counters: the same bytes."""
    # a queue of one record: the largest depth (in the summary and the metadata) is 1 for both
    one = {"queue_size": 1, "on_full": "block"}
    thread = _write_all_topics(tmp_path / "thread.mcap", ticks=40, writer="thread", **one)
    process = _write_all_topics(tmp_path / "process.mcap", ticks=40, writer="process", **one)
    assert (tmp_path / "thread.mcap").read_bytes() == (tmp_path / "process.mcap").read_bytes()
    assert process.stats() == thread.stats() and process.written_count > 40 * 7
    assert process.child_cpu_s > 0 and thread.child_cpu_s is None
    assert _gone(process.writer_pid)  # the child never outlives the recorder's close
    # records orjson writes but marshal refuses, and one neither can: the same bytes again
    # (the summary's and the metadata's encode_errors and dropped_records included)
    with pytest.warns(RuntimeWarning, match="1 record"):
        thread = _unusual_records(tmp_path / "thread_odd.mcap", "thread")
    with pytest.warns(RuntimeWarning, match="1 record"):
        process = _unusual_records(tmp_path / "process_odd.mcap", "process")
    assert (tmp_path / "thread_odd.mcap").read_bytes() == (tmp_path / "process_odd.mcap").read_bytes()
    assert process.stats() == thread.stats() and process.written_count == 7 and process.encode_errors == 1
    assert process.first_encode_error == thread.first_encode_error
    with RunLog.open(tmp_path / "process_odd.mcap") as log:
        summary = log.records("/run/summary")[0]
        assert summary["recorder"]["encode_errors"] == 1 and summary["when"] == "2026-01-01T00:00:00"
        assert log.records("/motor/status")[0]["state"] == "run" and log.records("/phase")[0]["mode"] == 1


class _Mode(enum.IntEnum):
    SWEEP = 1


class _State(str, enum.Enum):
    RUN = "run"


class _Record(dict):
    pass


@dataclasses.dataclass
class _Gain:
    kp: float
    state: _State


def _unusual_records(path, writer):
    """An IntEnum, a str enum, a plain Enum's value, a dict subclass, an OrderedDict, a datetime
    and a dataclass, on a JSON channel, a binary status channel and the summary; a function."""
    with RunRecorder(path, START_NS, META, CONFIG, writer=writer, queue_size=1, on_full="block") as rec:
        rec.write("/phase", 0.001, {"name": "excite", "mode": _Mode.SWEEP})
        rec.write("/phase", 0.002, _Record(time_s=0.002, name=_State.RUN))
        rec.write("/phase", 0.003, collections.OrderedDict(time_s=0.003, name="x", gain=_Gain(0.5, _State.RUN)))
        rec.write("/phase", 0.004, {"time_s": 0.004, "name": "y", "event": print})  # neither: an encode error
        for k, state in enumerate((_State.RUN, "run", _State.RUN)):
            rec.write("/motor/status", 0.001 * k, {"time_s": 0.001 * k, "crank_angle_rad": 0.1, "crank_speed_rad_s": 1.0,
                                                   "current_a": 0.5, "state": state, "fault_code": _Mode.SWEEP,
                                                   "counter": k, "age_s": 0.0})
        rec.write("/run/summary", 0.01, {"result": "pass", "when": datetime.datetime(2026, 1, 1), "mode": _Mode.SWEEP})
    return rec


def _odd_records(path, writer):
    """Records with numpy values (which marshal would write as raw bytes) and one that can be
    neither packed nor encoded."""
    with RunRecorder(path, START_NS, META, CONFIG, writer=writer) as rec:
        for k in range(30):
            rec.write("/loop/timing", k / 1000, {"tick": np.int64(k), "lateness_s": np.float64(k * 1e-6),
                                                 "overrun": np.bool_(k == 3)})
            t = k / 1000  # a JSON channel whose records carry their time (JSON text from the feeder) ...
            rec.write("/strut/status", t, {"time_s": t, "position_m": np.float64(0.1 + k), "velocity_mps": float("nan"),
                                           "force_n": np.float32(1.5), "state": "locked", "fault_code": 0,
                                           "counter": k % 16, "age_s": 0.0})
            block = np.arange(15, dtype=np.float64).reshape(3, 5) + k  # ... and DAQ blocks of numpy rows
            block[1, 2] = np.nan
            rec.write("/daq/accel", t, {"time_s": t, "first_sample_index": 5 * k, "sample_rate_hz": 5000.0,
                                        "overrun": False, "body_accel_g": block[0], "wheel_accel_g": block[1],
                                        "road_accel_g": list(block[2])})
            if k == 10:
                rec.write("/phase", k / 1000, {"name": "excite", "event": lambda: None})
    return rec


def test_numpy_values_are_written_as_by_the_thread_and_a_bad_record_is_counted(tmp_path):
    with pytest.warns(RuntimeWarning, match="could not be encoded"):
        thread = _odd_records(tmp_path / "thread.mcap", "thread")
    with pytest.warns(RuntimeWarning, match="could not be encoded"):
        process = _odd_records(tmp_path / "process.mcap", "process")
    assert thread.encode_errors == process.encode_errors == 1 and process.dropped_count == 1
    with RunLog.open(tmp_path / "thread.mcap") as a, RunLog.open(tmp_path / "process.mcap") as b:
        assert a.records("/loop/timing") == b.records("/loop/timing") and len(a.records("/loop/timing")) == 30
        assert a.records("/strut/status") == b.records("/strut/status") and len(b.records("/strut/status")) == 30
        np.testing.assert_array_equal(a.accel().wheel_accel_g, b.accel().wheel_accel_g)
        assert np.isnan(b.accel().wheel_accel_g[2]) and len(b.accel().time_s) == 150
        assert "/phase" not in b.topics


def test_a_full_disk_in_the_writer_process_is_one_run_log_error(tmp_path):
    """The child inherits a 64 KiB file-size limit (EFBIG, as a full disk's ENOSPC): the error
    reaches the caller as ``error`` during the run and one RunLogError line at close."""
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, hard))
    try:
        rec = RunRecorder(tmp_path / "full.mcap", START_NS, META, CONFIG, writer="process")
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    deadline = time.monotonic() + 60
    k = 0
    while rec.error is None and time.monotonic() < deadline:
        rec.write("/daq/accel", k / 1000, {"time_s": k / 1000, **_block(k)})
        k += 1
        if k % 100 == 0:
            time.sleep(0.001)
    assert rec.error is not None and "too large" in str(rec.error)
    assert rec.write("/loop/timing", 1.0, {"tick": 1}) is False  # refused once failed
    with pytest.raises(RunLogError, match=r"full\.mcap: writing the run log failed: .*too large") as info:
        rec.close()
    assert "\n" not in str(info.value)
    assert _gone(rec.writer_pid)


def test_a_file_the_child_cannot_set_up_is_refused_at_start(tmp_path):
    fds, threads = len(os.listdir("/proc/self/fd")), threading.active_count()
    with pytest.raises(RunLogError, match=r"cannot write the run log: .*No space left"):
        RunRecorder("/dev/full", START_NS, META, CONFIG, writer="process")
    assert len(os.listdir("/proc/self/fd")) == fds and threading.active_count() == threads  # no pipe, no listener left


def test_a_child_that_cannot_start_says_why_in_one_line_without_a_traceback():
    child = subprocess.run([sys.executable, "-c", writer_process._CHILD, writer_process._ROOT, "not-a-descriptor"],
                           stdin=subprocess.DEVNULL, capture_output=True, timeout=120)
    assert child.returncode == 1 and child.stderr == b""
    word, _, reason = child.stdout.decode().rstrip("\n").partition(" ")
    assert word == "error" and "\n" not in reason
    assert json.loads(reason).startswith("the writer process cannot start: ValueError: invalid literal")


def test_close_kills_a_child_that_stopped_reading_and_counts_every_record(tmp_path, monkeypatch):
    """SIGSTOP the child and fill its pipe: close still returns (it waits END_TIMEOUT_S for the
    feeder, then kills the child), with one error line, and every record is written or dropped."""
    monkeypatch.setattr(writer_process, "END_TIMEOUT_S", 1.0)
    rec = RunRecorder(tmp_path / "stopped.mcap", START_NS, META, CONFIG, writer="process")
    os.kill(rec.writer_pid, signal.SIGSTOP)
    try:
        n = 4000  # 4 MB of distinct text: more than the pipe holds (1 MiB), so the feeder waits in its write
        assert all(rec.write("/loop/timing", k / 1000, {"tick": k, "pad": f"{k}" + "x" * 1000}) for k in range(n))
        errors = []

        def close():
            try:
                rec.close()
            except RunLogError as e:
                errors.append(str(e))

        closing = threading.Thread(target=close, daemon=True)
        closing.start()
        closing.join(120)  # a generous bound: without the kill, close never returns
        assert not closing.is_alive(), "close() hangs on a child that stopped reading"
    finally:
        if not _gone(rec.writer_pid):
            os.kill(rec.writer_pid, signal.SIGKILL)
    assert len(errors) == 1 and "did not take the log within 1 s" in errors[0] and "\n" not in errors[0]
    assert _gone(rec.writer_pid)
    stats = rec.stats()
    assert stats["written_records"] + stats["dropped_records"] == n and stats["dropped_records"] > 0


def test_after_the_child_died_the_counts_are_what_it_reported_and_what_was_lost(tmp_path):
    """The child writes and reports (at its chunk flushes), then is killed: the records it
    reported are counted written, every other one (the pipe, the frame in hand, the queue) dropped."""
    rec = RunRecorder(tmp_path / "died.mcap", START_NS, META, CONFIG, writer="process", flush_period_s=0.01)
    n = 0
    deadline = time.monotonic() + 60
    while rec._process.progress["written_records"] == 0 and time.monotonic() < deadline:
        rec.write("/loop/timing", n / 1000, {"tick": n})
        n += 1
        if n % 50 == 0:
            time.sleep(0.001)
    reported = rec._process.progress["written_records"]
    assert reported > 0
    os.kill(rec.writer_pid, signal.SIGKILL)
    deadline = time.monotonic() + 60
    while rec.error is None and time.monotonic() < deadline:  # the feeder's next write fails
        n += rec.write("/loop/timing", n / 1000, {"tick": n})
        time.sleep(0.001)
    n += sum(rec.write("/loop/timing", (n + k) / 1000, {"tick": n + k}) is False for k in range(10))  # refused, counted
    with pytest.raises(RunLogError, match="ended unexpectedly"):
        rec.close()
    stats = rec.stats()
    assert stats["written_records"] >= reported and stats["written_records"] + stats["dropped_records"] == n


def test_the_config_key_selects_the_writer_by_clock():
    assert load_config().log.writer == "auto"
    assert load_config().log.writer_for(wall_clock=True) == "process"
    assert load_config().log.writer_for(wall_clock=False) == "thread"
    assert load_config(overrides={"log": {"writer": "process"}}).log.writer_for(wall_clock=False) == "process"
    assert load_config(overrides={"log": {"writer": "thread"}}).log.writer_for(wall_clock=True) == "thread"
    with pytest.raises(ValueError, match="log.writer"):
        load_config(overrides={"log": {"writer": "fork"}})
    with pytest.raises(ValueError, match="writer must be"):
        RunRecorder(os.devnull, 0, {}, "", writer="fork")


def test_the_recorder_benchmark_counts_the_writer_processs_cpu(tmp_path):
    figures = recorder_cost(tmp_path, n_ticks=200, writer="process")
    assert figures["writer"] == "process" and figures["dropped_records"] == 0
    assert figures["records"] == 200 * 6 + 100 + 40
    assert 0 < figures["child_us"] < figures["total_us"] and figures["total_us"] > figures["loop_us"] + figures["child_us"]


#: A parent feeding a process writer as the kill test of tests/log/test_recover.py feeds the
#: thread (one /daq/accel block per ms of log time, at 5x real time), printing "k pid" after each write.
PARENT = CHILD.replace('on_full="block")', 'on_full="block", writer="process")').replace("{{rec.written_count}}",
                                                                                       "{{rec.writer_pid}}")


@pytest.mark.slow
def test_a_killed_parent_leaves_every_record_the_pipe_held_for_recovery(tmp_path):
    """SIGKILL the recorder's process: its writer child reads the pipe to its end, closes its
    chunks and exits; the log recovers up to the records still in the parent's hands behind the
    last one handed over: its queue (at most 40) and the frame its feeder was packing (at most
    what the queue held, 40): at most 81 ms of log time, on any load."""
    assert PARENT != CHILD and "writer_pid" in PARENT
    broken = tmp_path / "killed.mcap"
    handed, child_pid = _kill_child_writer(broken, 3000, PARENT)
    deadline = time.monotonic() + 60
    while not _gone(child_pid) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert _gone(child_pid), "the writer process outlived its parent"
    with pytest.raises(RunLogError, match="truncated"):
        RunLog.open(broken)
    fixed = tmp_path / "fixed.mcap"
    report = recover_log(broken, fixed)
    assert not report.finished
    with RunLog.open(fixed) as log:
        blocks = log.records("/daq/accel")
    n = len(blocks)
    assert [b["first_sample_index"] for b in blocks] == [PER_BLOCK * k for k in range(n)]
    assert all(b == {"time_s": k / 1000, **_block(k)} for k, b in enumerate(blocks))
    assert handed - (n - 1) <= 81, (handed, n)  # only what the parent still held was lost
    assert n - 1 <= handed + 1
