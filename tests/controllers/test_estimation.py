"""Estimators against a truth computed here from the linear two-DOF quarter car.

Truth: for a road sine, the exact sinusoidal steady state from the model's frequency response
(no discretisation at all); for a bump and for switched coefficients, the exact discretisation
(matrix exponential, road acceleration linear between samples) of the model written out below,
independently of controllers/estimation.py. Measurements: truth plus seeded Gaussian noise
(1e-3 g rms on each accelerometer, 1e-5 m on the travel) and a constant 0.01 g bias on every
accelerometer. Error metric: rms(estimate - truth) / rms(truth) over the evaluation window
(after a warm-up), per estimated quantity.
"""

import math

import numpy as np
import pytest
from scipy.linalg import expm

from controllers.base import Commands, ModulationCommand, ValveCommand
from controllers.estimation import (STANDARD_GRAVITY, BodyStateObserver,
                                   LinearQuarterCarEstimator, _balancing, _expm)

G = 9.80665
MS, MU, BS, KS, KT = 315.0, 37.5, 1500.0, 29500.0, 210000.0
DT = 1e-3
NOISE_G, TRAVEL_NOISE_M, BIAS_G = 1e-3, 1e-5, 0.01
# road amplitudes (m) per frequency (Hz): about 1 mm of tire deflection at each
SINES = {1.0: 0.01, 3.0: 0.005, 10.0: 0.001}
KF_NAMES = ("suspension_deflection_m", "body_velocity_mps", "tire_deflection_m",
            "wheel_velocity_mps", "suspension_velocity_mps")


def model_matrix(b=BS, k=KS):
    """x = [zs - zu, zs', zu - zr, zu'], x' = A x + L zr'."""
    return np.array([[0.0, 1.0, 0.0, -1.0],
                     [-k / MS, -b / MS, 0.0, b / MS],
                     [0.0, 0.0, 0.0, 1.0],
                     [k / MU, b / MU, -KT / MU, -b / MU]])


def truth_dict(x, body_accel, wheel_accel, road_accel):
    return {"x": x, "body_accel": body_accel, "wheel_accel": wheel_accel,
            "road_accel": road_accel,
            "suspension_deflection_m": x[:, 0], "body_velocity_mps": x[:, 1],
            "tire_deflection_m": x[:, 2], "wheel_velocity_mps": x[:, 3],
            "suspension_velocity_mps": x[:, 1] - x[:, 3]}


def sine_truth(freq_hz, amplitude_m, duration_s, b=BS, k=KS):
    """Steady state for zr = amplitude cos(w t): phasors from (jw I - A)^-1."""
    t = np.arange(0.0, duration_s, DT)
    w = 2 * math.pi * freq_hz
    phasor = np.linalg.solve(1j * w * np.eye(4) - model_matrix(b, k),
                             np.array([0, 0, -1.0, 0]) * (1j * w * amplitude_m))
    e = np.exp(1j * w * t)
    x = np.real(np.outer(e, phasor))
    return truth_dict(x, np.real(1j * w * phasor[1] * e), np.real(1j * w * phasor[3] * e),
                      np.real(-w * w * amplitude_m * e))


def simulated_truth(road_accel, coefficients):
    """Exact discretisation, road acceleration linear between samples, from rest.

    road_accel: (n,) m/s^2 at the sample times; coefficients: (n, 2) damping and stiffness
    applied over the interval ending at each sample.
    """
    n = len(road_accel)
    s = np.zeros((n, 6))                      # [x1, x2, x3, x4, zr, zr']
    cache = {}
    for i in range(1, n):
        key = tuple(coefficients[i])
        if key not in cache:
            a = np.zeros((6, 6))
            a[:4, :4] = model_matrix(*key)
            a[2, 5], a[4, 5] = -1.0, 1.0
            big = np.zeros((8, 8))
            big[:6, :6] = a * DT
            big[5, 6] = DT                    # input u (road accel) at the interval's start
            big[6, 7] = 1.0                   # its rise over the interval
            e = expm(big)
            cache[key] = (e[:6, :6], e[:6, 6] - e[:6, 7], e[:6, 7])
        phi, g0, g1 = cache[key]
        s[i] = phi @ s[i - 1] + g0 * road_accel[i - 1] + g1 * road_accel[i]
    x = s[:, :4]
    body, wheel = np.empty(n), np.empty(n)
    for key in set(map(tuple, coefficients)):
        rows = np.all(coefficients == key, axis=1)
        a = model_matrix(*key)
        body[rows], wheel[rows] = x[rows] @ a[1], x[rows] @ a[3]
    truth = truth_dict(x, body, wheel, road_accel)
    truth["road_height_m"] = s[:, 4]
    return truth


