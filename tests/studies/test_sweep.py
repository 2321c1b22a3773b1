"""The sweep engine: frequency specs, the variance gain (4-84), resumable parallel sweeps, outputs.

Known answers: a sinusoid ``B sin(w t + phi)`` has variance gain ``B / A``; a sum of harmonics of
``w`` has ``sqrt(sum B_i^2) / A`` (orthogonality over whole cycles); the base-excited
single-degree-of-freedom oscillator's transmissibility and relative-motion gain are closed
forms; the linear quarter car simulated in the time domain must reproduce ``|H(jw)|``.
"""

import csv
import functools
import hashlib
import json
import logging
import math
import os
import types
import weakref

import numpy as np
import pytest

from rig.studies import sweep
from sweep_reference import LinearQuarterCar, linear_quarter_car_point, variance_gain
from rig.studies.sweep import (CACHE_FILENAME, GAIN_NAMES, SweepPoint, benchmark_sweep_scaling,
                       derive_seed, load_sweep_json, make_points,
                       parse_frequency_spec, read_cache, run_sweep, write_sweep_outputs)

NATURAL_HZ = 2.0
DAMPING_RATIO = {"soft": 0.1, "firm": 0.5, "flaky": 0.3}
FLAKY_ABOVE_HZ = 3.0


def sdof_gains(case: str, frequency_hz: float) -> dict:
    """Closed-form gains of a base-excited oscillator (natural frequency 2 Hz) per metre of road."""
    zeta = DAMPING_RATIO[case]
    r = frequency_hz / NATURAL_HZ
    den = math.sqrt((1 - r * r) ** 2 + (2 * zeta * r) ** 2)
    w = 2 * math.pi * frequency_hz
    transmissibility = math.sqrt(1 + (2 * zeta * r) ** 2) / den
    return {"body_accel": w * w * transmissibility, "suspension_deflection": r * r / den,
            "tire_deflection": 1.0 / den, "z_extra": zeta}


def sdof_point(point: SweepPoint, *, log_path: str | None = None) -> dict:
    """Point function for the tests: logs each call (one O_APPEND line: key and pid)."""
    if log_path is not None:
        fd = os.open(log_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, f"{point.key}\t{os.getpid()}\n".encode())
        finally:
            os.close(fd)
    if point.case == "flaky" and point.frequency_hz > FLAKY_ABOVE_HZ:
        raise ZeroDivisionError(f"flaky point at\n{point.frequency_hz} Hz")
    return sdof_gains(point.case, point.frequency_hz)


def interrupting_point(point: SweepPoint, *, log_path: str, stop_hz: float) -> dict:
    """Like ``sdof_point`` but a KeyboardInterrupt (a killed sweep) at ``stop_hz``."""
    if point.frequency_hz == stop_hz:
        raise KeyboardInterrupt
    return sdof_point(point, log_path=log_path)


def calls(log_path) -> list[tuple[str, int]]:
    if not os.path.exists(log_path):
        return []
    with open(log_path) as f:
        return [(k, int(pid)) for k, pid in (line.rstrip("\n").split("\t") for line in f)]


@pytest.fixture
def points():
    return make_points(["soft", "flaky", "firm"], parse_frequency_spec("1:5:5"), amplitude_m=0.01,
                       cycles=20, base_seed=7)


# -- frequency specs ------------------------------------------------------------------------------

def test_parse_frequency_spec_linear_log_and_single():
    np.testing.assert_array_equal(parse_frequency_spec("1:5:5"), [1.0, 2.0, 3.0, 4.0, 5.0])
    log = parse_frequency_spec(" 1 : 100 : 3 : log ")
    assert log[0] == 1.0 and log[-1] == 100.0 and log[1] == pytest.approx(10.0, rel=1e-12)
    np.testing.assert_array_equal(parse_frequency_spec("2.5:2.5:1"), [2.5])
    assert parse_frequency_spec("0.5:20:40:lin").size == 40


