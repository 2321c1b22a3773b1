"""Benchmarks of the run log (``rig bench --log``): the recorder's whole cost per control tick,
and the analysis of an engine-written log extrapolated to one hour (docs/benchmarks.md).

Each function returns plain figures (dict) beside their goals; nothing here asserts a time.
"""

from __future__ import annotations

import gc
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from rig.log.reader import RunLog
from rig.log.recorder import RIG_LOG_VERSION, RunRecorder
from rig.log.topics import CAN_FRAMES, DAQ_ACCEL, LOOP_TIMING, MOTOR_COMMAND, MOTOR_STATUS, STRUT_COMMAND, STRUT_DRIVE, STRUT_STATUS
from rig.run.runner import RECORDER_QUEUE_RECORDS

LOOP_GOAL_US = 15.0
"""Goal: the loop thread's part of a tick's records (building them and handing them over), us."""
TOTAL_GOAL_US = 40.0
"""Goal: all CPU a tick's records cost, wherever it runs (building, encoding, compression, writing), us."""
ANALYSIS_HOUR_GOAL_S = 5.0
"""Goal: ``rig analyze`` of a one-hour engine log, s."""


def _engine_tick(tick: int, period_s: float, accel_g: np.ndarray, publish) -> None:
    """Build and publish one tick's records the way rig/run/engine.py does (dict literals, one
    ``tolist`` per DAQ channel, the frame list), so the loop-thread figure includes building."""
    t = tick * period_s
    record = {"time_s": t, "first_sample_index": tick * accel_g.shape[1], "sample_rate_hz": 5000.0, "overrun": False}
    for key, row in zip(("body_accel_g", "wheel_accel_g", "road_accel_g"), accel_g):
        record[key] = row.tolist()
    publish(DAQ_ACCEL, t, record)
    if tick % 2 == 0:
        publish(MOTOR_STATUS, t, {"time_s": t, "crank_angle_rad": (t * 12.566) % (2 * math.pi), "crank_speed_rad_s": 12.566,
                                  "current_a": 0.41, "state": "enabled", "fault_code": 0, "counter": tick % 16, "age_s": 0.0004})
    publish(STRUT_STATUS, t, {"time_s": t, "position_m": 0.0612 + 1e-4 * math.sin(t), "velocity_mps": 1e-3 * math.cos(t),
                              "force_n": 3.2, "state": "released", "fault_code": 0, "counter": tick % 16, "age_s": 0.0002})
    if tick % 5 == 0:
        publish(STRUT_DRIVE, t, {"time_s": t, "current_a": 0.0, "counter": tick % 16, "age_s": 0.0003})
    publish(MOTOR_COMMAND, t, {"time_s": t, "mode": "torque", "torque_nm": 1.0})
    publish(STRUT_COMMAND, t, {"time_s": t, "mode": "release", "position_m": math.nan})
    frames = ((t, 0x181, b"\x0a\x1b\x2c\x3d\x4e\x5f\x60\x71", "rx"), (t, 0x182, b"\x0a\x1b\x2c\x3d\x4e\x5f\x60\x71", "rx"),
              (t, 0x201, b"\x0a\x1b\x2c\x3d\x4e\x5f", "tx"), (t, 0x202, b"\x0a\x1b\x2c\x3d\x4e\x5f", "tx"))
    publish(CAN_FRAMES, t, {"time_s": t, "frames": [{"time_s": ft, "id": fid, "data": data.hex(), "dir": d}
                                                    for ft, fid, data, d in frames]})
    publish(LOOP_TIMING, t, {"time_s": t, "tick": tick, "lateness_s": 1.2e-5, "compute_s": 3.1e-4, "overrun": False})