def measure(truth, seed, bias_g=BIAS_G, noise_g=NOISE_G):
    rng = np.random.default_rng(seed)
    n = len(truth["body_accel"])
    return {"body_accel_g": truth["body_accel"] / G + bias_g + noise_g * rng.standard_normal(n),
            "wheel_accel_g": truth["wheel_accel"] / G + bias_g + noise_g * rng.standard_normal(n),
            "road_accel_g": truth["road_accel"] / G + bias_g + noise_g * rng.standard_normal(n),
            "suspension_travel_m": truth["x"][:, 0] + TRAVEL_NOISE_M * rng.standard_normal(n)}


def run(estimator, measurements, commands=None, keys=None):
    """Feed the samples one cycle at a time; commands: one Commands or a per-cycle list."""
    keys = keys or list(measurements)
    columns = [measurements[k] for k in keys]
    n = len(columns[0])
    names = estimator.provided_measurements
    out = {name: np.empty(n) for name in names}
    for i in range(n):
        last = commands[i] if isinstance(commands, list) else commands
        result = estimator.update(i * DT, DT, {k: float(c[i]) for k, c in zip(keys, columns)},
                                  last)
        assert set(result) == set(names)
        for name in names:
            out[name][i] = result[name]
    return out


def relative_rms(out, truth, name, start_s, stop_s=None):
    sl = slice(int(round(start_s / DT)), None if stop_s is None else int(round(stop_s / DT)))
    err = out[name][sl] - truth[name][sl]
    return math.sqrt(np.mean(err ** 2) / np.mean(truth[name][sl] ** 2))


# ---------------------------------------------------------------- the Kalman filter

@pytest.fixture(scope="module")
def sine_errors():
    """Relative rms errors (8-16 s) of both road models at each frequency."""
    errors = {}
    for freq, amp in SINES.items():
        truth = sine_truth(freq, amp, 16.0)
        meas = measure(truth, seed=int(freq * 10))
        for road_model in ("accelerometer", "process_noise"):
            out = run(LinearQuarterCarEstimator(road_model=road_model), meas)
            errors[freq, road_model] = {n: relative_rms(out, truth, n, 8.0) for n in KF_NAMES}
    return errors


# Limits (relative rms error after 10 s) about twice the measured values:
# measured 1 Hz: 0.06 / 0.8 / 0.2 / 1.2 / 0.6 %, 3 Hz: 0.07 / 2.0 / 0.2 / 0.9 / 0.2 %,
# 10 Hz: 0.25 / 10 / 0.2 / 0.8 / 0.3 % (body velocity at 10 Hz is 1/20 of the road's: its
# 0.4 mm/s error is the slow wander of the velocities' common mode, see the module docstring).
KF_LIMITS = {1.0: (0.005, 0.02, 0.005, 0.03, 0.015),
             3.0: (0.005, 0.05, 0.005, 0.02, 0.01),
             10.0: (0.01, 0.2, 0.005, 0.02, 0.01)}


@pytest.mark.slow
@pytest.mark.parametrize("freq", sorted(SINES))
def test_kalman_filter_tracks_sine_with_bias_and_noise(sine_errors, freq):
    errors = sine_errors[freq, "accelerometer"]
    for name, limit in zip(KF_NAMES, KF_LIMITS[freq]):
        assert errors[name] < limit, (freq, name, errors[name])