@pytest.mark.parametrize("text, fragment", [
    ("1:5", "got 2 field(s)"),
    ("1:5:3:4:5", "got 5 field(s)"),
    ("a:5:3", "START 'a' is not a number"),
    ("1:b:3", "STOP 'b' is not a number"),
    ("nan:5:3", "START 'nan' is not finite"),
    ("1:5:x", "COUNT 'x' is not an integer"),
    ("1:5:2.5", "COUNT '2.5' is not an integer"),
    ("1:5:0", "COUNT 0 must be >= 1"),
    ("1:5:-3", "COUNT -3 must be >= 1"),
    ("5:1:3", "STOP 1.0 Hz is below START 5.0 Hz"),
    ("0:5:3", "START '0' Hz must be > 0"),
    ("-1:5:3", "START '-1' Hz must be > 0"),
    ("1:-5:3", "STOP '-5' Hz must be > 0"),
    ("1:5:1", "COUNT 1 needs START == STOP"),
    ("3:3:4", "START == STOP needs COUNT 1"),
    ("1:5:3:cubic", "spacing 'cubic' must be 'lin' or 'log'"),
])
def test_parse_frequency_spec_errors_name_the_problem(text, fragment):
    with pytest.raises(ValueError) as info:
        parse_frequency_spec(text)
    message = str(info.value)
    assert fragment in message and "\n" not in message


# -- variance gain --------------------------------------------------------------------------------

def test_variance_gain_of_a_sinusoid_is_b_over_a_with_partial_cycles():
    amplitude_m, b = 0.02, 0.37
    f_hz = 3.7
    t = np.arange(0.0, 2.9, 1e-3)            # 10.73 cycles: the record ends mid-cycle
    z = b * np.sin(2 * np.pi * f_hz * t + 0.7)
    for start_s in (0.0, 0.1234, 1.0):      # starts off the sample grid and off the phase
        assert variance_gain(t, z, amplitude_m, f_hz, start_s) == pytest.approx(b / amplitude_m, rel=1e-6)


def test_variance_gain_nonuniform_sampling_and_harmonics():
    rng = np.random.default_rng(3)
    t = np.sort(np.concatenate(([0.0], rng.uniform(0.0, 4.05, 8000))))
    f_hz, amplitude_m = 2.0, 0.05
    z = 0.3 * np.sin(2 * np.pi * f_hz * t) + 0.4 * np.cos(2 * np.pi * 3 * f_hz * t + 1.0)
    expected = math.sqrt((0.3**2 + 0.4**2)) / amplitude_m   # the harmonics are orthogonal over whole cycles
    assert variance_gain(t, z, amplitude_m, f_hz, 0.0) == pytest.approx(expected, rel=2e-5)


def test_variance_gain_uses_only_whole_cycles_after_start():
    f_hz, amplitude_m, b = 1.0, 0.01, 0.2
    t = np.arange(0.0, 8.6, 1e-3)
    z = b * np.sin(2 * np.pi * f_hz * t)
    z[t < 2.0] += 5.0 * np.exp(-t[t < 2.0])    # a "transient" before the window
    z[t > 8.2] = 100.0                           # junk in the trailing partial cycle (window ends at 8.0)
    assert variance_gain(t, z, amplitude_m, f_hz, 2.0) == pytest.approx(b / amplitude_m, rel=1e-6)
    # from t = 0 the transient counts, as it does in the dissertation's integral over the record
    assert variance_gain(t, z, amplitude_m, f_hz, 0.0) > 1.2 * b / amplitude_m


