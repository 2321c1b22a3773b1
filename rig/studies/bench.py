"""Benchmarks of issue 6: measured on the machine they run on, printed next to their goals.

``python -m rig.bench [--only NAME ...] [--quick] [--json FILE]`` (and ``rig bench`` once the
CLI wires :func:`add_bench_parser` / :func:`cmd_bench`). The figures, the machine they were
measured on and what limits the missed goals are in docs/benchmarks.md.

The benchmarks (names for ``--only``):

``plant``
    Simulated seconds per wall second of :class:`sim_backend.plant.RigPlant` stepped at its
    integration rate (one ``step`` per substep, as the simulated rig does), crank running.
``full-stack``
    :func:`rig.run.runner.run_experiment` of a sine test on the simulated backend at the
    configured control rate (CAN frames through drivers and simulated ECUs, DAQ blocks,
    controller, supervisor, recorder writing a real MCAP file in a temporary folder).
``loop``
    The loop thread's own work per tick on the hardware path (issue 12, goal 1): the engine
    driven from the full-stack run's received frames and DAQ blocks replayed at the driver
    boundary (:mod:`rig.studies.replay`), no plant, no ECUs; p50 and p99 of the thread's CPU
    time per tick (records handed to a real recorder included).
``realtime``
    The same stack paced to the wall clock (``sim.realtime: true``): loop lateness
    percentiles and overruns from the run's ``/run/summary`` (60 s, 5 s with ``--quick``),
    beside a bare pacer (:class:`rig.run.backends.WallPacer` with no work) measured just before.
``recorder``
    Time the loop thread spends in :meth:`rig.log.recorder.RunRecorder.write` per control tick
    for the records the engine writes in a tick, paced at the control rate so the writer
    thread runs between ticks as it does in a run.
``analysis``
    :func:`rig.analysis.rig_tests.analyze_run` on synthetic sine-test logs of the engine's layout
    (1 kHz ticks, 5 kHz DAQ blocks), each analysed in a fresh subprocess for its peak RSS;
    time and memory extrapolated linearly to one hour from two lengths.
``can``
    Worst-case bus load of the control loop at the configured bit rate, counted from a
    simulated run's ``/can/frames``: the frames from tick 0 on, each at its own length with
    worst-case bit stuffing, busiest 0.1 s window and mean; the set-up's frames apart
    (:func:`can_load_from_log`).
``sweep``
    Runs per second of a parameter sweep: not available until the sweep engine exists.
``live``
    What ``rig run --live`` adds per tick: the loop thread's CPU and the whole process's
    (sender and server threads), with and without the live view, interleaved
    (:mod:`rig.studies.bench_live`).

Benchmarks never assert: a missed goal is a figure with the factor by which it is missed.
The wall clock is read here on purpose (this module measures it); nothing here runs inside
the simulated path.
"""

from __future__ import annotations

import argparse
import functools
import gc
import importlib.metadata
import importlib.util
import json
import math
import os
import platform
import resource
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from rig.config import load_config
from rig.errors import RigError
from rig.log.reader import RunLog
from rig.log.recorder import RunRecorder
from rig.log.topics import (CAN_FRAMES, DAQ_ACCEL, LOOP_TIMING, MOTOR_COMMAND, MOTOR_STATUS, PHASE, RUN_SUMMARY,
                            SAFETY_EVENT, STRUT_COMMAND, STRUT_DRIVE, STRUT_STATUS)
from rig.run.backends import WallPacer, load_backend_class
from rig.run.registry import load_target
from rig.run.runner import git_revision, run_experiment
from rig.studies import bench_live, bench_log
from rig.studies.frequency_response import run_sweep_point
from rig.studies.replay import replay_run
from rig.studies.sweep import benchmark_sweep_scaling

#: Order in which the benchmarks run and are printed.
BENCHMARK_NAMES = ("plant", "full-stack", "loop", "realtime", "recorder", "recorder-cpu", "analysis", "can",
                   "sweep", "live")

#: The command line that reproduces a benchmark (``--quick`` appended when it was quick).
_BASE_COMMAND = "python -m rig.bench --only {name}"

_PACKAGES = ("numpy", "scipy", "python-can", "cantools", "mcap", "orjson", "zstandard", "pydantic",
             "PyYAML", "quarter-car-rig")


@dataclass
class BenchResult:
    """One measured figure and its goal.

    Attributes
    ----------
    name : str
        Benchmark name (one of :data:`BENCHMARK_NAMES`).
    title : str
        What is measured, one line.
    value : float or None
        The figure, in `unit`; None if the benchmark is not available.
    unit : str
        Unit of `value` and `goal_value` (e.g. ``"x real time"``, ``"us"``, ``"%"``).
    goal : str
        The goal as text, e.g. ``">= 500 x real time"``.
    goal_op : str
        ``">="``, ``"<="`` or ``"<"``.
    goal_value : float
        The goal's bound, in `unit`.
    met : bool
        True if `value` meets the goal (False if missed or not available).
    note : str
        How it was measured, and for a missed goal by how much.
    command : str
        The command that reproduces this figure.
    available : bool
        False when the thing to measure does not exist yet (no figure).
    details : dict
        Further figures (JSON-ready), e.g. percentiles, sizes, counts.
    """

    name: str
    title: str
    value: float | None
    unit: str
    goal: str
    goal_op: str
    goal_value: float
    met: bool
    note: str
    command: str
    available: bool = True
    details: dict = field(default_factory=dict)

    @property
    def margin(self) -> str:
        """``"MET (...)"``, ``"MISSED by ...x"`` or ``"NOT AVAILABLE"``."""
        if not self.available or self.value is None:
            return "NOT AVAILABLE"
        v, g = float(self.value), float(self.goal_value)
        if self.goal_op == ">=":
            factor = g / v if v > 0 else math.inf
        else:
            factor = v / g if g > 0 else math.inf
        if self.met:
            return f"MET ({1 / factor:.2f}x margin)" if factor > 0 else "MET"
        return f"MISSED by {factor:.2f}x"

    def to_dict(self) -> dict:
        """The result as a JSON-ready dict (the attributes and ``margin``)."""
        d = asdict(self)
        d["margin"] = self.margin
        return d


def _result(name, title, value, unit, goal_op, goal_value, note, quick, details=None) -> BenchResult:
    if goal_op == ">=":
        met = value >= goal_value
    elif goal_op == "<=":
        met = value <= goal_value
    elif goal_op == "<":
        met = value < goal_value
    else:  # pragma: no cover - programming error
        raise ValueError(goal_op)
    return BenchResult(name=name, title=title, value=float(value), unit=unit,
                       goal=f"{goal_op} {goal_value:g} {unit}", goal_op=goal_op,
                       goal_value=float(goal_value), met=bool(met), note=note,
                       command=_command(name, quick), details=details or {})


def _command(name: str, quick: bool) -> str:
    return _BASE_COMMAND.format(name=name) + (" --quick" if quick else "")


# -- the machine -----------------------------------------------------------------------------

