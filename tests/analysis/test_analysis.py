"""RMS gains, analysis windows and Table 4-1 rendering, on known answers."""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest

from rig.analysis.logs import run_completion
from rig.analysis.rig_tests import ROAD_NOISE_FLOOR_G, RunResult, analyze_run, drop_window, sine_window
from rig.cli.main import main
from rig.log.recover import recover_log
from rig.analysis.signals import crank_cycle_boundaries, rms, rms_gain
from rig.errors import RunLogError
from rig.log.recorder import RunRecorder
from rig.log.reader import RunLog
from rig.analysis.tables import FORMATS, comparison_rows, render_comparison, render_table

DAQ_HZ = 2000.0
TICK_HZ = 500.0
PER_TICK = int(DAQ_HZ / TICK_HZ)


# -- rms and rms_gain ------------------------------------------------------------------------


def test_rms_of_known_signals():
    t = np.arange(1000) / 1000.0  # 5 whole cycles of 5 Hz
    assert rms(3.0 * np.sin(2 * np.pi * 5 * t)) == pytest.approx(3.0 / math.sqrt(2), rel=1e-12)
    assert rms([1.0, -1.0, 1.0, -1.0]) == 1.0
    assert rms(np.full(10, 4.2)) == pytest.approx(0.0, abs=1e-12)  # DC carries no meaning
    assert rms([2.0, 4.0]) == 1.0
    with pytest.raises(ValueError):
        rms([])
    with pytest.raises(ValueError):
        rms([1.0, float("nan")])


def test_rms_gain_of_sinusoids_over_whole_cycles_is_exact():
    t = np.arange(2000) / 2000.0
    road = 1.0 * np.sin(2 * np.pi * 4 * t)
    body = 0.5 * np.sin(2 * np.pi * 4 * t + 0.7)
    assert rms_gain(body, road) == pytest.approx(0.5, abs=1e-12)


def test_bias_does_not_change_the_gain():
    t = np.arange(2000) / 2000.0
    road = np.sin(2 * np.pi * 4 * t)
    body = 0.5 * np.sin(2 * np.pi * 4 * t)
    assert rms_gain(body + 0.37, road - 1.0) == pytest.approx(rms_gain(body, road), abs=1e-12)


def test_tda_is_wheel_minus_road():
    t = np.arange(2000) / 2000.0
    road = np.sin(2 * np.pi * 4 * t)
    wheel = 1.3 * np.sin(2 * np.pi * 4 * t)
    assert rms_gain(wheel - road, road) == pytest.approx(0.3, abs=1e-12)