@pytest.mark.parametrize("kwargs, fragment", [
    ({"amplitude": 0.0}, "amplitude"),
    ({"frequency_hz": -1.0}, "frequency_hz"),
    ({"start_time_s": 9.5}, "start_time_s"),
    ({"start_time_s": 0.7}, "cycles"),           # 0.3 s left: less than one 1 Hz cycle
    ({"time_s": np.zeros(5)}, "shape"),
])
def test_variance_gain_rejects_bad_input(kwargs, fragment):
    t = np.linspace(0.0, 1.0, 101)
    args = {"time_s": t, "signal": np.sin(2 * np.pi * t), "amplitude": 1.0, "frequency_hz": 1.0,
            "start_time_s": 0.0, **kwargs}
    with pytest.raises(ValueError, match=fragment):
        variance_gain(**args)


# -- points and seeds -----------------------------------------------------------------------------

def test_point_key_and_seed_are_stable():
    expected = int.from_bytes(hashlib.sha256(b"rig-sweep-seed/1|7|passive|2.5").digest()[:4], "big")
    assert derive_seed(7, "passive", 2.5) == expected
    p = SweepPoint.create("passive", np.float64(2.5), 0.01, np.int64(40), base_seed=7)
    assert p.seed == expected
    assert p.key == f"passive|f=2.5|A=0.01|N=40|seed={expected}"
    assert type(p.frequency_hz) is float and type(p.cycles) is int
    assert SweepPoint.create("fixed", 2.5, 0.01, 40, base_seed=7).seed != p.seed
    assert SweepPoint.create("passive", 2.5, 0.01, 40, base_seed=8).seed != p.seed
    assert 0 <= p.seed < 2**32


@pytest.mark.parametrize("args, fragment", [
    (("", 1.0, 0.01, 10, 0), "case"),
    (("a|b", 1.0, 0.01, 10, 0), "case"),
    (("a", 0.0, 0.01, 10, 0), "frequency_hz"),
    (("a", 1.0, float("nan"), 10, 0), "amplitude_m"),
    (("a", 1.0, 0.01, 0, 0), "cycles"),
    (("a", 1.0, 0.01, 2.5, 0), "cycles"),
    (("a", 1.0, 0.01, 10, 2**32), "seed"),
])
def test_point_rejects_bad_fields(args, fragment):
    with pytest.raises(ValueError, match=fragment):
        SweepPoint(*args)


def test_make_points_rejects_duplicates():
    with pytest.raises(ValueError, match="twice"):
        make_points(["a"], [1.0, 1.0], amplitude_m=0.01, cycles=10)


# -- running sweeps -------------------------------------------------------------------------------

def check_results(results, points):
    assert [r["key"] for r in results] == [p.key for p in sorted(points, key=SweepPoint.sort_key)]
    for r in results:
        if r["case"] == "flaky" and r["frequency_hz"] > FLAKY_ABOVE_HZ:
            assert r["status"] == "failed" and r["values"] == {}
            assert r["error"] == f"ZeroDivisionError: flaky point at {r['frequency_hz']!r} Hz"
        else:
            assert r["status"] == "ok" and r["error"] is None
            assert r["values"] == sdof_gains(r["case"], r["frequency_hz"])
            assert list(r["values"]) == [*GAIN_NAMES, "z_extra"]


def test_serial_sweep_records_failures_and_resumes(tmp_path, points):
    log = str(tmp_path / "calls.log")
    fn = functools.partial(sdof_point, log_path=log)
    shuffled = points[::-1]                  # order of the input does not matter
    first = run_sweep(shuffled, fn, out_dir=tmp_path / "out", workers=1, progress=False)
    check_results(first, points)
    s = first.summary
    assert (s.total, s.computed, s.skipped, s.failed, s.mode, s.workers) == (15, 15, 0, 2, "serial", 1)
    assert len(calls(log)) == 15 and {pid for _, pid in calls(log)} == {os.getpid()}
    cache_lines = (tmp_path / "out" / CACHE_FILENAME).read_text().splitlines()
    assert len(cache_lines) == 15 and all(json.loads(line)["v"] == 1 for line in cache_lines)

    second = run_sweep(points, fn, out_dir=tmp_path / "out", workers=1, progress=False)
    assert list(second) == list(first)
    assert (second.summary.computed, second.summary.skipped, second.summary.failed) == (2, 13, 2)
    assert len(calls(log)) == 17             # only the two failed points ran again

    third = run_sweep(points, fn, out_dir=tmp_path / "out", workers=1, progress=False, retry_failed=False)
    assert list(third) == list(first) and third.summary.mode == "none"
    assert (third.summary.computed, third.summary.skipped, third.summary.failed) == (0, 15, 2)
    assert len(calls(log)) == 17