def recorder_cost(workdir: str | os.PathLike, n_ticks: int = 20_000, version: str = RIG_LOG_VERSION,
                  queue_size: int = RECORDER_QUEUE_RECORDS, writer: str = "thread") -> dict:
    """The recorder's whole CPU cost per 1 kHz control tick of the engine's records.

    The ticks are written back to back (not paced: pacing would burn CPU in a spin) into a
    recorder set up as ``rig run`` sets it up on the virtual clock (a queue of
    ``RECORDER_QUEUE_RECORDS`` records, the loop waiting for room), then the recorder is
    closed. (With an unbounded queue the records of thousands of ticks wait at once and the
    garbage collector's passes over them, not the recorder, dominate the loop thread's figure.) ``loop_us``: CPU of the calling thread per tick (building the records
    and ``RunRecorder.write``); ``total_us``: CPU of the whole process per tick until the file is
    finished (the writer thread's JSON, protobuf, MCAP records, zstd and CRC-32 included), plus,
    with ``writer="process"``, the writer process's whole CPU (its start-up included).

    Parameters
    ----------
    workdir : path
        A folder for the log (deleted afterwards).
    n_ticks : int
        Ticks to write.
    version : str
        The log format version to write.
    queue_size : int
        The recorder's queue, records (default: the runs' ``RECORDER_QUEUE_RECORDS``).
    writer : {"thread", "process"}
        Where the recorder encodes and writes (``RunRecorder(writer=...)``).

    Returns
    -------
    dict
        ``loop_us``, ``total_us``, ``writer_us`` (the difference), ``child_us`` (the writer
        process's share of ``total_us``, 0 for the thread), ``child_start_s`` (the writer
        process's CPU until ready, s) and ``total_without_start_us``, goals, ``ticks``, ``records``,
        ``bytes`` and ``dropped_records``.
    """
    path = Path(workdir) / f"recorder-v{version}.mcap"
    rng = np.random.default_rng(0)
    blocks = rng.standard_normal((64, 3, 5)) * 0.1
    gc.collect()
    cpu0, thread0 = time.process_time(), time.thread_time()
    rec = RunRecorder(path, time.time_ns(), {"test": "bench"}, "bench: true\n", on_full="block", queue_size=queue_size,
                      rig_log_version=version, writer=writer)
    write = rec.write
    for tick in range(n_ticks):
        _engine_tick(tick, 1e-3, blocks[tick % 64], write)
    loop_s = time.thread_time() - thread0
    rec.close()
    child_s = rec.child_cpu_s or 0.0
    total_s = time.process_time() - cpu0 + child_s
    size = path.stat().st_size
    path.unlink()
    loop_us, total_us = loop_s / n_ticks * 1e6, total_s / n_ticks * 1e6
    start_s = rec.child_start_cpu_s or 0.0
    return {"version": version, "writer": writer, "child_us": child_s / n_ticks * 1e6,
            "child_start_s": start_s, "total_without_start_us": (total_s - start_s) / n_ticks * 1e6, "ticks": n_ticks, "records": rec.written_count, "bytes": size,
            "loop_us": loop_us, "loop_goal_us": LOOP_GOAL_US, "total_us": total_us, "total_goal_us": TOTAL_GOAL_US,
            "writer_us": total_us - loop_us, "dropped_records": rec.dropped_count, "queue_size": queue_size,
            "max_queue_depth": rec.max_queue_depth}


_ANALYZE_CHILD = r"""
import json, resource, sys, time
from rig.analysis.rig_tests import analyze_run
rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
r = analyze_run(sys.argv[1])
t1 = time.perf_counter()
print(json.dumps({"analyze_s": t1 - t0, "n_samples": r.n_samples, "maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                  "rss_before_kib": rss0}))
"""