@pytest.mark.slow
def test_road_model_choice_accelerometer_beats_process_noise_on_tire_deflection(sine_errors):
    for freq in SINES:
        driven = sine_errors[freq, "accelerometer"]["tire_deflection_m"]
        white = sine_errors[freq, "process_noise"]["tire_deflection_m"]
        assert driven < 0.6 * white, (freq, driven, white)
    # and the white road's velocity anchor is worse for the body at the body mode's side
    assert sine_errors[1.0, "accelerometer"]["body_velocity_mps"] \
        < 0.6 * sine_errors[1.0, "process_noise"]["body_velocity_mps"]


def bump_road(n, start_s, height_m=0.05, length_s=0.25):
    """Bump zr = h (1 - cos(w (t - t0)))^2 / 4, w = 2 pi / T, on [t0, t0 + T] (acceleration
    continuous): zr'' = h w^2 (cos(w t) - cos(2 w t)) / 2."""
    t = np.arange(n) * DT - start_s
    inside = (t >= 0) & (t <= length_s)
    w = 2 * math.pi / length_s
    return np.where(inside, 0.5 * height_m * w * w * (np.cos(w * t) - np.cos(2 * w * t)), 0.0)


@pytest.mark.slow
def test_kalman_filter_tracks_a_bump():
    n = 16000
    road = bump_road(n, start_s=12.0)
    truth = simulated_truth(road, np.tile([BS, KS], (n, 1)))
    assert truth["road_height_m"].max() == pytest.approx(0.05, rel=1e-3)
    assert abs(truth["road_height_m"][-1]) < 1e-5
    out = run(LinearQuarterCarEstimator(), measure(truth, seed=7))
    # measured 0.03 / 0.7 / 0.09 / 0.4 / 0.1 %
    limits = {"suspension_deflection_m": 0.003, "body_velocity_mps": 0.02,
              "tire_deflection_m": 0.005, "wheel_velocity_mps": 0.01,
              "suspension_velocity_mps": 0.005}
    for name, limit in limits.items():
        err = relative_rms(out, truth, name, 12.0, 15.0)
        assert err < limit, (name, err)
    # at rest before the bump, with 0.01 g bias on every channel: deflections within 20 um
    rest = slice(9000, 12000)
    for name in ("suspension_deflection_m", "tire_deflection_m"):
        assert np.max(np.abs(out[name][rest] - truth[name][rest])) < 2e-5, name


@pytest.mark.slow
def test_no_drift_over_60_s_with_bias():
    truth = sine_truth(1.0, 0.01, 60.0)
    meas = measure(truth, seed=3)
    kf = LinearQuarterCarEstimator()
    out = run(kf, meas)
    for name in KF_NAMES:
        windows = [relative_rms(out, truth, name, t0, t0 + 10.0) for t0 in (10, 20, 30, 40, 50)]
        assert max(windows) < 0.03, (name, windows)
        assert windows[-1] < 2.0 * min(windows) + 0.002, (name, windows)
    assert kf.accel_bias_g == pytest.approx(
        {"body_accel_g": BIAS_G, "wheel_accel_g": BIAS_G, "road_accel_g": BIAS_G}, abs=5e-4)
    # the bias is real: integrating the body accelerometer drifts by 0.01 g * 60 s = 5.9 m/s
    naive = np.cumsum(meas["body_accel_g"]) * G * DT
    naive += truth["body_velocity_mps"][0]
    assert abs(naive[-1] - truth["body_velocity_mps"][-1]) > 5.0