def test_resume_after_a_kill_loses_only_the_point_in_flight(tmp_path, points):
    log = str(tmp_path / "calls.log")
    out = tmp_path / "out"
    killer = functools.partial(interrupting_point, log_path=log, stop_hz=3.0)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(points, killer, out_dir=out, workers=1, progress=False)
    # points run in (case, frequency) order: "firm" at 1 and 2 Hz finished before the kill
    assert [k for k, _ in calls(log)] == [p.key for p in points[:2]]
    assert set(read_cache(out / CACHE_FILENAME)) == {p.key for p in points[:2]}
    # a line cut short by the kill (the half-written record of the next point) is ignored
    with open(out / CACHE_FILENAME, "a") as f:
        f.write('{"v": 1, "key": "firm|f=3.0|A=0.01')
    fn = functools.partial(sdof_point, log_path=log)
    results = run_sweep(points, fn, out_dir=out, workers=1, progress=False)
    check_results(results, points)
    assert results.summary.skipped == 2 and results.summary.computed == 13
    assert len(calls(log)) == 15
    assert len(read_cache(out / CACHE_FILENAME)) == 15


def test_workers_none_uses_every_core(tmp_path, points, monkeypatch):
    monkeypatch.setattr(sweep.os, "cpu_count", lambda: 1)     # one core: serial, no cluster
    results = run_sweep(points, sdof_point, out_dir=tmp_path, progress=False)
    assert results.summary.mode == "serial" and results.summary.workers == 1
    check_results(results, points)


@pytest.mark.slow
def test_sweep_on_a_local_dask_cluster_matches_serial(tmp_path, points, monkeypatch):
    from distributed import Client, LocalCluster

    serial = run_sweep(points, sdof_point, out_dir=tmp_path / "serial", workers=1, progress=False)
    log = str(tmp_path / "calls.log")
    fn = functools.partial(sdof_point, log_path=log)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=logging.ERROR,
                      scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"}) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        on_cluster = run_sweep(points, fn, out_dir=tmp_path / "dask", scheduler=address, progress=True)
        worker_pids = {pid for _, pid in calls(log)}
        assert os.getpid() not in worker_pids and 1 <= len(worker_pids) <= 2
        assert on_cluster.summary.mode == "scheduler" and on_cluster.summary.workers == 2
        # rerun on the cluster: nothing but the two failed points is computed
        again = run_sweep(points, fn, out_dir=tmp_path / "dask", scheduler=address, progress=False)
        assert len(calls(log)) == 17 and list(again) == list(on_cluster)
    assert cluster.status.name == "closed"
    assert list(on_cluster) == list(serial)
    assert (on_cluster.summary.computed, on_cluster.summary.failed) == (15, 2)

    monkeypatch.setattr(sweep.os, "cpu_count", lambda: 2)     # workers=None: one worker per core
    own = run_sweep(points, sdof_point, out_dir=tmp_path / "own", progress=False)
    assert own.summary.mode == "local-cluster" and own.summary.workers == 2
    assert list(own) == list(serial)
    # our own cluster's workers carry the hook that ends a closed worker without teardown
    with sweep.start_local_cluster(1) as cluster, Client(cluster, set_as_default=False) as client:
        hooks = client.run(lambda dask_worker: [p.name for p in dask_worker.preloads])
    assert list(hooks.values()) == [["rig.studies.sweep"]]