def analysis_of_engine_log(path: str | os.PathLike) -> dict:
    """Time and peak memory of ``analyze_run`` on an engine-written log, in a fresh interpreter.

    Returns
    -------
    dict
        ``analyze_s``, ``log_s`` (the log's length, from its accel samples), ``per_minute_s``,
        ``hour_s`` (proportional extrapolation), ``arrays_mib`` (time + channels, float64),
        ``peak_mib`` (peak RSS growth during the analysis) and ``peak_over_arrays``.
    """
    root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ, PYTHONPATH=root + (os.pathsep + os.environ["PYTHONPATH"] if os.environ.get("PYTHONPATH") else ""))
    out = subprocess.run([sys.executable, "-c", _ANALYZE_CHILD, str(path)], capture_output=True, text=True, env=env,
                         timeout=3600)
    if out.returncode != 0:
        raise RuntimeError(f"analysis subprocess failed: {out.stderr.strip()[-2000:]}")
    child = json.loads(out.stdout.strip().splitlines()[-1])
    with RunLog.open(path) as log:
        accel = log.accel()
        log_s = float(len(accel)) / accel.sample_rate_hz
        arrays_mib = (len(accel) * 8 * (1 + len(accel.channels))) / 2**20
    per_min = child["analyze_s"] / (log_s / 60.0)
    peak_mib = (child["maxrss_kib"] - child["rss_before_kib"]) / 1024.0
    return {"analyze_s": child["analyze_s"], "log_s": log_s, "per_minute_s": per_min, "hour_s": per_min * 60.0,
            "hour_goal_s": ANALYSIS_HOUR_GOAL_S, "arrays_mib": arrays_mib, "peak_mib": peak_mib,
            "peak_over_arrays": peak_mib / arrays_mib if arrays_mib else float("nan")}


def bench_result(ctx, make_result):
    """``rig bench --only recorder-cpu``: :func:`recorder_cost` of version 3 as a benchmark result,
    with the writer process (``log.writer: process``, what wall-clock runs use) as the figure and
    the writer thread (virtual-clock runs) beside it in the note and ``details["thread"]``.

    Parameters
    ----------
    ctx : rig.studies.bench._Context
        The benchmark context (``workdir``, ``quick``).
    make_result : callable
        ``rig.studies.bench._result`` (passed in: this module does not import the bench).
    """
    n_ticks = 5_000 if ctx.quick else 20_000
    thread = recorder_cost(ctx.workdir, n_ticks=n_ticks, writer="thread")
    figures = recorder_cost(ctx.workdir, n_ticks=n_ticks, writer="process")
    figures["thread"] = thread
    note = (f"{figures['ticks']} ticks of the engine's records, back to back; writer process: loop thread "
            f"{figures['loop_us']:.1f} us (goal {LOOP_GOAL_US:g}), the loop's process in all "
            f"{figures['total_us'] - figures['child_us']:.1f} us, the child {figures['child_us']:.1f} us "
            f"({figures['child_start_s'] * 1e3:.0f} ms of it its start), all CPU {figures['total_us']:.1f} us per tick "
            f"(goal {TOTAL_GOAL_US:g}; {figures['total_without_start_us']:.1f} us without the child's start); "
            f"writer thread: loop thread {thread['loop_us']:.1f} us, all {thread['total_us']:.1f} us; queue "
            f"{figures['queue_size']} records as in a virtual-clock run; "
            f"{figures['dropped_records'] + thread['dropped_records']} dropped")
    return make_result("recorder-cpu", "recorder's whole CPU per tick, writer process (build, write, pack, encode, compress)",
                       figures["total_us"], "us", "<=", TOTAL_GOAL_US, note, ctx.quick, figures)


def main(argv=None) -> int:
    """``python -m rig.studies.bench_log [LOG.mcap ...]``: print the recorder figures (v1 and v2)
    and, for each log given, its analysis figures, one JSON object a line."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        for version in ("1", RIG_LOG_VERSION):
            print(json.dumps(recorder_cost(tmp, version=version)))
        print(json.dumps(recorder_cost(tmp, writer="process")))
        print(json.dumps(recorder_cost(tmp, queue_size=1_000_000)))  # unbounded: the GC's passes over the backlog
    for path in (argv if argv is not None else sys.argv[1:]):
        print(json.dumps({"log": path, **analysis_of_engine_log(path)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