@pytest.mark.slow
def test_nan_sample_does_not_poison_the_state():
    """NaN, inf and absurd samples are skipped; 1 s later the estimate equals the clean run's."""
    truth = sine_truth(3.0, 0.005, 14.0)
    clean = measure(truth, seed=5)
    dirty = {k: v.copy() for k, v in clean.items()}
    for k in dirty:
        dirty[k][8000] = np.nan               # every channel at once
    dirty["wheel_accel_g"][9000] = np.nan     # one channel
    dirty["road_accel_g"][9500] = np.inf
    dirty["suspension_travel_m"][10000:10005] = np.nan
    dirty["body_accel_g"][10500] = 1e300      # finite but no measurement
    kf = LinearQuarterCarEstimator()
    out_dirty = run(kf, dirty)
    out_clean = run(LinearQuarterCarEstimator(), clean)
    assert kf.skipped_updates == 9
    for name in KF_NAMES:
        assert np.all(np.isfinite(out_dirty[name])), name
        scale = math.sqrt(np.mean(truth[name] ** 2))
        assert np.max(np.abs(out_dirty[name][11000:] - out_clean[name][11000:])) < 0.01 * scale
        assert relative_rms(out_dirty, truth, name, 7.0) < 0.05, name


def test_first_sample_nan_and_reset():
    truth = sine_truth(1.0, 0.01, 3.0)
    meas = measure(truth, seed=9)
    meas["body_accel_g"][0] = np.nan
    kf = LinearQuarterCarEstimator()
    first = run(kf, meas)
    assert all(np.all(np.isfinite(v)) for v in first.values())
    kf.reset()
    assert kf.skipped_updates == 0
    again = run(kf, meas)
    for name in KF_NAMES:                     # reset = a fresh filter, and no randomness
        np.testing.assert_array_equal(first[name], again[name])


@pytest.mark.slow
def test_filter_uses_the_commanded_modulation():
    soft = (900.0, 17000.0)
    truth = sine_truth(3.0, 0.005, 12.0, *soft)
    meas = measure(truth, seed=11)
    right = LinearQuarterCarEstimator()
    out_right = run(right, meas, Commands(setpoint=ModulationCommand(*soft)))
    assert right.applied_coefficients == soft
    out_wrong = run(LinearQuarterCarEstimator(), meas, Commands(setpoint=ValveCommand(0.1, 0.2)))
    for name in ("tire_deflection_m", "suspension_velocity_mps", "body_velocity_mps"):
        good = relative_rms(out_right, truth, name, 6.0)
        bad = relative_rms(out_wrong, truth, name, 6.0)
        assert good < 0.05 and bad > 5 * good, (name, good, bad)


@pytest.mark.slow
def test_filter_follows_a_switched_modulation():
    """Coefficients switch every 0.5 s (a semi-active law); the filter is told each cycle."""
    n = 12000
    t = np.arange(n) * DT
    road = -(2 * math.pi * 3.0) ** 2 * 0.005 * np.cos(2 * math.pi * 3.0 * t)  # zr' mean 0
    stiff = (np.floor(t / 0.5) % 2).astype(bool)
    coefficients = np.where(stiff[:, None], [1670.0, 30600.0], [900.0, 17000.0])
    truth = simulated_truth(road, coefficients)
    meas = measure(truth, seed=13)
    commands = [Commands(setpoint=ModulationCommand(*c)) for c in coefficients]
    out = run(LinearQuarterCarEstimator(), meas, commands)
    out_nominal = run(LinearQuarterCarEstimator(), meas)
    for name in ("tire_deflection_m", "suspension_velocity_mps", "wheel_velocity_mps"):
        good = relative_rms(out, truth, name, 6.0)
        bad = relative_rms(out_nominal, truth, name, 6.0)
        assert good < 0.02 and bad > 3 * good, (name, good, bad)


@pytest.mark.parametrize("kwargs", [{"body_mass_kg": -1.0}, {"tire_stiffness_n_per_m": 0.0},
                                    {"accel_noise_g": float("nan")}, {"road_model": "white"},
                                    {"anchor_corner_hz": float("inf")}])