def test_a_closed_worker_ends_without_teardown_and_no_other(monkeypatch):
    ended, flushed = [], []
    monkeypatch.setattr(sweep.os, "_exit", ended.append)
    monkeypatch.setattr(sweep.logging, "shutdown", lambda: flushed.append(True))
    class Worker:  # what the hook reads of a distributed.Worker: its status's name
        status = types.SimpleNamespace(name="running")

    worker = Worker()
    sweep._end_closed_worker(weakref.ref(worker))   # a crash or a kill: the usual exit
    assert ended == [] and flushed == []
    worker.status.name = "closed"
    sweep._end_closed_worker(weakref.ref(worker))
    assert ended == [0] and flushed == [True]
    sweep._end_closed_worker(lambda: None)           # the worker object is gone: the usual exit
    assert ended == [0]


def test_run_sweep_rejects_bad_arguments(tmp_path, points):
    with pytest.raises(ValueError, match="exclusive"):
        run_sweep(points, sdof_point, out_dir=tmp_path, workers=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(ValueError, match="workers"):
        run_sweep(points, sdof_point, out_dir=tmp_path, workers=0)
    with pytest.raises(ValueError, match="twice"):
        run_sweep(points + points[:1], sdof_point, out_dir=tmp_path, workers=1)
    with pytest.raises(ValueError, match="scheduler"):
        run_sweep(points, sdof_point, out_dir=tmp_path, scheduler="127.0.0.1:8786")


def test_bad_return_values_are_failures(tmp_path):
    p = make_points(["a"], [1.0, 2.0, 3.0], amplitude_m=0.01, cycles=10)
    fns = {1.0: lambda: [1.0], 2.0: lambda: {"body_accel": float("inf")}, 3.0: lambda: {"x": "1"}}
    results = run_sweep(p, lambda q: fns[q.frequency_hz](), out_dir=tmp_path, workers=1, progress=False)
    assert [r["status"] for r in results] == ["failed"] * 3
    assert "expected a mapping" in results[0]["error"]
    assert "finite" in results[1]["error"] and "numbers" in results[2]["error"]


# -- outputs --------------------------------------------------------------------------------------

@pytest.mark.slow
def test_outputs_are_written_parseable_and_deterministic(tmp_path, points):
    results = run_sweep(points, sdof_point, out_dir=tmp_path, workers=1, progress=False)
    paths = write_sweep_outputs(results, tmp_path / "figs", "cmp", title="three cases")
    assert set(paths) == {"csv", "json", "png"}

    with open(paths["csv"], newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["case", "frequency_hz", "amplitude_m", "cycles", "seed", "body_accel",
                       "suspension_deflection", "tire_deflection", "z_extra", "status", "error"]
    assert len(rows) == 16
    for row, r in zip(rows[1:], results):
        assert row[0] == r["case"] and float(row[1]) == r["frequency_hz"] and int(row[4]) == r["seed"]
        if r["status"] == "ok":
            assert [float(v) for v in row[5:9]] == list(r["values"].values()) and row[9:] == ["ok", ""]
        else:
            assert row[5:9] == ["", "", "", ""] and row[9] == "failed" and row[10] == r["error"]

    doc = json.loads(paths["json"].read_text())
    assert set(doc) == {"format", "value_names", "units", "summary", "points", "curves"}
    assert doc["format"] == "rig-sweep/1"
    assert doc["units"]["body_accel"] == "(m/s^2)/m" and doc["units"]["tire_deflection"] == "m/m"
    assert doc["summary"] == {"total": 15, "ok": 13, "failed": 2}
    assert [c["label"] for c in doc["curves"]] == ["firm", "flaky", "soft"]
    flaky = doc["curves"][1]
    assert flaky["frequency_hz"] == [1.0, 2.0, 3.0]
    assert flaky["values"]["body_accel"] == [sdof_gains("flaky", f)["body_accel"] for f in (1.0, 2.0, 3.0)]
    assert load_sweep_json(paths["json"]) == list(results)

    png = paths["png"].read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    again = write_sweep_outputs(load_sweep_json(paths["json"]), tmp_path / "figs2", "cmp", title="three cases")
    for kind in ("csv", "json", "png"):
        assert again[kind].read_bytes() == paths[kind].read_bytes()


# -- the reference point function and the benchmark ------------------------------------------------

def test_linear_quarter_car_simulation_matches_its_frequency_response():
    model = LinearQuarterCar()
    for f_hz in (0.7, 1.4, 9.0):
        point = SweepPoint.create("linear", f_hz, 0.01, 30)
        simulated = linear_quarter_car_point(point, samples_per_cycle=200, model=model)
        exact = model.frequency_response(f_hz)
        for name in GAIN_NAMES:
            # FOH of the sampled cosine shrinks it by about (2 pi / 200)^2 / 12 = 8e-5
            assert simulated[name] == pytest.approx(exact[name], rel=3e-4), (f_hz, name)
    # far below the body mode the body follows the road: accel gain w^2, deflections vanish
    low = model.frequency_response(0.01)
    assert low["body_accel"] == pytest.approx((2 * math.pi * 0.01) ** 2, rel=1e-3)
    assert low["suspension_deflection"] < 1e-3 and low["tire_deflection"] < 1e-4


@pytest.mark.slow
def test_benchmark_reports_consistent_figures(tmp_path):
    fn = functools.partial(sdof_point)
    with pytest.raises(ValueError, match="n_points"):
        benchmark_sweep_scaling(fn, n_points=0)
    report = benchmark_sweep_scaling(fn, n_points=4, case="soft", cycles=10, out_dir=tmp_path,
                                     start_repeats=1)
    assert report["n_points"] == 4 and report["results_match"] and report["failed"] == 0
    for key in ("serial_s", "two_workers_s", "cluster_start_s", "cluster_stop_s"):
        assert report[key] > 0
    assert report["speedup"] == pytest.approx(report["serial_s"] / report["two_workers_s"])
    # the CPU of the 2-worker run counts the worker processes too, not only this one
    assert 0 < report["two_workers_parent_cpu_s"] < report["two_workers_cpu_s"] and report["serial_cpu_s"] > 0
    assert report["cpu_speedup_bound"] == pytest.approx(2 * report["serial_cpu_s"] / report["two_workers_cpu_s"])


def _square_or_fail(x):
    if x < 0:
        raise ValueError(f"negative input {x}")
    return x * x


@pytest.mark.slow
@pytest.mark.parametrize("workers", [1, 2])
def test_run_batch_keeps_the_order_and_raises_the_first_error(workers):
    from rig.studies.sweep import run_batch

    assert run_batch(_square_or_fail, [3, 1, 2], workers=workers) == [9, 1, 4]
    with pytest.raises(ValueError, match="negative input -2"):
        run_batch(_square_or_fail, [1, -2, 3], workers=workers)
    with pytest.raises(ValueError, match="workers or scheduler"):
        run_batch(_square_or_fail, [1], workers=2, scheduler="tcp://127.0.0.1:1")


def test_the_analysis_variance_gain_agrees_with_the_analytic_reference():
    """rig.analysis.road_tests integrates the road numerically; the reference uses A^2 n T / 2."""
    from rig.analysis.road_tests import variance_gain as numeric

    f_hz, amplitude_m, b = 2.5, 0.01, 0.037
    t = np.arange(0.0, 8.0 + 1e-9, 1e-3)                  # 20 whole cycles
    road = amplitude_m * np.sin(2 * np.pi * f_hz * t)
    z = b * np.sin(2 * np.pi * f_hz * t + 0.4)
    assert numeric(t, z, road) == pytest.approx(variance_gain(t, z, amplitude_m, f_hz, 0.0), rel=1e-4)
