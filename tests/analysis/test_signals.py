"""The signal functions on arrays (rig.analysis.signals), and that the analysis of a log is
those functions on the log's arrays (same numbers to the last bit)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rig.analysis import rig_tests
from rig.analysis.signals import (DROP_SETTLED_FRACTION, SignalError, crank_cycle_boundaries,
                                  dominant_period_s, drop_window_s, measurement_samples, rms,
                                  rms_of_finite, sine_cycle_boundaries, sine_window_s,
                                  window_samples, window_slice)
from rig.errors import RunLogError
from rig.log.reader import RunLog
from tests.analysis.test_analysis import DAQ_HZ, _write_drop_log, _write_sine_log


def test_the_log_analysis_settles_the_drop_at_the_signals_fraction():
    """One definition of "settled" (2 % of the peak envelope) for the log analysis and the arrays."""
    import inspect

    default = inspect.signature(rig_tests.drop_window).parameters["settled_fraction"].default
    assert default == DROP_SETTLED_FRACTION == 0.02


def test_rms_of_finite_equals_rms_and_subtracts():
    rng = np.random.default_rng(4)
    x, y = rng.normal(0.3, 1.0, 5000), rng.normal(-0.1, 0.5, 5000)
    assert rms_of_finite(x) == pytest.approx(rms(x), rel=1e-14)
    assert rms_of_finite(x, minus=y) == pytest.approx(rms(x - y), rel=1e-14)


def test_dominant_period_of_a_sine_and_of_too_few_samples():
    t = np.arange(4000) / 1000.0
    x = 0.2 + np.sin(2 * np.pi * 2.5 * t)
    assert dominant_period_s(t, x) == pytest.approx(0.4, rel=1e-9)
    x_gap = x.copy()
    x_gap[[10, 500]] = np.nan        # non-finite samples count as the mean
    assert dominant_period_s(t, x_gap) == pytest.approx(0.4, rel=1e-9)
    assert math.isnan(dominant_period_s(t[:7], x[:7]))
    assert math.isnan(dominant_period_s(t[:20], np.full(20, np.nan)))


def test_drop_window_of_a_monotonic_decay_on_arrays():
    t = np.arange(0, 4.0, 1 / DAQ_HZ)
    tau = 0.2
    body = np.where(t >= 1.0, np.exp(-(t - 1.0) / tau), 0.0) + 0.05
    start, end = drop_window_s(t, body, 1.0, math.inf, body_period_s=0.25)
    assert start == 1.0
    assert end == pytest.approx(1.0 + tau * math.log(50) + 0.25, abs=1.5 / DAQ_HZ)
    assert drop_window_s(t, body, 1.0, 1.5, body_period_s=0.25) == (1.0, 1.5)  # capped at the record end


def test_drop_window_refusals_on_arrays():
    t = np.arange(0, 2.0, 1 / DAQ_HZ)
    with pytest.raises(SignalError, match="no body acceleration samples after the release at 5.000 s"):
        drop_window_s(t, np.ones_like(t), 5.0, math.inf)
    with pytest.raises(SignalError, match="flat after the release"):
        drop_window_s(t, np.zeros_like(t), 1.0, math.inf)
    with pytest.raises(SignalError, match=r"2000 of the 2000 body .* are non-finite"):
        drop_window_s(t, np.where(t < 1.0, 0.0, np.nan), 1.0, math.inf)
    assert issubclass(SignalError, ValueError)


def test_drop_window_of_a_log_is_the_array_function_on_its_samples(tmp_path):
    path = tmp_path / "osc.mcap"
    body_fn = lambda t: np.where(t >= 1.0, np.exp(-1.5 * (t - 1.0)) * np.sin(2 * np.pi * 3.0 * (t - 1.0)), 0.0)
    _write_drop_log(path, body_fn, record_end_s=3.5)
    with RunLog.open(path) as log:
        accel = log.accel()
        record_end_s = log.phase_span("record")[1]
    assert rig_tests.drop_window(path) == drop_window_s(accel.time_s, accel.channels["body_accel_g"], 1.0,
                                                        record_end_s)


def test_measurement_samples_drop_stale_repeats_and_use_the_measurement_time():
    received = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    age = np.array([0.0, 0.05, 0.2, 0.05, np.nan])   # the third repeats an older measurement
    values = np.array([1.0, 2.0, 2.0, np.nan, 5.0])
    t, v = measurement_samples(received, age, values)
    assert t.tolist() == [0.0, 0.05, 0.4] and v.tolist() == [1.0, 2.0, 5.0]
    t, v = measurement_samples(received, [], values)  # no ages: measured when received
    assert t.tolist() == [0.0, 0.1, 0.2, 0.4]


def test_sine_window_on_arrays_and_of_a_log(tmp_path):
    t = np.arange(0, 11.0, 1e-3)
    theta = 1.0 + 2 * np.pi * 1.3 * t
    b = sine_cycle_boundaries(t, np.mod(theta, 2 * np.pi), 2.0, 10.0)
    assert np.allclose(np.diff(b), 1 / 1.3, atol=1e-9) and b[0] >= 2.0 and b[-1] <= 10.0
    assert sine_window_s(t, theta, 2.0, 10.0) == (float(b[0]), float(b[-1]))
    assert sine_window_s(t, theta, 2.0, 10.0, skip_fraction=0.5)[0] >= 6.0
    with pytest.raises(SignalError, match=r"excite phase \(2.000-2.500 s\) holds no whole crank revolution"):
        sine_cycle_boundaries(t, theta, 2.0, 2.5)
    # the log's window: the same function on the measured crank angle
    path = tmp_path / "sine.mcap"
    _write_sine_log(path, age_s=0.004)
    with RunLog.open(path) as log:
        status = log.topic_table("/motor/status", ("crank_angle_rad", "age_s"))
        excite = log.phase_span("excite")
    t_meas, angle = measurement_samples(status["time_s"], status["age_s"], status["crank_angle_rad"])
    assert rig_tests.sine_window(path) == sine_window_s(t_meas, angle, *excite)


def test_a_signal_error_names_the_log(tmp_path):
    path = tmp_path / "short.mcap"
    _write_sine_log(path, excite=(2.0, 2.4), end_s=3.0)
    with pytest.raises(RunLogError, match=r"short\.mcap: the excite phase \(2.000-2.400 s\) holds no whole"):
        rig_tests.sine_window(path)


@pytest.mark.parametrize("rate_hz", [None, DAQ_HZ])
def test_window_slice_selects_the_samples_of_the_mask(rate_hz):
    t = np.arange(0, 2.0, 1 / DAQ_HZ)
    for start, end in ((0.25, 1.75), (0.2502, 0.2502), (-1.0, 5.0), (1.0 + 1e-13, 1.5 - 1e-13)):
        mask = window_samples(t, start, end, rate_hz)
        index = window_slice(t, start, end, rate_hz)
        assert isinstance(index, slice)
        assert np.array_equal(t[index], t[mask])
    shuffled = t[::-1]
    assert np.array_equal(window_slice(shuffled, 0.5, 1.0, rate_hz), window_samples(shuffled, 0.5, 1.0, rate_hz))


def test_crank_boundaries_on_a_window_without_samples():
    assert crank_cycle_boundaries(np.arange(10.0), np.arange(10.0), 20.0, 30.0).size == 0


def test_rms_of_finite_takes_integer_samples_with_a_second_signal():
    x, minus = np.array([1, 2, 3, 4]), np.array([0, 1, 0, 1])
    assert rms_of_finite(x, minus) == pytest.approx(rms((x - minus).astype(float)))