def test_kalman_filter_rejects_bad_parameters(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        LinearQuarterCarEstimator(**kwargs)


def test_bad_period_is_rejected():
    sample = {"body_accel_g": 0.0, "wheel_accel_g": 0.0, "road_accel_g": 0.0,
              "suspension_travel_m": 0.0}
    for estimator in (LinearQuarterCarEstimator(), BodyStateObserver()):
        with pytest.raises(ValueError, match="period_s"):
            estimator.update(0.0, 0.0, sample, None)


def test_names_follow_the_contract():
    assert LinearQuarterCarEstimator.required_measurements == (
        "body_accel_g", "wheel_accel_g", "suspension_travel_m", "road_accel_g")
    assert set(LinearQuarterCarEstimator.provided_measurements) == set(KF_NAMES)
    assert BodyStateObserver.required_measurements == (
        "body_accel_g", "wheel_accel_g", "suspension_travel_m")
    assert BodyStateObserver.provided_measurements == (
        "body_velocity_mps", "wheel_velocity_mps", "suspension_velocity_mps")
    assert STANDARD_GRAVITY == G


# ---------------------------------------------------------------- the model-free observer

OBS_NAMES = ("body_velocity_mps", "wheel_velocity_mps", "suspension_velocity_mps")
OBS_KEYS = ["body_accel_g", "wheel_accel_g", "suspension_travel_m"]


def band_limited_error(freq_hz, corner_hz=0.1, zeta=0.7):
    """|1 - H| of the documented integrator, r = f / corner."""
    r = freq_hz / corner_hz
    return math.sqrt(1 + (2 * zeta * r) ** 2) / math.sqrt((1 - r * r) ** 2 + (2 * zeta * r) ** 2)


@pytest.mark.parametrize("freq", sorted(SINES))
def test_observer_velocities_match_the_documented_band(freq):
    truth = sine_truth(freq, SINES[freq], 30.0)
    out = run(BodyStateObserver(motion_ratio=1.0), measure(truth, seed=17), keys=OBS_KEYS)
    expected = band_limited_error(freq)       # 14 % at 1 Hz, 4.7 % at 3 Hz, 1.4 % at 10 Hz
    wheel = relative_rms(out, truth, "wheel_velocity_mps", 20.0)
    assert wheel == pytest.approx(expected, rel=0.1, abs=0.003)
    body = relative_rms(out, truth, "body_velocity_mps", 20.0)
    if freq < 10:
        assert body == pytest.approx(expected, rel=0.1, abs=0.003)
    else:                                     # body isolated: 3 mm/s, noise-limited
        assert body < 0.07
    assert relative_rms(out, truth, "suspension_velocity_mps", 20.0) < 0.01


def test_observer_no_drift_over_60_s_with_bias_and_nan():
    truth = sine_truth(1.5, 0.01, 60.0)
    meas = measure(truth, seed=19)
    meas["body_accel_g"][30000] = np.nan
    meas["suspension_travel_m"][40000:40003] = np.nan
    meas["wheel_accel_g"][45000] = -1e30
    observer = BodyStateObserver()
    out = run(observer, meas, keys=OBS_KEYS)
    assert observer.skipped_updates == 5
    limits = {"body_velocity_mps": 0.11, "wheel_velocity_mps": 0.11,
              "suspension_velocity_mps": 0.005}    # theory 9.4 % at 1.5 Hz
    for name in OBS_NAMES:
        assert np.all(np.isfinite(out[name]))
        windows = [relative_rms(out, truth, name, t0, t0 + 10.0) for t0 in (20, 30, 40, 50)]
        assert max(windows) < limits[name], (name, windows)
        assert max(windows) < 1.3 * min(windows), (name, windows)


def test_observer_at_rest_stays_at_rest_when_the_strut_position_comes_late():
    """The engine feeds NaN until the first StrutStatus: the control-mass correction must wait
    for a valid position, not take 0 m as its reference (a 0.14 m step of the travel input)."""
    observer = BodyStateObserver(control_mass_ratio=0.316)
    observer.reset()
    peak = 0.0
    for k in range(400):
        meas = {"body_accel_g": 0.0, "wheel_accel_g": 0.0, "suspension_travel_m": 0.0,
                "strut_position_m": math.nan if k < 3 else 0.4556,
                "strut_velocity_mps": math.nan if k < 3 else 0.0}
        out = observer.update(k * 1e-3, 1e-3, meas, None)
        peak = max(peak, abs(out["suspension_velocity_mps"]))
    assert peak < 1e-9


def unfed_rate_error(freq_hz, crossover_hz=5.0):
    """|ev / V| of the documented strut filter for rate the accelerometers do not see:
    s^2 (s + k1) / (s^3 + k1 s^2 + k2 s + k3), k1 = 2 wc, k2 = 2 wc^2, k3 = wc^3."""
    s, wc = 2j * math.pi * freq_hz, 2 * math.pi * crossover_hz
    return abs(s * s * (s + 2 * wc) / (s ** 3 + 2 * wc * s * s + 2 * wc * wc * s + wc ** 3))


def test_observer_strut_rate_follows_the_travel():
    """3-DOF-like kinematics: the travel is 0.76 (zs - zu) plus a motion of the control mass
    the accelerometers do not see (3 mm at 0.7 Hz); its rate is recovered from the travel with
    the documented error 2 (f / fc)^2, and a wrong motion ratio costs the same fraction of the
    mis-scaled part."""
    truth = sine_truth(1.0, 0.01, 20.0)
    t = np.arange(len(truth["x"])) * DT
    w = 2 * math.pi * 0.7
    relative = 0.76 * truth["suspension_velocity_mps"]
    meas = measure(truth, seed=23)
    noise = TRAVEL_NOISE_M * np.random.default_rng(1).standard_normal(len(t))

    def error(extra_m, ratio):
        meas["suspension_travel_m"] = 0.76 * truth["x"][:, 0] + extra_m * np.sin(w * t) + noise
        rate = relative + extra_m * w * np.cos(w * t)
        out = run(BodyStateObserver(motion_ratio=ratio), meas, keys=OBS_KEYS)
        sl = slice(10000, None)
        return math.sqrt(np.mean((out["suspension_velocity_mps"][sl] - rate[sl]) ** 2))

    rms_relative = math.sqrt(np.mean(relative[10000:] ** 2))
    base = error(0.0, 0.76)
    assert base < 0.006 * rms_relative                            # measured 0.4 %
    expected_extra = unfed_rate_error(0.7) * 0.003 * w / math.sqrt(2)
    assert unfed_rate_error(0.7) == pytest.approx(2 * (0.7 / 5) ** 2, rel=0.2)
    assert math.sqrt(error(0.003, 0.76) ** 2 - base ** 2) == pytest.approx(expected_extra, rel=0.1)
    # ratio 1.0 where 0.76 is right: 0.24 of (zs' - zu') is fed in error, at 1 Hz
    expected_ratio = unfed_rate_error(1.0) * 0.24 / 0.76 * rms_relative
    assert math.sqrt(error(0.0, 1.0) ** 2 - base ** 2) == pytest.approx(expected_ratio, rel=0.1)


def test_observer_rejects_bad_parameters_and_resets():
    for kwargs in ({"corner_hz": 0.0}, {"crossover_hz": -1.0}, {"motion_ratio": float("nan")}):
        with pytest.raises(ValueError, match=next(iter(kwargs))):
            BodyStateObserver(**kwargs)
    truth = sine_truth(3.0, 0.005, 2.0)
    meas = measure(truth, seed=29)
    observer = BodyStateObserver()
    first = run(observer, meas, keys=OBS_KEYS)
    observer.reset()
    again = run(observer, meas, keys=OBS_KEYS)
    for name in OBS_NAMES:
        np.testing.assert_array_equal(first[name], again[name])


def test_matrix_exponential_matches_scipy():
    rng = np.random.default_rng(31)
    for scale in (1e-3, 0.1, 1.0, 30.0):
        m = rng.standard_normal((9, 9)) * scale
        exact = expm(m)
        np.testing.assert_allclose(_expm(m), exact, rtol=1e-10, atol=1e-12 * np.abs(exact).max())
    a, _, _, _ = LinearQuarterCarEstimator().model_matrices(BS, KS)
    m = a * DT
    np.testing.assert_allclose(_expm(m, _balancing(m)), expm(m), rtol=1e-10, atol=1e-14)