def machine_info() -> dict:
    """The machine the benchmarks run on.

    Returns
    -------
    dict
        ``nproc`` (CPUs usable by this process), ``cpu_count``, ``cpu_model`` (from
        /proc/cpuinfo), ``python``, ``platform``, ``load_average`` (1, 5, 15 min at the
        start), ``packages`` (installed versions) and ``git_revision``.
    """
    model = "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        nproc = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        nproc = os.cpu_count() or 0
    versions = {}
    for pkg in _PACKAGES:
        try:
            versions[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            versions[pkg] = None
    try:
        load = list(os.getloadavg())
    except OSError:
        load = []

    return {
        "nproc": nproc,
        "cpu_count": os.cpu_count(),
        "cpu_model": model,
        "python": f"{platform.python_implementation()} {platform.python_version()}",
        "platform": platform.platform(),
        "load_average": load,
        "packages": versions,
        "git_revision": git_revision(),
    }


# -- configurations --------------------------------------------------------------------------

def _sine_overrides(total_s: float, realtime: bool = False) -> dict:
    """A sine test of about ``total_s`` simulated seconds (settle, lock, runup, excite, rampdown)."""
    if total_s >= 19.5:
        phases = {"settle_s": 2.0, "lock_s": 0.5, "runup_s": 4.0, "rampdown_s": 1.0}
    else:
        phases = {"settle_s": 0.5, "lock_s": 0.2, "runup_s": 1.0, "rampdown_s": 0.3}
    phases["duration_s"] = max(0.5, total_s - sum(phases.values()))
    return {"tests": {"sine": phases}, "sim": {"realtime": bool(realtime)}}


def _config(overrides: dict):
    return load_config(overrides=overrides)


class _Context:
    """State shared by the benchmarks of one :func:`run_benchmarks` call (a simulated run's log)."""

    def __init__(self, quick: bool, workdir: Path, log: Callable[[str], None], run_overrides: dict | None = None):
        self.quick = quick
        self.run_overrides = dict(run_overrides or {})  # merged into the full-stack run's config
        self.workdir = workdir
        self.log = log
        self.sim_run = None  # (RunReport, config, total wall s)
        self.sim_cpu = None  # (CPU s, simulated s) of the full-stack run after its first second

    def simulated_run(self):
        """The full-stack run (done once, reused by ``loop`` and ``can``)."""
        if self.sim_run is None:
            total_s = 4.0 if self.quick else 19.5
            config = _config({**_sine_overrides(total_s), **self.run_overrides})
            path = self.workdir / "full-stack.mcap"
            gc.collect()
            meter = _CpuMeter()
            wall0 = time.perf_counter()
            report = run_experiment(config, "sine", "passive", path, subscribers=[meter])
            total_wall_s = time.perf_counter() - wall0
            self.sim_cpu = meter.finish(report.outcome.simulated_s)
            self.sim_run = (report, config, total_wall_s)
        return self.sim_run


def _cpu_s() -> float:
    """CPU time of this process (every thread) and of its finished children, s."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


class _CpuMeter:
    """A run subscriber: the CPU time from the run's first simulated second (set-up, imports and
    compilation excluded) to the end of :func:`run_experiment` (the log closed, so every record's
    encoding and compression is counted, in whichever thread it ran)."""

    def __init__(self):
        self._start = None  # (CPU s, simulated s)

    def on_progress(self, simulated_s: float, total_s: float) -> None:
        if self._start is None:
            self._start = (_cpu_s(), simulated_s)

    def finish(self, simulated_s: float) -> tuple[float, float] | None:
        if self._start is None:
            return None
        cpu0, sim0 = self._start
        return _cpu_s() - cpu0, simulated_s - sim0


# -- 1: plant --------------------------------------------------------------------------------

PLANT_GOAL_X = 500.0
#: The plant measured by :func:`bench_plant` (``module:Class``, see :func:`rig.run.registry.load_target`).
PLANT_TARGET = "sim_backend.plant:RigPlant"


def bench_plant(ctx: _Context) -> BenchResult:
    """Simulated s per wall s of the plant alone at its integration rate, crank running, called
    as the simulated rig calls it: one ``advance`` per 1 ms control tick returning the
    accelerations of every substep (the DAQ's samples)."""
    # The plant's module compiles with numba: it is loaded the way a backend is (the registry's
    # lazy target), when this benchmark runs, so that `rig --help` never imports numba.
    plant = load_target(PLANT_TARGET)()
    plant.set_crank_hold(False)
    plant.set_motor_torque(1.0)
    h = 1.0 / plant.integration_rate_hz
    per_tick = int(round(plant.integration_rate_hz / 1000.0))
    out = np.empty((3, per_tick))
    plant.advance(int(0.5 * plant.integration_rate_hz))  # run-up (and warm caches)
    sim_s = 2.0 if ctx.quick else 20.0
    n_ticks = int(round(sim_s * 1000.0))
    advance = plant.advance
    wall0 = time.perf_counter()
    for _ in range(n_ticks):
        advance(per_tick, out)
    wall_s = time.perf_counter() - wall0
    ratio = n_ticks * 1e-3 / wall_s
    # the same plant with one Python call per 200 us substep
    n = int(round(sim_s / 4 * plant.integration_rate_hz))
    step = plant.step
    wall0 = time.perf_counter()
    for _ in range(n):
        step(h)
    per_substep = n * h / (time.perf_counter() - wall0)
    return _result(
        "plant", "plant only (RigPlant at its integration rate, crank running)", ratio,
        "x real time", ">=", PLANT_GOAL_X,
        f"{n_ticks} advance({per_tick}) calls, one per 1 ms tick ({sim_s:g} s simulated, "
        f"{per_tick * n_ticks} substeps of {h * 1e6:.0f} us) in {wall_s:.3f} s wall; "
        f"one step() per substep: {per_substep:.0f}x",
        ctx.quick,
        {"integration_rate_hz": plant.integration_rate_hz, "simulated_s": n_ticks * 1e-3, "wall_s": wall_s,
         "per_substep_step_x_real_time": per_substep,
         "crank_speed_rad_s": plant.crank_speed_rad_s,
         "us_per_tick": wall_s / n_ticks * 1e6})


# -- 2: full stack ---------------------------------------------------------------------------

FULL_STACK_GOAL_X = 10.0


def bench_full_stack(ctx: _Context) -> list[BenchResult]:
    """run_experiment of a sine test on the simulated backend: speed over the engine's loop
    (wall), and simulated s per CPU s of the whole process, log encoding included (goal 3)."""
    report, config, total_wall_s = ctx.simulated_run()
    out = report.outcome
    size = report.path.stat().st_size
    results = []
    if ctx.sim_cpu is not None:
        cpu_s, sim_s = ctx.sim_cpu
        results.append(replace(_result(
            "full-stack-cpu", "full stack on the simulated backend: simulated s per CPU s", sim_s / cpu_s,
            "x real time", ">=", FULL_STACK_GOAL_X,
            f"{cpu_s:.2f} CPU s (all threads: loop, simulated rig, recorder's JSON/MCAP/zstd as it is "
            f"today) for {sim_s:.1f} simulated s after the first second ({cpu_s / sim_s:.3f} CPU s per "
            f"simulated s); load average {os.getloadavg()[0]:.2f}",
            ctx.quick, {"cpu_s": cpu_s, "simulated_s": sim_s, "cpu_s_per_simulated_s": cpu_s / sim_s}),
            command=_command("full-stack", ctx.quick)))
    return [_result(
        "full-stack", f"full stack on the simulated backend at {config.control.rate_hz:g} Hz", out.speed_ratio,
        "x real time", ">=", FULL_STACK_GOAL_X,
        f"sine/passive, {out.simulated_s:.1f} s simulated, engine loop {out.wall_s:.2f} s wall "
        f"(run_experiment with set-up and log close: {total_wall_s:.2f} s), {size / 1e6:.1f} MB MCAP",
        ctx.quick,
        {"simulated_s": out.simulated_s, "loop_wall_s": out.wall_s, "total_wall_s": total_wall_s,
         "x_real_time_including_setup_and_close": out.simulated_s / total_wall_s,
         "ticks": out.stats["ticks"], "compute_p50_us": out.stats["compute_p50_s"] * 1e6,
         "mcap_bytes": size, "control_rate_hz": config.control.rate_hz})] + results


# -- the loop thread's own work per tick (hardware path) -------------------------------------

LOOP_GOAL_P50_US = 100.0
LOOP_GOAL_P99_US = 200.0


def bench_loop(ctx: _Context) -> list[BenchResult]:
    """The engine replayed from the full-stack run's inputs at the driver boundary; the loop
    thread's CPU time per tick (goal 1)."""
    report, config, _ = ctx.simulated_run()
    gc.collect()
    outcome, backend = replay_run(config, "sine", "passive", report.path, ctx.workdir / "loop-replay.mcap")
    cpu_us = np.asarray(backend.loop_cpu_s) * 1e6
    wall_us = np.asarray(backend.loop_wall_s) * 1e6
    p50, p99, p999 = np.percentile(cpu_us, [50, 99, 99.9])
    w50, w99 = np.percentile(wall_us, [50, 99])
    load = os.getloadavg()[0]
    note = (f"{len(cpu_us)} ticks replayed ({outcome.simulated_s:.1f} s of sine/passive): loop-thread CPU "
            f"p50 {p50:.0f} us, p99 {p99:.0f} us, p99.9 {p999:.0f} us, max {cpu_us.max():.0f} us; wall "
            f"p50 {w50:.0f} us, p99 {w99:.0f} us (wall counts other threads and processes); "
            f"load average {load:.2f}")
    details = {"ticks": len(cpu_us), "cpu_p50_us": p50, "cpu_p99_us": p99, "cpu_p999_us": p999,
               "cpu_max_us": float(cpu_us.max()), "wall_p50_us": w50, "wall_p99_us": w99,
               "stopped_by": outcome.stopped_by, "load_average": load}
    title = "loop thread's own work per tick, hardware path (recorded frames and DAQ blocks replayed)"
    return [_result("loop", title + ", p50", p50, "us", "<=", LOOP_GOAL_P50_US, note, ctx.quick, details),
            replace(_result("loop-p99", title + ", p99", p99, "us", "<=", LOOP_GOAL_P99_US, note, ctx.quick,
                            details), command=_command("loop", ctx.quick))]


# -- 3: real-time pacing ---------------------------------------------------------------------

REALTIME_GOAL_P99_US = 300.0
REALTIME_GOAL_VS_PACER = 1.5


def bare_pacer_lateness(duration_s: float, period_s: float = 1e-3) -> dict:
    """Lateness of a bare pacer: :class:`rig.run.backends.WallPacer` waiting for each tick's
    deadline with no work in between, the floor a paced loop on this machine can reach.

    Returns
    -------
    dict
        ``ticks``, ``overruns`` (late by more than a period) and ``p50_us``, ``p99_us``,
        ``p999_us``, ``max_us``.
    """
    return _lateness_figures(_bare_pacer_samples(duration_s, period_s), period_s)


def _bare_pacer_samples(duration_s: float, period_s: float) -> np.ndarray:
    """Each tick's lateness of a bare pacer, s."""
    pacer = WallPacer()
    n = int(round(duration_s / period_s)) + 1
    late = np.empty(n)
    gc.collect()
    pacer.restart()
    for k in range(n):
        late[k] = pacer.wait_until(k * period_s)
    return late


def _lateness_figures(late: np.ndarray, period_s: float) -> dict:
    us = late * 1e6
    p50, p99, p999 = np.percentile(us, [50, 99, 99.9])
    return {"ticks": int(late.size), "overruns": int((late > period_s).sum()), "p50_us": float(p50),
            "p99_us": float(p99), "p999_us": float(p999), "max_us": float(us.max())}


def _thread_switches() -> tuple[int, int] | None:
    """The calling thread's voluntary and involuntary context switches so far (Linux's
    ``RUSAGE_THREAD``; None elsewhere)."""
    who = getattr(resource, "RUSAGE_THREAD", None)
    if who is None:
        return None
    usage = resource.getrusage(who)
    return usage.ru_nvcsw, usage.ru_nivcsw


class _ThreadCpuPacer(WallPacer):
    """A :class:`WallPacer` that also counts the loop thread's CPU time between its waits (the
    tick's own work: the engine's, and the simulated rig's when it runs in the loop's process),
    ``time.thread_time``, s; the wait itself (sleep and the last 100 us of spin) is left out.
    :attr:`switches_at_start` holds the loop thread's context switches at tick 0
    (:func:`_thread_switches`) and :attr:`thread_id` that thread."""

    def __init__(self):
        super().__init__()
        self.work_cpu_s: list[float] = []
        self._left = None
        self.switches_at_start: tuple[int, int] | None = None
        self.thread_id: int | None = None

    def restart(self) -> None:
        super().restart()
        self.switches_at_start = _thread_switches()
        self.thread_id = threading.get_ident()

    def wait_until(self, time_s: float) -> float:
        entered = time.thread_time()
        if self._left is not None:
            self.work_cpu_s.append(entered - self._left)
        lateness = super().wait_until(time_s)
        self._left = time.thread_time()
        return lateness


def _paced_run(ctx: _Context, total_s: float, process: str, name: str) -> dict:
    """One paced sine run with ``sim.process: process``: its /run/summary's lateness figures
    and the loop thread's CPU per tick (:class:`_ThreadCpuPacer`)."""
    overrides = _sine_overrides(total_s, realtime=True)
    overrides["sim"]["process"] = process
    # measure the timing, do not stop on it: the loop checks only indicate here, and the
    # devices wait long for commands and statuses (a separate rig's statuses arrive late when
    # its process is: their age is measured below; a loop late by more than 50 ms would have
    # the simulated drives stop themselves)
    overrides["safety"] = {
        "loop": {"overrun_action": "indicate"},
        "limits": {"loop_lateness_s": {"soft": 0.01, "hard": 0.025, "debounce_samples": 1,
                                       "hard_action": "indicate"}},
    }
    overrides["devices"] = {
        "road_motor": {"command_timeout_s": 1.0, "status_timeout_s": 1.0},
        "control_strut": {"command_timeout_s": 1.0, "status_timeout_s": 1.0, "drive_status_timeout_s": 1.0}}
    config = _config(overrides)
    path = ctx.workdir / f"{name}.mcap"
    load_before = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    ctx.log(f"  realtime: {total_s:g} s paced run, sim.process {process} ...")
    pacers = []

    class Pacer(_ThreadCpuPacer):
        def __init__(self):
            super().__init__()
            pacers.append(self)

    gc.collect()
    sim_backend_class = load_backend_class("sim")  # by name: rig --help does not load the simulator
    previous = sim_backend_class.pacer_class
    sim_backend_class.pacer_class = Pacer
    stopped = None
    try:
        try:
            report = run_experiment(config, "sine", "passive", path)
        finally:
            switches_at_end = _thread_switches()  # the loop ran in this thread (checked below)
        stopped = report.outcome.stopped_by
    except RigError as err:
        # a stop the loop checks cannot make (with the rig in its own process, a loop late by
        # more than 0.35 s has the simulated drives report the PC heartbeat lost): its figures
        # up to the stop, from its log, and the stop named. An error before the run started (the
        # rig's process failed to start, a bad config) has no stop and maybe no log: it is the
        # benchmark's error, not a figure
        if getattr(err, "stop_result", None) is None or not path.is_file():
            raise
        report, stopped = None, str(err).split(";")[0]
    finally:
        sim_backend_class.pacer_class = previous
    with RunLog.open(path) as log:
        summary = log.summary()
        used = log.metadata.get("sim_process", "inline")
        events = [e for e in log.records(SAFETY_EVENT) if e.get("level") == "hard"]
        status_s = np.asarray(log.topic_table(STRUT_STATUS, ["time_s"])["time_s"], dtype=float)
    # a new strut status every 1 ms; the loop's ticks between two: how late the rig's statuses came
    ages_ms = np.diff(status_s) * 1e3 if status_s.size > 1 else np.zeros(1)
    cpu_us = np.asarray(pacers[-1].work_cpu_s if pacers else [math.nan]) * 1e6
    # the loop thread's context switches per tick (the pacer's sleep is one voluntary switch;
    # more are waits for the interpreter lock or the socket; involuntary ones are preemptions),
    # the run's end (the log closed, the child's exit) included: a few over the run's ticks
    voluntary = involuntary = math.nan
    start = pacers[-1].switches_at_start if pacers else None
    if (start is not None and switches_at_end is not None and pacers[-1].thread_id == threading.get_ident()
            and summary["ticks"]):
        voluntary = (switches_at_end[0] - start[0]) / summary["ticks"]
        involuntary = (switches_at_end[1] - start[1]) / summary["ticks"]
    period_s = 1.0 / config.control.rate_hz
    simulated_s = report.outcome.simulated_s if report is not None else summary["ticks"] * period_s
    return {"summary": summary, "stopped_by": stopped, "simulated_s": simulated_s, "load_before": load_before,
            "sim_process": used,
            "hard_events": len(events), "strut_interval_p99_ms": float(np.percentile(ages_ms, 99)),
            "strut_interval_max_ms": float(ages_ms.max()),
            "loop_cpu_p50_us": float(np.percentile(cpu_us, 50)), "loop_cpu_mean_us": float(cpu_us.mean()),
            "loop_cpu_p99_us": float(np.percentile(cpu_us, 99)),
            "loop_voluntary_switches_per_tick": voluntary, "loop_involuntary_switches_per_tick": involuntary}


def _lateness_text(run: dict) -> str:
    s = run["summary"]
    return (f"lateness p50 {s['lateness_p50_s'] * 1e6:.0f} us, p99 {s['lateness_p99_s'] * 1e6:.0f} us, "
            f"p99.9 {s['lateness_p999_s'] * 1e6:.0f} us, max {s['lateness_max_s'] * 1e6:.0f} us, "
            f"{s['overruns']} overruns of {s['ticks']} ticks; loop thread CPU per tick (its wait left out) "
            f"p50 {run['loop_cpu_p50_us']:.0f} us, mean {run['loop_cpu_mean_us']:.0f} us, "
            f"p99 {run['loop_cpu_p99_us']:.0f} us; its context switches per tick "
            f"{run['loop_voluntary_switches_per_tick']:.2f} voluntary (the pacer's sleep is one), "
            f"{run['loop_involuntary_switches_per_tick']:.2f} involuntary; the loop's time between two new strut statuses p99 "
            f"{run['strut_interval_p99_ms']:.1f} ms, max {run['strut_interval_max_ms']:.1f} ms (period 1 ms, timeout "
            f"3 ms, relaxed here); {run['hard_events']} hard supervisor events (indicated); load average "
            f"before {run['load_before']:.2f}")


def bench_realtime(ctx: _Context) -> list[BenchResult]:
    """Sine runs paced to the wall clock, lateness figures from each run's /run/summary: the
    simulated rig in its own process (``sim.process: separate``, what ``--realtime`` uses) beside
    a bare pacer measured just before and just after it in the same benchmark run (goal 2), then the same run with
    the rig in the loop's process (``inline``, a third as long) for comparison; each with the
    loop thread's CPU per tick."""
    total_s = 5.0 if ctx.quick else 60.0
    # the bare pacer half before and half after the split run (A/B/A: a burst of the machine's
    # other load during one of them shows as the two halves' difference)
    ctx.log(f"  realtime: bare pacer, {total_s / 12:g} s before and after the run ...")
    before = _bare_pacer_samples(total_s / 12, 1e-3)
    split = _paced_run(ctx, total_s, "separate", "realtime")
    after = _bare_pacer_samples(total_s / 12, 1e-3)
    bare = {**_lateness_figures(np.concatenate([before, after]), 1e-3),
            "p99_before_us": float(np.percentile(before, 99) * 1e6),
            "p99_after_us": float(np.percentile(after, 99) * 1e6)}
    inline = _paced_run(ctx, total_s if ctx.quick else total_s / 3, "inline", "realtime-inline")
    summary = split["summary"]
    p99_us = summary["lateness_p99_s"] * 1e6
    recorder = summary.get("recorder", {})
    ratio = p99_us / bare["p99_us"] if bare["p99_us"] > 0 else math.inf
    inline_p99_us = inline["summary"]["lateness_p99_s"] * 1e6
    vs_pacer = replace(_result(
        "realtime-vs-pacer", "real-time p99 lateness over a bare pacer's p99 (same benchmark run)", ratio,
        "x bare pacer", "<=", REALTIME_GOAL_VS_PACER,
        f"run p99 {p99_us:.0f} us against the bare pacer's p99 {bare['p99_us']:.0f} us (bare pacer over "
        f"{bare['ticks']} ticks: p50 {bare['p50_us']:.0f} us, p99.9 {bare['p999_us']:.0f} us, max "
        f"{bare['max_us']:.0f} us, {bare['overruns']} overruns; p99 {bare['p99_before_us']:.0f} us before "
        f"the run, {bare['p99_after_us']:.0f} us after); supervisor stops: "
        f"{split['stopped_by'] or 'none'}; the inline run: p99 {inline_p99_us:.0f} us, "
        f"{inline_p99_us / bare['p99_us'] if bare['p99_us'] > 0 else math.inf:.2f}x",
        ctx.quick, {"bare_pacer": bare, "run_p99_us": p99_us, "inline_p99_us": inline_p99_us}),
        command=_command("realtime", ctx.quick))
    if split["stopped_by"]:
        vs_pacer = replace(vs_pacer, met=False)  # goal 2 asks for no supervisor stop too
    inline_result = replace(_result(
        "realtime-inline", f"real-time pacing over {inline['simulated_s']:.0f} s with the "
        "simulated rig in the loop's process (sim.process: inline)", inline_p99_us, "us", "<=",
        REALTIME_GOAL_P99_US, _lateness_text(inline) + f"; supervisor stops: "
        f"{inline['stopped_by'] or 'none'}", ctx.quick,
        {"lateness_p99_us": inline_p99_us, "loop_cpu_p50_us": inline["loop_cpu_p50_us"],
         "loop_cpu_mean_us": inline["loop_cpu_mean_us"], "loop_cpu_p99_us": inline["loop_cpu_p99_us"],
         "loop_voluntary_switches_per_tick": inline["loop_voluntary_switches_per_tick"],
         "loop_involuntary_switches_per_tick": inline["loop_involuntary_switches_per_tick"],
         "overruns": inline["summary"]["overruns"], "ticks": inline["summary"]["ticks"],
         "hard_events": inline["hard_events"], "strut_interval_max_ms": inline["strut_interval_max_ms"],
         "load_average_before": inline["load_before"], "stopped_by": inline["stopped_by"]}),
        command=_command("realtime", ctx.quick))
    return [_result(
        "realtime", f"real-time pacing over {split['simulated_s']:.0f} s (sim.realtime: true, "
        f"sim.process: {split['sim_process']})", p99_us, "us", "<=", REALTIME_GOAL_P99_US,
        _lateness_text(split) + f"; supervisor stops: {split['stopped_by'] or 'none'}", ctx.quick,
        {"lateness_p50_us": summary["lateness_p50_s"] * 1e6, "lateness_p99_us": p99_us,
         "lateness_p999_us": summary["lateness_p999_s"] * 1e6,
         "lateness_max_us": summary["lateness_max_s"] * 1e6, "overruns": summary["overruns"],
         "ticks": summary["ticks"], "compute_p50_us": summary["compute_p50_s"] * 1e6,
         "compute_max_us": summary["compute_max_s"] * 1e6,
         "loop_cpu_p50_us": split["loop_cpu_p50_us"], "loop_cpu_mean_us": split["loop_cpu_mean_us"],
         "loop_cpu_p99_us": split["loop_cpu_p99_us"], "sim_process": split["sim_process"],
         "loop_voluntary_switches_per_tick": split["loop_voluntary_switches_per_tick"],
         "loop_involuntary_switches_per_tick": split["loop_involuntary_switches_per_tick"],
         "hard_events": split["hard_events"], "strut_interval_p99_ms": split["strut_interval_p99_ms"],
         "strut_interval_max_ms": split["strut_interval_max_ms"],
         "dropped_records": recorder.get("dropped_records"), "load_average_before": split["load_before"],
         "bare_pacer": bare, "stopped_by": split["stopped_by"]}), vs_pacer, inline_result]


# -- 4: recorder cost per tick ---------------------------------------------------------------

RECORDER_GOAL_US = 15.0


def _tick_records(tick: int, period_s: float, daq_per_tick: int, rng: np.random.Generator,
                  status_period_ticks: int = 2) -> list[tuple[str, float, dict]]:
    """The records the engine writes in one control tick (see rig/run/engine.py), as plain values."""
    t = tick * period_s
    first = tick * daq_per_tick
    samples = rng.standard_normal((3, daq_per_tick)) * 0.1
    recs = [(DAQ_ACCEL, t, {"time_s": t, "first_sample_index": first, "sample_rate_hz": daq_per_tick / period_s,
                               "overrun": False, "body_accel_g": samples[0].tolist(),
                               "wheel_accel_g": samples[1].tolist(), "road_accel_g": samples[2].tolist()})]
    angle = (t * 2.0 * 2 * math.pi) % (2 * math.pi)
    if tick % status_period_ticks == 0:
        recs.append((MOTOR_STATUS, t, {
            "time_s": t, "crank_angle_rad": angle, "crank_speed_rad_s": 12.566, "current_a": 0.41,
            "state": "enabled", "fault_code": 0, "counter": tick % 16, "age_s": 0.0004}))
    recs.append((STRUT_STATUS, t, {
        "time_s": t, "position_m": 0.0612 + 1e-4 * math.sin(t), "velocity_mps": 1e-3 * math.cos(t),
        "force_n": 3.2, "state": "released", "fault_code": 0, "counter": tick % 16, "age_s": 0.0002}))
    drive_due = tick % 5 == 0  # StrutDrive every 5 ms at 1 kHz
    if drive_due:
        recs.append((STRUT_DRIVE, t, {"time_s": t, "current_a": 0.0, "counter": tick % 16, "age_s": 0.0003}))
    recs.append((MOTOR_COMMAND, t, {"time_s": t, "mode": "torque", "torque_nm": 1.0}))
    recs.append((STRUT_COMMAND, t, {"time_s": t, "mode": "release", "position_m": math.nan}))
    frames = [{"time_s": t, "id": 0x181, "data": "0a1b2c3d4e5f6071", "dir": "rx"},
              {"time_s": t, "id": 0x182, "data": "0a1b2c3d4e5f6071", "dir": "rx"},
              {"time_s": t, "id": 0x201, "data": "0a1b2c3d4e5f", "dir": "tx"},
              {"time_s": t, "id": 0x202, "data": "0a1b2c3d4e5f", "dir": "tx"}]
    if drive_due:
        frames.append({"time_s": t, "id": 0x2A2, "data": "0000000000000071", "dir": "rx"})
    recs.append((CAN_FRAMES, t, {"time_s": t, "frames": frames}))
    recs.append((LOOP_TIMING, t, {"time_s": t, "tick": tick, "lateness_s": 1.2e-5,
                                     "compute_s": 3.1e-4, "overrun": False}))
    return recs


def bench_recorder(ctx: _Context) -> BenchResult:
    """Loop-thread time of RunRecorder.write for one tick's records, paced at 1 kHz."""
    period_s = 1e-3
    n_ticks = 1000 if ctx.quick else 10_000
    rng = np.random.default_rng(0)
    ticks = [_tick_records(i, period_s, 5, rng) for i in range(n_ticks)]
    n_records = sum(len(r) for r in ticks)
    per_tick = np.empty(n_ticks)
    path = ctx.workdir / "recorder.mcap"
    clock = time.perf_counter
    gc.collect()
    with RunRecorder(path, time.time_ns(), {"test": "bench"}, "bench: true\n", on_full="drop") as rec:
        write = rec.write
        t0 = clock()
        for i, records in enumerate(ticks):
            deadline = t0 + i * period_s
            while clock() < deadline:  # pace like the loop: the writer thread runs in between
                pass
            c0 = clock()
            for topic, t, record in records:
                write(topic, t, record)
            per_tick[i] = clock() - c0
        dropped = rec.dropped_count
    per_tick_us = per_tick * 1e6
    mean_us = float(per_tick_us.mean())
    return _result(
        "recorder", "recorder cost per control tick on the loop thread (RunRecorder.write)", mean_us,
        "us", "<=", RECORDER_GOAL_US,
        f"{n_ticks} ticks paced at 1 kHz, {n_records / n_ticks:.1f} records/tick (engine layout); "
        f"per tick mean {mean_us:.1f} us, p50 {np.percentile(per_tick_us, 50):.1f} us, "
        f"p99 {np.percentile(per_tick_us, 99):.1f} us, max {per_tick_us.max():.0f} us; {dropped} dropped",
        ctx.quick,
        {"ticks": n_ticks, "records_per_tick": n_records / n_ticks, "mean_us": mean_us,
         "p50_us": float(np.percentile(per_tick_us, 50)), "p99_us": float(np.percentile(per_tick_us, 99)),
         "max_us": float(per_tick_us.max()), "dropped_records": dropped})


# -- 5: analysis read-back -------------------------------------------------------------------


def write_synthetic_sine_log(path: str | os.PathLike, minutes: float, *, control_rate_hz: float = 1000.0,
                             daq_rate_hz: float = 5000.0, crank_hz: float = 2.0, seed: int = 0) -> dict:
    """Write a sine-test run log of the engine's layout, ``minutes`` long, with the RunRecorder.

    Every control tick gets the engine's records (``/daq/accel`` block of the tick's samples,
    ``/motor/status`` every other tick, ``/strut/status``, commands, ``/can/frames``,
    ``/loop/timing``); phases ``settle`` (2 s), ``runup`` (4 s), ``excite`` (to 1 s before the
    end) and ``rampdown``. The accelerations are sines at the crank frequency (road amplitude
    0.5 g) plus seeded noise; the crank turns at `crank_hz`.

    Parameters
    ----------
    path : str or os.PathLike
        The MCAP file to write.
    minutes : float
        Length of the log, min.
    control_rate_hz, daq_rate_hz : float
        Tick and DAQ sample rates, Hz (``daq_rate_hz`` a multiple of ``control_rate_hz``).
    crank_hz : float
        Crank frequency, Hz.
    seed : int
        Seed of the noise.

    Returns
    -------
    dict
        ``ticks``, ``samples``, ``bytes`` (file size), ``write_s`` (wall time).
    """
    period_s = 1.0 / control_rate_hz
    per_tick = int(round(daq_rate_hz / control_rate_hz))
    n_ticks = int(round(minutes * 60.0 * control_rate_hz))
    end_s = n_ticks * period_s
    rng = np.random.default_rng(seed)
    phases = [("settle", 0.0), ("runup", 2.0), ("excite", 6.0), ("rampdown", max(6.5, end_s - 1.0))]
    metadata = {"test": "sine", "case": "synthetic", "seed": str(seed), "backend": "synthetic",
                "clock": "virtual", "control_rate_hz": repr(control_rate_hz), "daq_rate_hz": repr(daq_rate_hz),
                "channels": "body,wheel,road"}
    wall0 = time.perf_counter()
    omega = 2.0 * math.pi * crank_hz
    block_ticks = 1000  # generate samples a second at a time
    with RunRecorder(path, 1_700_000_000_000_000_000, metadata, "synthetic: true\n", on_full="block",
                     queue_size=20_000) as rec:
        write = rec.write
        phase_i = 0
        for b0 in range(0, n_ticks, block_ticks):
            nb = min(block_ticks, n_ticks - b0)
            ts = (b0 * per_tick + np.arange(nb * per_tick)) / daq_rate_hz
            road = 0.5 * np.sin(omega * ts)
            body = 0.2 * np.sin(omega * ts - 0.4)
            wheel = 0.6 * np.sin(omega * ts - 0.1)
            noise = rng.standard_normal((3, ts.size)) * 0.002
            chans = np.vstack([body, wheel, road]) + noise
            for j in range(nb):
                tick = b0 + j
                t = tick * period_s
                while phase_i < len(phases) and phases[phase_i][1] <= t:
                    if phase_i > 0:
                        write(PHASE, t, {"time_s": t, "name": phases[phase_i - 1][0], "event": "end"})
                    write(PHASE, t, {"time_s": t, "name": phases[phase_i][0], "event": "start"})
                    phase_i += 1
                s = slice(j * per_tick, (j + 1) * per_tick)
                write(DAQ_ACCEL, t, {"time_s": t, "first_sample_index": tick * per_tick,
                                        "sample_rate_hz": daq_rate_hz, "overrun": False,
                                        "body_accel_g": chans[0, s].tolist(),
                                        "wheel_accel_g": chans[1, s].tolist(),
                                        "road_accel_g": chans[2, s].tolist()})
                if tick % 2 == 0:
                    write(MOTOR_STATUS, t, {"time_s": t, "crank_angle_rad": (omega * t) % (2 * math.pi),
                                               "crank_speed_rad_s": omega, "current_a": 0.4, "state": "enabled",
                                               "fault_code": 0, "counter": tick % 16, "age_s": 0.0})
                write(STRUT_STATUS, t, {"time_s": t, "position_m": 0.0612, "velocity_mps": 0.0,
                                           "force_n": 3.2, "state": "released", "fault_code": 0,
                                           "counter": tick % 16, "age_s": 0.0})
                write(MOTOR_COMMAND, t, {"time_s": t, "mode": "torque", "torque_nm": 1.0})
                write(CAN_FRAMES, t, {"time_s": t, "frames": [
                    {"time_s": t, "id": 0x181, "data": "0a1b2c3d4e5f6071", "dir": "rx"},
                    {"time_s": t, "id": 0x182, "data": "0a1b2c3d4e5f6071", "dir": "rx"},
                    {"time_s": t, "id": 0x201, "data": "0a1b2c3d4e5f", "dir": "tx"}]})
                write(LOOP_TIMING, t, {"time_s": t, "tick": tick, "lateness_s": 0.0,
                                          "compute_s": 3e-4, "overrun": False})
        t = n_ticks * period_s
        write(PHASE, t, {"time_s": t, "name": phases[phase_i - 1][0], "event": "end"})
        write(RUN_SUMMARY, t, {"ticks": n_ticks})
    return {"ticks": n_ticks, "samples": n_ticks * per_tick, "bytes": os.path.getsize(path),
            "write_s": time.perf_counter() - wall0}


_ANALYZE_CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
from rig.analysis.rig_tests import analyze_run
t1 = time.perf_counter()
r = analyze_run(sys.argv[1])
t2 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "analyze_s": t2 - t1, "n_samples": r.n_samples,
                  "cba_gain": r.cba_gain, "n_cycles": r.n_cycles,
                  "maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""

_CPU_CHILD = r"""
import json, sys, time
from rig.analysis.rig_tests import analyze_run
t0 = time.process_time()
analyze_run(sys.argv[1])
print(json.dumps({"cpu_s": time.process_time() - t0}))
"""
"""CPU time (all threads) of ``analyze_run`` in a fresh interpreter: steadier than the wall time
on a shared machine."""

#: Fresh interpreters the analysis benchmark times the CPU of the engine log's analysis in.
ANALYSIS_CPU_RUNS = 3

_BASELINE_CHILD = r"""
import json, resource
import rig.analysis.rig_tests, rig.log.reader, numpy
print(json.dumps({"maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))
"""


def _project_env() -> dict:
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])  # the repository's root (rig/studies/bench.py)
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _child_json(code: str, *args: str) -> dict:
    out = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                         env=_project_env(), timeout=3600)
    if out.returncode != 0:
        raise RuntimeError(f"benchmark subprocess failed: {out.stderr.strip()[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _engine_log(ctx: _Context, duration_s: float) -> Path:
    """A sine-test log written by the engine: ``rig run sine --case passive --duration S`` on the
    CLI path (simulated rig, virtual clock), in a subprocess."""
    path = ctx.workdir / f"analysis-engine-{duration_s:g}s.mcap"
    ctx.log(f"  analysis: rig run sine --case passive --duration {duration_s:g} ...")
    out = subprocess.run([sys.executable, "-m", "rig.cli.main", "run", "sine", "--case", "passive", "--duration",
                          repr(duration_s), "--out", str(path)], capture_output=True, text=True, env=_project_env(),
                         timeout=3600)
    if out.returncode != 0:
        raise RuntimeError(f"rig run failed: {out.stderr.strip()[-2000:]}")
    return path


def bench_analysis(ctx: _Context) -> BenchResult:
    """analyze_run of an engine-written log (issue 12 goal 5: one hour in 5 s), by proportion to one
    hour; beside it, synthetic logs of two lengths extrapolated linearly (the earlier figure)."""
    engine_path = _engine_log(ctx, 5.0 if ctx.quick else 60.0)
    ctx.log("  analysis: analysing it in a fresh interpreter ...")
    engine = bench_log.analysis_of_engine_log(engine_path)
    engine["bytes"] = engine_path.stat().st_size
    cpu = sorted(_child_json(_CPU_CHILD, str(engine_path))["cpu_s"] for _ in range(ANALYSIS_CPU_RUNS))
    engine["cpu_s"] = cpu
    engine["cpu_hour_s"] = cpu[len(cpu) // 2] * 3600.0 / engine["log_s"]  # the median, by proportion
    engine_path.unlink()
    lengths_min = (0.25, 0.5) if ctx.quick else (5.0, 20.0)
    points = []
    base = _child_json(_BASELINE_CHILD)["maxrss_kib"]
    for minutes in lengths_min:
        path = ctx.workdir / f"analysis-{minutes:g}min.mcap"
        ctx.log(f"  analysis: writing a {minutes:g} min synthetic log ...")
        info = write_synthetic_sine_log(path, minutes)
        ctx.log(f"  analysis: analysing it ({info['bytes'] / 1e6:.0f} MB) ...")
        child = _child_json(_ANALYZE_CHILD, str(path))
        points.append({"minutes": minutes, **info, **child})
        path.unlink()
    (m1, a1, r1), (m2, a2, r2) = ((p["minutes"], p["analyze_s"], p["maxrss_kib"]) for p in points)
    slope_s = (a2 - a1) / (m2 - m1)
    hour_s = a2 + slope_s * (60.0 - m2)
    hour_s_prop = a2 * 60.0 / m2  # proportional extrapolation, for comparison
    rss_slope_mib = (r2 - r1) / 1024.0 / (m2 - m1)
    arrays_mib_per_min = 4 * 5000 * 60 * 8 / 2 ** 20  # time + 3 channels, float64
    hour_rss_mib = (r2 + rss_slope_mib * 1024.0 * (60.0 - m2)) / 1024.0
    mb_per_min = points[-1]["bytes"] / 1e6 / m2
    return _result(
        "analysis", "analysis (analyze_run) of an engine-written log, by proportion to one hour", engine["hour_s"],
        "s", "<=", bench_log.ANALYSIS_HOUR_GOAL_S,
        f"engine log of {engine['log_s']:.1f} s ({engine['bytes'] / 1e6:.1f} MB): {engine['analyze_s']:.3f} s, "
        f"{engine['per_minute_s']:.3f} s per log minute; CPU {', '.join(f'{c:.3f}' for c in engine['cpu_s'])} s in "
        f"{len(engine['cpu_s'])} fresh interpreters, {engine['cpu_hour_s']:.1f} CPU s per hour (median); peak RSS growth {engine['peak_mib']:.1f} MiB = "
        f"{engine['peak_over_arrays']:.2f}x the {engine['arrays_mib']:.1f} MiB of returned arrays (goal <= 2x). "
        f"Synthetic logs: {m1:g} min {a1:.2f} s, {r1 / 1024:.0f} MiB peak RSS; {m2:g} min {a2:.2f} s, "
        f"{r2 / 1024:.0f} MiB; linear to 60 min: {hour_s:.1f} s, ~{hour_rss_mib:.0f} MiB peak RSS "
        f"(+{rss_slope_mib:.1f} MiB/min vs {arrays_mib_per_min:.1f} MiB/min of returned arrays; "
        f"interpreter+imports {base / 1024:.0f} MiB); log {mb_per_min:.0f} MB/min",
        ctx.quick,
        {"engine": engine, "points": points, "hour_s_linear": hour_s, "hour_s_proportional": hour_s_prop,
         "rss_slope_mib_per_min": rss_slope_mib, "arrays_mib_per_min": arrays_mib_per_min,
         "hour_peak_rss_mib": hour_rss_mib, "baseline_rss_mib": base / 1024.0,
         "log_mb_per_min": mb_per_min})


# -- 6: CAN ----------------------------------------------------------------------------------

CAN_GOAL_LOAD_PCT = 60.0


def can_frame_bits_worst_case(n_data_bytes: int) -> int:
    """Bits on the wire of a classic CAN 2.0A data frame with worst-case bit stuffing.

    Parameters
    ----------
    n_data_bytes : int
        Data length, 0-8 bytes.

    Returns
    -------
    int
        ``47 + 8 n + floor((34 + 8 n - 1) / 4)`` bits (frame incl. 3-bit interframe space;
        the 34 + 8n stuffable bits stuffed every 4 in the worst case): 135 for 8 bytes.
    """
    if not 0 <= n_data_bytes <= 8:
        raise ValueError(f"a classic CAN frame holds 0-8 data bytes, got {n_data_bytes}")
    return 47 + 8 * n_data_bytes + (34 + 8 * n_data_bytes - 1) // 4


#: COB-IDs of the CANopen start-up's services (CiA 301): NMT (0x000), SDO answers (0x580 + n) and
#: requests (0x600 + n), node ids 1..127. They mark the set-up in a log's first ``/can/frames``.
CANOPEN_SETUP_IDS = frozenset({0x000, *range(0x581, 0x600), *range(0x601, 0x680)})


def _setup_prefix(frames: Sequence[dict]) -> int:
    """How many of the first ``/can/frames`` record's frames are the set-up's: every frame up to
    and including its last NMT or SDO frame (the CANopen start-up runs before tick 0 and ends
    with an SDO; its frames are logged with tick 0's, at the first tick's time); 0 when it has
    none (a start-up without CANopen services)."""
    last = -1
    for k, f in enumerate(frames):
        if int(f["id"]) in CANOPEN_SETUP_IDS:
            last = k
    return last + 1


def can_load_from_log(path: str | os.PathLike, bitrate_bps: float, window_s: float = 0.1,
                      budget_pct: float = CAN_GOAL_LOAD_PCT) -> dict:
    """Frames per control cycle and worst-case bus load from a run log's ``/can/frames``.

    Two counts. The whole log as it is stamped (the keys of before, unchanged): every frame,
    the set-up's included, at its logged time. The control loop's traffic (``control_*``), what
    the bus budget is about: the frames from tick 0 on, each at its own length with worst-case
    stuffing (:func:`can_frame_bits_worst_case`), in windows of ``window_s`` aligned on tick 0;
    the set-up's frames (the CANopen start-up's NMT and SDO exchange and what came with it before
    tick 0, :func:`_setup_prefix`) are counted apart, with the time they hold the bus at the bit
    rate (on a real bus they are round trips spread over the set-up, before the first SYNC; the
    simulated set-up takes no simulated time, so the log stamps them all at time 0).

    Parameters
    ----------
    path : str or os.PathLike
        The run log.
    bitrate_bps : float
        Bus bit rate, bit/s.
    window_s : float
        Window of the peak load, s.
    budget_pct : float
        The bus budget, % of the bit rate (``control_windows_over_budget`` counts the windows above it).

    Returns
    -------
    dict
        The whole log: ``frames``, ``ticks``, ``duration_s``, ``frames_per_cycle``, ``frames_per_s``,
        ``rx_frames``, ``tx_frames``, ``bits_per_s`` (worst-case stuffing, each frame's own
        length), ``load_pct`` (mean over the run), ``peak_load_pct`` (busiest ``window_s`` of the
        frames at their logged times, set-up included), ``load_pct_8byte`` (every frame counted
        as 135 bits, an upper bound that ignores the frames' lengths), ``bitrate_bps``.
        The control loop (from tick 0 on): ``control_frames``, ``control_duration_s`` (tick 0 to the last
        tick's end, s), ``control_frames_per_cycle``, ``control_bits_per_s``, ``control_load_pct`` (mean), ``control_peak_load_pct`` (busiest
        full window), ``control_peak_window_start_s`` (s from tick 0), ``control_peak_phase`` (the
        phase running at that window's middle, "" if the log has no phases), ``control_windows``
        (full windows), ``control_windows_over_budget``, ``window_s``, ``budget_pct``. The set-up:
        ``setup_frames``, ``setup_bits`` (worst-case stuffing) and ``setup_bus_time_s`` (those bits
        at the bit rate, s).

    Raises
    ------
    ValueError
        Fewer than two ``/can/frames`` records.
    """
    with RunLog.open(path) as log:
        records = log.records(CAN_FRAMES)
        phases = [(float(r["time_s"]), r["name"]) for r in log.records(PHASE) if r.get("event") == "start"]
        rate_hz = log.metadata.get("control_rate_hz")
    ticks = len(records)
    if ticks < 2:
        raise ValueError(f"{path}: too few /can/frames records to measure the bus load")
    n_setup = _setup_prefix(records[0]["frames"])
    times, bits, rx, setup_bits = [], [], 0, 0
    for i, rec in enumerate(records):
        for k, f in enumerate(rec["frames"]):
            frame_bits = can_frame_bits_worst_case(len(f["data"]) // 2)
            times.append(float(f.get("time_s", rec["time_s"])))
            bits.append(frame_bits)
            rx += f["dir"] == "rx"
            if i == 0 and k < n_setup:
                setup_bits += frame_bits
    times_a = np.asarray(times)
    bits_a = np.asarray(bits, dtype=float)
    t0, t1 = float(records[0]["time_s"]), float(records[-1]["time_s"])
    period_s = (t1 - t0) / (ticks - 1)
    duration_s = ticks * period_s
    n = times_a.size
    bits_per_s = bits_a.sum() / duration_s
    edges = np.arange(t0, t1 + window_s, window_s)
    per_window, _ = np.histogram(times_a, bins=edges, weights=bits_a)
    full = per_window[:-1] if per_window.size > 1 else per_window  # the last window may be partial
    # The control loop: its ticks span [t0, t1 + one period) (a tick without a record, as at the
    # final stop's start, counts); windows aligned on tick 0, a frame's window its time over the
    # window's length plus a hair, so that a tick on a window's edge does not fall into the one
    # before by round-off (each full window then holds exactly its ticks' frames).
    control_period_s = 1.0 / float(rate_hz) if rate_hz else period_s
    control_duration_s = t1 - t0 + control_period_s
    control_t, control_bits = times_a[n_setup:], bits_a[n_setup:]
    window_index = np.floor((control_t - t0) / window_s + 1e-6).astype(np.int64)
    n_full = int(np.floor(control_duration_s / window_s + 1e-6))
    n_bins = max(n_full, 1)
    inside = (window_index >= 0) & (window_index < n_bins)
    control_windows = np.bincount(window_index[inside], weights=control_bits[inside], minlength=n_bins)[:n_bins]
    control_pct = 100.0 * control_windows / (window_s if n_full else control_duration_s) / bitrate_bps
    peak = int(np.argmax(control_pct))
    middle_s = t0 + (peak + 0.5) * window_s
    peak_phase = ""
    for start_s, name in phases:
        if start_s <= middle_s:
            peak_phase = name
    control_bits_per_s = control_bits.sum() / control_duration_s
    return {"frames": n, "ticks": ticks, "duration_s": duration_s, "frames_per_cycle": n / ticks,
            "frames_per_s": n / duration_s, "rx_frames": rx, "tx_frames": n - rx, "bits_per_s": bits_per_s,
            "load_pct": 100.0 * bits_per_s / bitrate_bps,
            "peak_load_pct": 100.0 * float(full.max()) / window_s / bitrate_bps,
            "load_pct_8byte": 100.0 * n * 135 / duration_s / bitrate_bps,
            "bitrate_bps": bitrate_bps,
            "control_frames": int(control_t.size), "control_duration_s": control_duration_s,
            "control_frames_per_cycle": control_t.size * control_period_s / control_duration_s,
            "control_bits_per_s": float(control_bits_per_s),
            "control_load_pct": 100.0 * float(control_bits_per_s) / bitrate_bps,
            "control_peak_load_pct": float(control_pct[peak]),
            "control_peak_window_start_s": peak * window_s, "control_peak_phase": peak_phase,
            "control_windows": n_full, "control_windows_over_budget": int((control_pct > budget_pct).sum()),
            "window_s": window_s, "budget_pct": budget_pct,
            "setup_frames": n_setup, "setup_bits": int(setup_bits), "setup_bus_time_s": setup_bits / bitrate_bps}


def bench_can(ctx: _Context) -> BenchResult:
    """Bus load of the full-stack run's control loop at the configured bit rate: the busiest
    0.1 s window of the frames from tick 0 on, each at its own length with worst-case stuffing
    (the set-up's frames reported apart)."""
    report, config, _ = ctx.simulated_run()
    bitrate = float(config.can.bitrate)
    c = can_load_from_log(report.path, bitrate)
    phase = f", {c['control_peak_phase']}" if c["control_peak_phase"] else ""
    return _result(
        "can", f"CAN worst-case bus load of the control loop at {bitrate / 1e6:g} Mbit/s, busiest 0.1 s",
        c["control_peak_load_pct"], "%", "<", CAN_GOAL_LOAD_PCT,
        f"control loop from tick 0: {c['control_frames_per_cycle']:.2f} frames per control cycle, each "
        f"at its own length with worst-case stuffing: mean {c['control_load_pct']:.1f} %, busiest 0.1 s "
        f"{c['control_peak_load_pct']:.2f} % (from t = {c['control_peak_window_start_s']:.1f} s{phase}), "
        f"{c['control_windows_over_budget']} of {c['control_windows']} windows over {CAN_GOAL_LOAD_PCT:g} %; "
        f"figure = the busiest window. Set-up before tick 0 apart: {c['setup_frames']} frames, "
        f"{c['setup_bits'] / 1e3:.1f} kbit, {c['setup_bus_time_s'] * 1e3:.1f} ms of bus at the bit rate. "
        f"Whole log as stamped ({c['rx_frames']} rx, {c['tx_frames']} tx in {c['duration_s']:.1f} s): "
        f"busiest 0.1 s {c['peak_load_pct']:.1f} % (set-up at time 0 included), all frames as 8-byte "
        f"(135 bit) {c['load_pct_8byte']:.1f} % (a bound, not the load)",
        ctx.quick, c)


# -- 7: sweep --------------------------------------------------------------------------------

SWEEP_GOAL_SPEEDUP = 1.8


def bench_sweep(ctx: _Context) -> BenchResult:
    """A 40-point sweep of the passive two-DOF car (each point a full road_sine run through the
    engine), serial in-process against a 2-worker LocalCluster: the speed-up."""


    n_points, cycles = (8, 4) if ctx.quick else (40, 10)
    config = _config({"sim": {"model": "two_dof"}, "tests": {"road_sine": {"settle_cycles": 5}}})
    point = functools.partial(run_sweep_point, config_yaml=config.to_yaml())
    frequencies_hz = list(np.linspace(2.0, 20.0, n_points))
    b = benchmark_sweep_scaling(point, n_points, case="passive", frequencies_hz=frequencies_hz,
                                cycles=cycles, out_dir=ctx.workdir / "sweep", progress=False)
    return _result(
        "sweep", f"{n_points}-point sweep, 2 workers vs 1", b["speedup"], "x", ">=", SWEEP_GOAL_SPEEDUP,
        f"passive two-DOF car, {n_points} road_sine runs 2-20 Hz ({cycles} cycles after 5 settling): "
        f"serial {b['serial_s']:.1f} s, 2-worker LocalCluster {b['two_workers_s']:.1f} s (start "
        f"{b['cluster_start_s']:.2f} s included); CPU serial {b['serial_cpu_s']:.1f} s, 2 workers "
        f"{b['two_workers_cpu_s']:.1f} s (this process {b['two_workers_parent_cpu_s']:.1f} s): at most "
        f"{b['cpu_speedup_bound']:.2f}x on 2 idle cores; results identical: {b['results_match']}; "
        f"load average before {b['load_average_before']}",
        ctx.quick, {k: v for k, v in b.items() if isinstance(v, (int, float, bool, str, list))})


#: Each benchmark returns one result or several (a figure per goal: ``loop`` and ``loop-p99``).
BENCHMARKS: dict[str, Callable[[_Context], BenchResult | list[BenchResult]]] = {
    "plant": bench_plant,
    "full-stack": bench_full_stack,
    "loop": bench_loop,
    "realtime": bench_realtime,
    "recorder": bench_recorder,
    "recorder-cpu": lambda ctx: bench_log.bench_result(ctx, _result),  # rig/studies/bench_log.py
    "analysis": bench_analysis,
    "can": bench_can,
    "sweep": bench_sweep,
    "live": lambda ctx: bench_live.bench_results(ctx, _result),  # rig/studies/bench_live.py
}


# -- running and reporting -------------------------------------------------------------------

def run_benchmarks(selected: Sequence[str] | None = None, quick: bool = False,
                   log: Callable[[str], None] | None = None,
                   run_overrides: dict | None = None) -> list[BenchResult]:
    """Run benchmarks and return their results (in :data:`BENCHMARK_NAMES` order).

    Parameters
    ----------
    selected : sequence of str, optional
        Benchmark names (default: all).
    quick : bool
        Shorter runs (a few seconds each; the real-time run 5 s instead of 60 s).
    log : callable(str), optional
        Progress messages (default: none).
    run_overrides : dict, optional
        Config overrides merged into the full-stack run's (which ``loop`` and ``can`` reuse),
        e.g. the road motor's protocol (:mod:`rig.studies.bench_protocols`).

    Returns
    -------
    list of BenchResult

    Raises
    ------
    ValueError
        For an unknown benchmark name.
    """
    names = list(BENCHMARK_NAMES) if not selected else list(dict.fromkeys(selected))
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        raise ValueError(f"unknown benchmark(s) {unknown}; available: {', '.join(BENCHMARK_NAMES)}")
    names.sort(key=BENCHMARK_NAMES.index)
    log = log or (lambda _msg: None)
    results = []
    with tempfile.TemporaryDirectory(prefix="rig-bench-") as tmp:
        ctx = _Context(quick, Path(tmp), log, run_overrides)
        for name in names:
            log(f"running {name} ...")
            got = BENCHMARKS[name](ctx)
            results.extend(got if isinstance(got, list) else [got])
    return results


def _fmt_value(r: BenchResult) -> str:
    if r.value is None:
        return "-"
    v = r.value
    digits = 0 if abs(v) >= 100 else (1 if abs(v) >= 10 else 2)
    return f"{v:.{digits}f} {r.unit}"


def render_report(results: Sequence[BenchResult], machine: dict | None = None) -> str:
    """The results as text: one block per benchmark, figure next to goal, MET / MISSED by how much."""
    lines = []
    if machine:
        lines.append(f"machine: {machine['cpu_model']}, {machine['nproc']} CPUs, {machine['python']}, "
                     f"load {', '.join(f'{x:.2f}' for x in machine.get('load_average', []))}")
        pk = machine.get("packages", {})
        lines.append("packages: " + ", ".join(f"{k} {v}" for k, v in pk.items() if v))
        lines.append("")
    for i, r in enumerate(results, 1):
        if r.available:
            lines.append(f"{r.name:<11} {_fmt_value(r):>16}   goal {r.goal:<20} {r.margin}")
        else:
            lines.append(f"{r.name:<11} {'-':>16}   {r.note}")
        lines.append(f"{'':<11} {r.title}")
        if r.available:
            lines.append(f"{'':<11} {r.note}")
        lines.append(f"{'':<11} reproduce: {r.command}")
    return "\n".join(lines)


def write_json(results: Sequence[BenchResult], machine: dict, path: str | os.PathLike) -> None:
    """Write ``{"machine": ..., "results": [...]}`` to ``path`` (JSON)."""
    with open(path, "w", encoding="utf-8") as f:
        json.dump({"machine": machine, "results": [r.to_dict() for r in results]}, f, indent=2,
                  default=lambda o: None if isinstance(o, float) and not math.isfinite(o) else str(o))
        f.write("\n")


# -- command line ----------------------------------------------------------------------------

def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--only", action="append", choices=BENCHMARK_NAMES, metavar="NAME",
                        help=f"run only this benchmark (repeatable): {', '.join(BENCHMARK_NAMES)}")
    parser.add_argument("--quick", action="store_true",
                        help="short runs (seconds each; the real-time run 5 s instead of 60 s)")
    parser.add_argument("--json", metavar="FILE", help="also write the results and the machine as JSON")


def add_bench_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``bench`` subcommand to a ``rig`` CLI's subparsers (``sub.add_parser``)."""
    bench = subparsers.add_parser("bench", help="measure speed and timing on this machine against the goals")
    _add_arguments(bench)
    bench.set_defaults(func=cmd_bench)
    return bench


def cmd_bench(args) -> int:
    """Run the benchmarks named by ``args.only`` (all by default), print the report; exit 0.

    A missed goal is a figure, not a failure: the exit code is 0 whenever the benchmarks ran.
    """
    machine = machine_info()
    results = run_benchmarks(args.only, quick=args.quick,
                             log=lambda m: print(m, file=sys.stderr, flush=True))
    print(render_report(results, machine))
    if args.json:
        write_json(results, machine, args.json)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m rig.bench [--only NAME ...] [--quick] [--json FILE]``."""
    parser = argparse.ArgumentParser(prog="python -m rig.bench", description=__doc__.split("\n\n")[0])
    _add_arguments(parser)
    return cmd_bench(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