def test_rms_gain_rejects_bad_input():
    with pytest.raises(ValueError, match="shape"):
        rms_gain([1.0, 2.0], [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="zero rms"):
        rms_gain([1.0, 2.0], [4.2, 4.2])


# -- synthetic logs --------------------------------------------------------------------------


def _write_sine_log(path, *, crank_hz=1.3, theta0=1.0, excite=(2.0, 10.0), end_s=11.0, age_s=0.0,
                    direction=1.0, case="fixed", body_amp=0.5, wheel=(1.2, 0.1), bias=0.3, runup_amp=5.0,
                    non_finite=(), events=()):
    """A sine run: crank angle ramp at `crank_hz`; signals locked to the crank angle.

    `events`: ``/safety/event`` records written at the end (a run stopped at `end_s`).

    Outside the excite phase the body amplitude is `runup_amp`, so a window that leaks out of
    the phase changes the gain. `non_finite`: (channel, sample index, value) to overwrite.
    """
    omega = 2 * np.pi * crank_hz
    with RunRecorder(path, 1_000_000_000, {"test": "sine", "case": case, "seed": 3}, "x: 1\n") as rec:
        rec.write("/phase", 0.0, {"name": "runup", "event": "start"})
        n_ticks = int(end_s * TICK_HZ)
        for k in range(n_ticks + 1):
            t = k / TICK_HZ
            if t == excite[0]:
                rec.write("/phase", t, {"name": "runup", "event": "end"})
                rec.write("/phase", t, {"name": "excite", "event": "start"})
            if t == excite[1]:
                rec.write("/phase", t, {"name": "excite", "event": "end"})
            if k == n_ticks:
                break
            ts = (k * PER_TICK + np.arange(PER_TICK)) / DAQ_HZ
            phi = direction * (theta0 + omega * ts)
            in_excite = (ts >= excite[0]) & (ts < excite[1])
            amp = np.where(in_excite, body_amp, runup_amp)
            block = {"body_accel_g": amp * np.sin(phi) + bias,
                     "wheel_accel_g": wheel[0] * np.sin(phi) + wheel[1] * np.cos(phi) - bias,
                     "road_accel_g": np.sin(phi) + 2 * bias}
            for channel, index, value in non_finite:
                if k * PER_TICK <= index < (k + 1) * PER_TICK:
                    block[channel][index - k * PER_TICK] = value
            rec.write("/daq/accel", t, {"first_sample_index": k * PER_TICK, "sample_rate_hz": DAQ_HZ,
                                        "overrun": False, **{c: v.tolist() for c, v in block.items()}})
            # the status at tick t was measured age_s earlier
            angle = direction * (theta0 + omega * (t - age_s))
            rec.write("/motor/status", t, {"crank_angle_rad": float(np.mod(angle + np.pi, 2 * np.pi) - np.pi),
                                            "crank_speed_rad_s": omega, "current_a": 1.0, "state": "run",
                                            "fault_code": 0, "counter": k % 256, "age_s": age_s})
        for event in events:
            rec.write("/safety/event", event["time_s"], event)
        rec.write("/run/summary", end_s, {})


def _expected_boundaries(theta0, crank_hz, start_s, end_s):
    omega = 2 * np.pi * crank_hz
    k_first = math.floor((theta0 + omega * start_s) / (2 * np.pi)) + 1
    k_last = math.floor((theta0 + omega * end_s) / (2 * np.pi))
    return (2 * np.pi * k_first - theta0) / omega, (2 * np.pi * k_last - theta0) / omega, k_last - k_first


@pytest.fixture(scope="module")
def sine_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("sine") / "sine.mcap"
    _write_sine_log(path)
    return path


def test_sine_window_lies_on_exact_crank_boundaries(sine_log):
    start, end, _ = _expected_boundaries(1.0, 1.3, 2.0, 10.0)
    got = sine_window(sine_log)
    assert got[0] == pytest.approx(start, abs=1e-9)
    assert got[1] == pytest.approx(end, abs=1e-9)
    assert 2.0 < got[0] < 2.0 + 1 / 1.3 and 10.0 - 1 / 1.3 < got[1] < 10.0


def test_sine_window_skips_a_settling_fraction(sine_log):
    start, end, _ = _expected_boundaries(1.0, 1.3, 2.0 + 0.25 * 8.0, 10.0)
    got = sine_window(sine_log, skip_fraction=0.25)
    assert got == pytest.approx((start, end), abs=1e-9)


def test_sine_window_uses_the_measurement_time_of_the_status(tmp_path):
    path = tmp_path / "aged.mcap"
    _write_sine_log(path, age_s=0.004)
    start, end, _ = _expected_boundaries(1.0, 1.3, 2.0, 10.0)
    assert sine_window(path) == pytest.approx((start, end), abs=1e-9)


def test_sine_window_with_the_crank_turning_backwards(tmp_path):
    path = tmp_path / "back.mcap"
    _write_sine_log(path, direction=-1.0)
    start, end, _ = _expected_boundaries(1.0, 1.3, 2.0, 10.0)
    assert sine_window(path) == pytest.approx((start, end), abs=1e-9)


def test_crank_boundaries_ignore_backlash_ripple():
    t = np.linspace(0, 2.2, 2201)
    theta = 2 * np.pi * 1.0 * t + 0.3 * np.sin(2 * np.pi * 7 * t)  # goes back and forth at each boundary
    b = crank_cycle_boundaries(t, theta, 0.0, 2.2)
    assert b.size == 3 and b[0] == 0.0  # 0, 2 pi, 4 pi: each counted once
    for k in (1, 2):
        i = int(np.argmax(theta >= 2 * np.pi * k))  # the first sample at or past the level
        assert t[i - 1] <= b[k] <= t[i]
        assert np.interp(b[k], t[i - 1 : i + 1], theta[i - 1 : i + 1]) == pytest.approx(2 * np.pi * k, abs=1e-9)


def test_analyze_sine_run_gives_the_known_gains(sine_log):
    result = analyze_run(sine_log)
    start, end, n_cycles = _expected_boundaries(1.0, 1.3, 2.0, 10.0)
    assert result.test == "sine" and result.case == "fixed" and result.seed == 3
    assert result.window_s == pytest.approx([start, end], abs=1e-9)
    assert result.n_cycles == n_cycles
    assert result.crank_frequency_hz == pytest.approx(1.3, rel=1e-9)
    # body 0.5 sin + bias, road sin + bias, wheel - road = 0.2 sin + 0.1 cos - bias
    assert result.road_rms_g == pytest.approx(1 / math.sqrt(2), rel=1e-3)
    assert result.cba_gain == pytest.approx(0.5, rel=1e-3)
    assert result.tda_gain == pytest.approx(math.hypot(0.2, 0.1), rel=1e-3)
    assert result.n_samples == pytest.approx((end - start) * DAQ_HZ, abs=1)


def test_analyze_run_keys(sine_log):
    d = analyze_run(sine_log).to_dict()
    promised = {"file", "test", "case", "road_rms_g", "cba_rms_g", "tda_rms_g", "cba_gain", "tda_gain", "window_s"}
    assert promised <= set(d) and {"n_cycles", "crank_frequency_hz", "seed"} <= set(d)
    assert d["seed"] == 3  # the config's integer, not the metadata's string
    json.dumps(d)


def test_sine_window_errors(tmp_path):
    short = tmp_path / "short.mcap"
    _write_sine_log(short, crank_hz=0.2, excite=(2.0, 4.0), end_s=5.0)  # less than one revolution
    with pytest.raises(RunLogError, match="no whole crank revolution"):
        sine_window(short)
    no_phase = tmp_path / "nophase.mcap"
    with RunRecorder(no_phase, 0, {"test": "sine"}, "") as rec:
        rec.write("/motor/status", 0.0, {"crank_angle_rad": 0.0, "age_s": 0.0})
        rec.write("/motor/status", 1.0, {"crank_angle_rad": 1.0, "age_s": 0.0})
    with pytest.raises(RunLogError, match="no 'excite' phase"):
        sine_window(no_phase)


def _write_drop_log(path, body_fn, *, release_s=1.0, end_s=4.0, record_end_s=None, road_fn=None, case="passive"):
    with RunRecorder(path, 0, {"test": "drop", "case": case, "seed": 1}, "") as rec:
        rec.write("/phase", 0.0, {"name": "settle", "event": "start"})
        rec.write("/phase", release_s, {"name": "settle", "event": "end"})
        rec.write("/phase", release_s, {"name": "release", "event": "start"})
        rec.write("/phase", release_s, {"name": "release", "event": "end"})
        rec.write("/phase", release_s, {"name": "record", "event": "start"})
        n_ticks = int(end_s * TICK_HZ)
        for k in range(n_ticks):
            ts = (k * PER_TICK + np.arange(PER_TICK)) / DAQ_HZ
            body = body_fn(ts)
            road = road_fn(ts) if road_fn else 0.1 * body + 0.01 * np.sin(2 * np.pi * 40 * ts)
            rec.write("/daq/accel", k / TICK_HZ, {"first_sample_index": k * PER_TICK, "sample_rate_hz": DAQ_HZ,
                                                   "overrun": False, "body_accel_g": body.tolist(),
                                                   "wheel_accel_g": (1.5 * body).tolist(), "road_accel_g": road.tolist()})
        rec.write("/phase", record_end_s if record_end_s is not None else end_s, {"name": "record", "event": "end"})


def test_drop_window_of_a_monotonic_decay(tmp_path):
    path = tmp_path / "exp.mcap"
    tau = 0.2
    _write_drop_log(path, lambda t: np.where(t >= 1.0, np.exp(-(t - 1.0) / tau), 0.0) + 0.05)
    start, end = drop_window(path, body_period_s=0.25)
    assert start == 1.0
    # |body - baseline| > 2 % of the peak (1.0) last at 1 + tau ln 50
    assert end == pytest.approx(1.0 + tau * math.log(50) + 0.25, abs=1.5 / DAQ_HZ)


def test_drop_window_is_capped_at_the_record_end(tmp_path):
    path = tmp_path / "cap.mcap"
    _write_drop_log(path, lambda t: np.where(t >= 1.0, np.exp(-(t - 1.0) / 0.2), 0.0), record_end_s=1.5)
    assert drop_window(path, body_period_s=0.25) == (1.0, 1.5)


def test_drop_window_of_a_decaying_oscillation_estimates_the_body_period(tmp_path):
    path = tmp_path / "osc.mcap"
    f_hz, sigma = 3.0, 1.5
    body_fn = lambda t: np.where(t >= 1.0, np.exp(-sigma * (t - 1.0)) * np.sin(2 * np.pi * f_hz * (t - 1.0)), 0.0)
    _write_drop_log(path, body_fn)
    with RunLog.open(path) as log:
        accel = log.accel()
    peak = np.abs(accel.body_accel_g).max()
    t_env = 1.0 + math.log(1 / (0.02 * peak)) / sigma  # the envelope crosses 2 % of the peak here
    period = 1 / f_hz
    start, end = drop_window(path)
    assert start == 1.0
    # the last exceedance lies within half a period before t_env; the period estimate within 10 %
    assert t_env - period / 2 + 0.9 * period <= end <= t_env + 1.1 * period


def test_analyze_drop_run(tmp_path):
    path = tmp_path / "drop.mcap"
    body_fn = lambda t: np.where(t >= 1.0, np.exp(-1.5 * (t - 1.0)) * np.sin(2 * np.pi * 3.0 * (t - 1.0)), 0.0)
    _write_drop_log(path, body_fn)
    result = analyze_run(path)
    start, end = drop_window(path)
    assert result.test == "drop" and result.window_s == [start, end] and result.n_cycles is None
    with RunLog.open(path) as log:
        a = log.accel()
    w = (a.time_s >= start) & (a.time_s < end)
    assert result.cba_gain == pytest.approx(np.std(a.body_accel_g[w]) / np.std(a.road_accel_g[w]), rel=1e-9)
    tda = a.wheel_accel_g[w] - a.road_accel_g[w]
    assert result.tda_gain == pytest.approx(np.std(tda) / np.std(a.road_accel_g[w]), rel=1e-9)


def test_analyze_run_refuses_an_unknown_test(tmp_path):
    path = tmp_path / "sweep.mcap"
    with RunRecorder(path, 0, {"test": "sweep"}, "") as rec:
        rec.write("/daq/accel", 0.0, {"first_sample_index": 0, "sample_rate_hz": 100.0, "overrun": False,
                                       "body_accel_g": [0.0, 1.0], "wheel_accel_g": [0.0, 1.0], "road_accel_g": [1.0, 0.0]})
    with pytest.raises(RunLogError, match="unknown test 'sweep'"):
        analyze_run(path)


# -- non-finite samples ----------------------------------------------------------------------

_DROP_BODY = lambda t: np.where(t >= 1.0, np.exp(-1.5 * (t - 1.0)) * np.sin(2 * np.pi * 3.0 * (t - 1.0)), 0.0)


def _with_nan(body_fn, *times_s):
    def fn(t):
        b = body_fn(t)
        for time_s in times_s:
            b[np.isclose(t, time_s, rtol=0, atol=0.25 / DAQ_HZ)] = np.nan
        return b
    return fn


def test_a_non_finite_sample_in_the_drop_window_is_refused_with_its_count(tmp_path):
    clean, bad = tmp_path / "clean.mcap", tmp_path / "nan.mcap"
    _write_drop_log(clean, _DROP_BODY)
    _write_drop_log(bad, _with_nan(_DROP_BODY, 1.2, 1.3005))  # wheel and road follow the body: NaN too
    # the window itself is nan-safe: the same as without the NaNs
    assert drop_window(bad, body_period_s=0.3) == drop_window(clean, body_period_s=0.3)
    assert drop_window(bad) == pytest.approx(drop_window(clean), abs=0.05)
    with pytest.raises(RunLogError, match=r"nan\.mcap: 2 of the \d+ accelerometer samples in the analysis window "
                                          r"1\.000-\d\.\d+ s are non-finite "
                                          r"\(body_accel_g 2, wheel_accel_g 2, road_accel_g 2\)$") as info:
        analyze_run(bad)
    assert "\n" not in str(info.value)


def test_non_finite_samples_outside_the_window_do_not_matter(tmp_path):
    clean, bad = tmp_path / "clean.mcap", tmp_path / "early.mcap"
    _write_drop_log(clean, _DROP_BODY)
    _write_drop_log(bad, _with_nan(_DROP_BODY, 0.2, 0.5))  # before the release: baseline only
    assert analyze_run(bad).to_dict() | {"file": ""} == analyze_run(clean).to_dict() | {"file": ""}


def test_a_drop_log_without_a_finite_body_sample_after_the_release(tmp_path):
    path = tmp_path / "allnan.mcap"
    _write_drop_log(path, lambda t: np.where(t >= 1.0, np.nan, 0.0))
    with pytest.raises(RunLogError, match=r"allnan\.mcap: \d+ of the \d+ body acceleration samples after the release "
                                          r"at 1\.000 s are non-finite"):
        analyze_run(path)


def test_non_finite_samples_in_the_sine_window_are_counted_per_channel(tmp_path):
    path = tmp_path / "sine-nan.mcap"
    i = int(5.0 * DAQ_HZ)  # inside the excite phase (2-10 s)
    _write_sine_log(path, non_finite=[("road_accel_g", i, np.nan), ("wheel_accel_g", i, np.inf),
                                      ("wheel_accel_g", i + 7, -np.inf), ("body_accel_g", 3, np.nan)])
    with pytest.raises(RunLogError, match=r"sine-nan\.mcap: 2 of the \d+ accelerometer samples in the analysis "
                                          r"window .* non-finite \(wheel_accel_g 2, road_accel_g 1\)$"):
        analyze_run(path)


def test_analyze_run_rejects_a_bad_skip_fraction(sine_log):
    with pytest.raises(ValueError, match="skip_fraction"):
        analyze_run(sine_log, skip_fraction=1.0)


# -- Table 4-1 -------------------------------------------------------------------------------


def _result(test, case, cba, tda, file="x.mcap"):
    return RunResult(file=file, test=test, case=case, road_rms_g=1.0, cba_rms_g=cba, tda_rms_g=tda,
                     cba_gain=cba, tda_gain=tda, window_s=[1.0, 2.0])


RESULTS = [
    _result("sine", "passive", 0.52, 1.05),
    _result("sine", "fixed", 0.62, 1.30),
    _result("sine", "fixed", 0.64, 1.34),  # a second seed: the cell is the mean
    _result("drop", "fixed", 0.60, 0.97),
    _result("sine", "stiff", 0.70, 1.40),
]


def test_table_text_layout():
    lines = render_table(RESULTS, "text").splitlines()
    assert lines[0].split() == ["Test", "fixed", "passive", "stiff"]
    assert lines[2].split() == ["Drop", "CBA", "0.6000", "-", "-"]
    assert lines[3].split() == ["Drop", "TDA", "0.9700", "-", "-"]
    assert lines[4].split() == ["Sinusoidal", "CBA", "0.6300", "0.5200", "0.7000"]
    assert lines[5].split() == ["Sinusoidal", "TDA", "1.3200", "1.0500", "1.4000"]
    assert len({len(line) for line in lines[:2]}) == 1  # aligned


def test_table_only_present_tests_and_markdown():
    md = render_table([_result("sine", "fixed", 0.5, 1.0)], "markdown").splitlines()
    assert md[0] == "| Test | fixed |"
    assert md[2:] == ["| Sinusoidal CBA | 0.5000 |", "| Sinusoidal TDA | 1.0000 |"]


def test_table_csv_is_table_4_1_layout():
    out = render_table(RESULTS, "csv")
    rows = list(csv.reader(io.StringIO(out)))
    assert rows[0] == ["test", "signal", "fixed", "passive", "stiff"]  # the text table's columns
    assert [r[:2] for r in rows[1:]] == [["drop", "CBA"], ["drop", "TDA"], ["sine", "CBA"], ["sine", "TDA"]]
    assert rows[1][2:] == ["0.6", "", ""]  # empty cells are empty fields
    assert [float(x) for x in rows[3][2:]] == pytest.approx([0.63, 0.52, 0.70])  # 0.63: mean of two seeds
    assert [float(x) for x in rows[4][2:]] == pytest.approx([1.32, 1.05, 1.40])
    text = render_table(RESULTS, "text").splitlines()
    assert len(rows) == len(text) - 1  # header + one row per text row (the text has a rule line)


def test_table_csv_long_and_json():
    rows = list(csv.DictReader(io.StringIO(render_table(RESULTS, "csv-long"))))
    assert list(rows[0]) == ["test", "signal", "case", "gain", "n_runs"]
    assert len(rows) == 8  # one row per filled cell
    cell = next(r for r in rows if (r["test"], r["signal"], r["case"]) == ("sine", "CBA", "fixed"))
    assert float(cell["gain"]) == pytest.approx(0.63) and cell["n_runs"] == "2"
    doc = json.loads(render_table(RESULTS, "json"))
    assert len(doc["runs"]) == 5 and doc["runs"][0]["window_s"] == [1.0, 2.0]
    assert {"test": "drop", "signal": "TDA", "case": "fixed", "gain": 0.97, "n_runs": 1} in doc["table"]
    with pytest.raises(ValueError, match="format"):
        render_table(RESULTS, "html")


PUBLISHED = {("drop", "CBA", "fixed"): 0.6206, ("drop", "TDA", "passive"): 0.9685,
             ("sinusoidal", "CBA", "fixed"): 0.6181, ("sine", "tda", "passive"): 1.0460}


def test_comparison_relative_differences():
    rows = {(r["test"], r["signal"], r["case"]): r for r in comparison_rows(RESULTS, PUBLISHED)}
    sine_cba = rows[("sine", "CBA", "fixed")]
    assert sine_cba["measured"] == pytest.approx(0.63) and sine_cba["published"] == 0.6181
    assert sine_cba["rel_diff"] == pytest.approx((0.63 - 0.6181) / 0.6181)
    assert rows[("drop", "TDA", "passive")]["measured"] is None  # published only
    assert rows[("drop", "TDA", "passive")]["rel_diff"] is None
    assert rows[("sine", "TDA", "passive")]["rel_diff"] == pytest.approx((1.05 - 1.046) / 1.046)
    assert rows[("sine", "CBA", "stiff")]["published"] is None  # measured only


@pytest.mark.parametrize("fmt", FORMATS)
def test_comparison_renders_in_every_format(fmt):
    out = render_comparison(RESULTS, PUBLISHED, fmt)
    if fmt == "json":
        doc = json.loads(out)
        row = next(r for r in doc["comparison"] if (r["test"], r["signal"], r["case"]) == ("drop", "CBA", "fixed"))
        assert row["rel_diff"] == pytest.approx((0.60 - 0.6206) / 0.6206)
    elif fmt == "csv":
        rows = list(csv.DictReader(io.StringIO(out)))
        assert list(rows[0]) == ["test", "signal", "case", "measured", "published", "rel_diff", "n_runs"]
        assert float(rows[0]["rel_diff"]) == pytest.approx((0.60 - 0.6206) / 0.6206)
    else:
        assert "-3.3 %" in out and "Sinusoidal CBA" in out and "0.6181" in out


# -- complete and incomplete runs; the road accelerometer's noise floor -----------------------


def _stop_event(t, level, signal, reason):
    return {"time_s": t, "action": "controlled_stop", "reason": reason, "signal": signal, "value": None,
            "threshold": None, "level": level}


@pytest.fixture(scope="module")
def incomplete_logs(sine_log, tmp_path_factory):
    """Sine runs cut at 6 s, inside their excite phase (2-10 s), each ended another way."""
    root = tmp_path_factory.mktemp("incomplete")
    logs = {"complete": sine_log}
    logs["supervisor"] = root / "supervisor.mcap"
    _write_sine_log(logs["supervisor"], end_s=6.0, events=[
        _stop_event(6.0, "hard", "control_strut.status_age_s", "control_strut status stale")])
    logs["interrupted"] = root / "interrupted.mcap"
    _write_sine_log(logs["interrupted"], end_s=6.0, events=[
        _stop_event(6.0, "operator", "operator", "operator interrupt (Ctrl-C or SIGTERM)")])
    logs["cut"] = root / "cut.mcap"  # no stop event, no recovery: only its phases tell
    _write_sine_log(logs["cut"], end_s=6.0)
    broken = root / "broken.mcap"  # a writer that died: a complete log cut to 60 %, recovered
    _write_sine_log(broken)
    with open(broken, "r+b") as f:
        f.truncate(int(broken.stat().st_size * 0.6))
    logs["recovered"] = root / "recovered.mcap"
    recover_log(broken, logs["recovered"])
    return logs


REASONS = {"supervisor": "supervisor: control_strut status stale at t = 6.000 s",
           "interrupted": "interrupted: operator interrupt (Ctrl-C or SIGTERM) at t = 6.000 s",
           "cut": "incomplete: the 'excite' phase has no end marker",
           "recovered": "recovered: the run was cut short, its log ends at t = "}


def test_a_run_to_its_end_is_complete(incomplete_logs):
    result = analyze_run(incomplete_logs["complete"])
    assert (result.complete, result.stop_reason) == (True, None)
    assert result.to_dict()["complete"] is True and "stop_reason" in result.to_dict()


@pytest.mark.parametrize("kind", list(REASONS))
def test_an_incomplete_run_says_why(incomplete_logs, kind):
    with RunLog.open(incomplete_logs[kind]) as log:
        complete, reason = run_completion(log)
    assert complete is False and reason.startswith(REASONS[kind]), reason
    result = analyze_run(incomplete_logs[kind])
    assert (result.complete, result.stop_reason) == (False, reason) and result.n_cycles >= 1


@pytest.mark.parametrize("kind", list(REASONS))
def test_rig_analyze_leaves_an_incomplete_run_out_unless_asked(incomplete_logs, kind, capsys):
    files = [str(incomplete_logs["complete"]), str(incomplete_logs[kind])]
    assert main(["analyze", *files, "--format", "json"]) == 0
    out, err = capsys.readouterr()
    document = json.loads(out)
    assert [r["file"] for r in document["runs"]] == files[:1]
    assert document["table"] and all(cell["n_runs"] == 1 for cell in document["table"])
    (left,) = document["left_out"]
    assert (left["file"], left["complete"]) == (files[1], False)
    assert left["stop_reason"].startswith(REASONS[kind])
    assert len(err.splitlines()) == 1 and err.startswith(f"rig: note: {files[1]} left out of the table")
    assert main(["analyze", *files, "--format", "csv"]) == 0
    rows = list(csv.reader(io.StringIO(capsys.readouterr().out)))
    assert rows[0] == ["test", "signal", "fixed"] and len(rows) == 3  # one case, the complete run's gains

    assert main(["analyze", *files, "--format", "json", "--include-incomplete"]) == 0
    out, err = capsys.readouterr()
    document = json.loads(out)
    assert [(r["file"], r["complete"]) for r in document["runs"]] == [(files[0], True), (files[1], False)]
    assert document["runs"][1]["stop_reason"].startswith(REASONS[kind])
    assert all(cell["n_runs"] == 2 for cell in document["table"]) and document["left_out"] == []
    assert err == ""


@pytest.mark.parametrize("kind", list(REASONS))
def test_rig_analyze_of_incomplete_runs_only_is_an_error_unless_asked(incomplete_logs, kind, capsys):
    path = str(incomplete_logs[kind])
    assert main(["analyze", path]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.splitlines()) == 1
    assert captured.err.startswith(f"rig: error: {path}: the run is incomplete ({REASONS[kind]}")
    assert "--include-incomplete" in captured.err
    assert main(["analyze", path, "--include-incomplete", "--format", "json"]) == 0
    assert json.loads(capsys.readouterr().out)["runs"][0]["complete"] is False


def test_the_text_output_lists_cycles_completeness_and_reason(incomplete_logs, capsys):
    files = [str(incomplete_logs["complete"]), str(incomplete_logs["supervisor"])]
    assert main(["analyze", *files, "--include-incomplete"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["Test", "fixed"]
    header = next(line for line in lines if line.startswith("File"))
    assert header.split() == ["File", "Test", "Case", "Cycles", "Complete", "Stop", "reason"]
    rows = {line.split()[0]: line.split(maxsplit=5) for line in lines if ".mcap" in line}
    assert rows["sine.mcap"][3:] == [str(analyze_run(files[0]).n_cycles), "yes", "-"]
    assert rows["supervisor.mcap"][4:] == ["no", REASONS["supervisor"]]


def test_a_road_accelerometer_below_the_noise_floor_is_refused(tmp_path, capsys):
    """A disconnected road channel: 0 V plus 1 LSB (0.0015 g) of noise."""
    rng = np.random.default_rng(1)
    body_fn = lambda t: np.where(t >= 1.0, np.exp(-1.5 * (t - 1.0)) * np.sin(2 * np.pi * 3.0 * (t - 1.0)), 0.0)
    flat = tmp_path / "flat.mcap"
    _write_drop_log(flat, body_fn, road_fn=lambda t: 0.0015 * rng.standard_normal(t.size))
    with pytest.raises(RunLogError, match="the road accelerometer reads no motion") as info:
        analyze_run(flat)
    assert str(flat) in str(info.value)
    assert main(["analyze", str(flat)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.splitlines()) == 1
    assert captured.err.startswith("rig: error: ") and "reads no motion" in captured.err
    # just above the floor it is analysed
    moving = tmp_path / "moving.mcap"
    _write_drop_log(moving, body_fn, road_fn=lambda t: 1.5 * ROAD_NOISE_FLOOR_G * np.sin(2 * np.pi * 40 * t))
    assert analyze_run(moving).road_rms_g > ROAD_NOISE_FLOOR_G


def test_road_results_carry_completeness_in_new_columns_at_the_end():
    from rig.analysis.road_tests import ROAD_COLUMNS, RoadResult, render_road_table

    old = ["file", "test", "case", "model", "force_elements", "body_accel", "suspension_deflection",
           "tire_deflection", "performance_index", "vertical_force_rms_n", "horizontal_force_rms_n",
           "control_mass_travel_m", "frequency_hz"]
    assert list(ROAD_COLUMNS) == old + ["complete", "stop_reason", "n_cycles",
                                        "iso2631_wk_rms_m_s2", "vdv_m_s1_75", "crest_factor"]  # comfort: after
    responses = {"body_accel": 1.0, "suspension_deflection": 0.5, "tire_deflection": 0.25}
    result = RoadResult("r.mcap", "road_sine", "passive", "two_dof", "none", 1, [1.0, 3.0], responses,
                        responses, responses, 2.0, frequency_hz=2.0, amplitude_m=0.01, complete=False,
                        stop_reason="interrupted: operator interrupt at t = 3.000 s", n_cycles=4)
    rows = list(csv.reader(io.StringIO(render_road_table([result], "csv"))))
    assert rows[0] == list(ROAD_COLUMNS) and rows[1][13:16] == ["false", result.stop_reason, "4"]
    run = json.loads(render_road_table([result], "json"))["runs"][0]
    assert (run["complete"], run["stop_reason"], run["n_cycles"]) == (False, result.stop_reason, 4)
    text = render_road_table([result], "text").splitlines()
    assert text[0].split()[-10:-6] == ["Cycles", "Complete", "Stop", "reason"]  # then the 3 comfort columns
    assert text[2].rsplit(maxsplit=3)[0].split(maxsplit=13)[-3:] == ["4", "no", result.stop_reason]
