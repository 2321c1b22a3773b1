"""The MR damper design model, passivity clipping and Algorithm 5.3.1 (controllers/mr.py).

Closed-loop checks integrate the damper dynamics (5-46) here, exactly over sub-steps, with the
'true' P2 of the simulated damper given separately from the law's design model.
"""

import inspect
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers.base import DamperCurrentCommand
from controllers.mr import (AdaptiveCurrentLaw, MrDamperModel, MrNesController,
                            MrSkyhookController, VELOCITY_UNIT_M_PER_S, clip_passive_force_n,
                            p2_estimate_n, regressor, smallest_current_root_a)
from controllers.nes import mr_nes_force_n

MODEL = MrDamperModel()
P2_MIN, P2_MAX = MODEL.p2_bounds_n()
IMAX = MODEL.max_current_a


# --- design model -------------------------------------------------------------------------

def test_p2_polynomial_values_and_bounds_from_table_5_4():
    assert MODEL.p2_n(0.0) == pytest.approx(164.8)
    assert MODEL.p2_n(1.0) == pytest.approx(164.8 + 1316.5 + 1407.8 - 1562.8 + 388.8)
    assert MODEL.p2_n(2.0) == pytest.approx(164.8 + 2 * 1316.5 + 4 * 1407.8 - 8 * 1562.8
                                            + 16 * 388.8)
    # monotone on [0, 2 A]: the bounds are the end values
    assert (P2_MIN, P2_MAX) == pytest.approx((164.8, 2147.4))
    assert np.all(np.diff(MODEL.p2_n(np.linspace(0, 2, 401))) > 0)


def test_p1_positive_for_every_current():
    i = np.linspace(0.0, 10.0, 1001)
    assert np.all(MODEL.p1_per_s(i) > 0)
    assert MODEL.p1_per_s(0.0) == pytest.approx(299.7733)


def test_shape_function_against_the_formula_in_inches_per_second():
    b0, b1, b2, v0 = 5.8646, 0.0060, 0.2536, 0.6248
    for v_mps in (-1.0, -0.2, 0.0, 0.01, 0.3, 1.5):
        x = v_mps / 0.0254 - v0
        base = b0 + b1 * abs(x)
        expected = (base ** (b2 * x) - base ** (-b2 * x)) / (b0 ** (b2 * x) + b0 ** (-b2 * x))
        assert MODEL.shape(v_mps) == pytest.approx(expected, rel=1e-12, abs=1e-15)
    assert VELOCITY_UNIT_M_PER_S == 0.0254
    assert MODEL.shape(MODEL.v0_mps) == 0.0


def test_forces_are_those_of_an_automotive_damper():
    f = MODEL.steady_force_n(0.5, 1.0)
    assert 1000.0 < f < 3000.0
    assert MODEL.steady_force_n(-0.5, 1.0) == pytest.approx(-1906.7, abs=1.0)
    assert MODEL.steady_force_n(0.5, 0.0) < 0.1 * MODEL.steady_force_n(0.5, 2.0)
    # no overflow at extreme velocities
    assert math.isfinite(MODEL.steady_force_n(20.0, 2.0))


@given(st.floats(-3.0, 3.0))
def test_passive_damper_dissipates(v):
    # (v - v0) Sb(v) >= 0: the force of a passive damper never feeds energy in
    assert (v - MODEL.v0_mps) * MODEL.shape(v) >= 0.0


def test_ideal_theta_reproduces_p2_exactly():
    i = np.linspace(0.0, IMAX, 57)
    p2_hat = p2_estimate_n(i, MODEL.ideal_theta(), P2_MIN, P2_MAX, IMAX)
    np.testing.assert_allclose(p2_hat, MODEL.p2_n(i), rtol=0, atol=1e-9)
    # beta(0) = beta(imax) = 0 whatever theta: the regressor vanishes at both ends
    assert np.all(regressor(0.0, IMAX) == 0) and np.all(regressor(IMAX, IMAX) == 0)


def test_model_rejects_bad_values():
    with pytest.raises(ValueError, match="max_current_a"):
        MrDamperModel(max_current_a=0.0)
    with pytest.raises(ValueError, match="P1"):
        MrDamperModel(p1_coefficients_per_s=(1.0, -10.0, 0.0))
    with pytest.raises(ValueError, match="b0"):
        MrDamperModel(b0=0.5)


# --- passivity clipping --------------------------------------------------------------------

@given(st.floats(-5000.0, 5000.0), st.floats(-2.0, 2.0))
def test_clipping_never_asks_for_an_active_force(fd, v):
    clipped = clip_passive_force_n(fd, v, MODEL)
    sb = MODEL.shape(v)
    assert clipped * sb >= 0.0
    low, high = sorted((sb * P2_MIN, sb * P2_MAX))
    assert low - 1e-9 <= clipped <= high + 1e-9
    if low <= fd <= high:
        assert clipped == fd


def test_clipping_picks_the_nearest_passive_force():
    v = 0.3
    sb = MODEL.shape(v)
    assert clip_passive_force_n(-800.0, v, MODEL) == pytest.approx(sb * P2_MIN)   # wrong sign
    assert clip_passive_force_n(1e5, v, MODEL) == pytest.approx(sb * P2_MAX)      # too large
    assert clip_passive_force_n(-1e5, -v, MODEL) == pytest.approx(MODEL.shape(-v) * P2_MAX)


# --- current --------------------------------------------------------------------------------

@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0))
def test_smallest_root_is_a_root_and_the_smallest(fraction, d0, d1, d2):
    theta = MODEL.ideal_theta() + np.array([500.0 * d0, 250.0 * d1, 125.0 * d2])
    ratio = P2_MIN + fraction * (P2_MAX - P2_MIN)
    ic = smallest_current_root_a(ratio, theta, P2_MIN, P2_MAX, IMAX)
    assert 0.0 <= ic <= IMAX
    assert p2_estimate_n(ic, theta, P2_MIN, P2_MAX, IMAX) == pytest.approx(ratio, abs=1e-6)
    below = np.linspace(0.0, ic, 400)[:-1]
    assert np.all(p2_estimate_n(below, theta, P2_MIN, P2_MAX, IMAX) - ratio <= 1e-6)


def test_static_inverse_reproduces_the_desired_force():
    law = AdaptiveCurrentLaw(MODEL, adaptation_gain_per_a4_s=0.0)
    for v, fd in ((0.3, 1500.0), (-0.4, -900.0), (0.05, 300.0), (1.0, 2000.0)):
        step = law.update(fd, v, None, 1e-3)
        assert 0.0 < step.current_a < IMAX
        assert MODEL.steady_force_n(v, step.current_a) == pytest.approx(fd, rel=1e-9)
    assert law.update(-800.0, 0.3, None, 1e-3).current_a == 0.0       # active: off
    assert law.update(1e5, 0.3, None, 1e-3).current_a == pytest.approx(IMAX)


@settings(max_examples=200, deadline=None)
@given(st.floats(-1e5, 1e5), st.floats(-3.0, 3.0), st.floats(-1e4, 1e4))
def test_adaptive_current_always_in_range(fd, v, measured):
    law = AdaptiveCurrentLaw(MODEL, adaptation_gain_per_a4_s=50.0)
    for _ in range(3):
        step = law.update(fd, v, measured, 1e-3)
        assert 0.0 <= step.current_a <= IMAX
        assert step.clipped_force_n * MODEL.shape(v) >= 0.0


def _true_p2(theta_true):
    return lambda i: float(p2_estimate_n(i, theta_true, P2_MIN, P2_MAX, IMAX))


def _simulate_prescribed(law, p2_true, duration_s, period_s=1e-3, substeps=5):
    """Damper (5-46) with the true P2 driven at a prescribed velocity, desired force fd(t)."""
    force = 0.0
    rows = []
    for k in range(int(round(duration_s / period_s))):
        t = k * period_s
        v = 0.3 * math.sin(2 * math.pi * 1.5 * t) + 0.05 * math.sin(2 * math.pi * 10 * t)
        fd = 1500.0 * math.sin(2 * math.pi * 1.5 * t + 0.5)
        step = law.update(fd, v, force, period_s)
        p2 = p2_true(step.current_a)
        rate = float(MODEL.p1_per_s(step.current_a))
        h = period_s / substeps
        for j in range(substeps):
            tj = t + (j + 0.5) * h
            vj = 0.3 * math.sin(2 * math.pi * 1.5 * tj) + 0.05 * math.sin(2 * math.pi * 10 * tj)
            target = MODEL.shape(vj) * p2
            force = target + (force - target) * math.exp(-rate * h)
        rows.append((t, step.clipped_force_n, force, step.current_a, *step.theta))
    return np.array(rows)


def test_adaptation_reduces_the_tracking_error_of_a_mismatched_damper():
    # the simulated damper's P2 is 300 N stronger at 1 A than the design model's
    theta_true = MODEL.ideal_theta() + np.array([-300.0, 0.0, 0.0])
    static = _simulate_prescribed(AdaptiveCurrentLaw(MODEL, 0.0), _true_p2(theta_true), 3.0)
    adaptive = _simulate_prescribed(AdaptiveCurrentLaw(MODEL, 3.0), _true_p2(theta_true), 3.0)

    def rms_error(rows, start_s):
        m = rows[:, 0] >= start_s
        return float(np.sqrt(np.mean((rows[m, 2] - rows[m, 1]) ** 2)))

    assert rms_error(static, 2.0) > 150.0                  # the bias of a wrong model
    assert rms_error(adaptive, 2.0) < 0.25 * rms_error(static, 2.0)
    assert rms_error(adaptive, 2.0) < rms_error(adaptive, 0.0)
    # the estimate moved towards the truth
    assert adaptive[-1, 4] < MODEL.ideal_theta()[0] - 100.0
    assert np.all((adaptive[:, 3] >= 0.0) & (adaptive[:, 3] <= IMAX))


def test_estimates_stay_bounded_and_projection_holds():
    law = AdaptiveCurrentLaw(MODEL, adaptation_gain_per_a4_s=1.0)
    rows = _simulate_prescribed(law, MODEL.p2_n, 6.0)
    deviation = np.abs(rows[:, 4:7] - MODEL.ideal_theta())
    bound = law.parameter_bound_n / IMAX ** np.arange(2, 5)
    # exact model: the estimate wanders only a little (lag bias) and stays well inside the box
    assert np.all(deviation < 0.25 * bound)
    # an absurd gain is held by the projection box
    wild = AdaptiveCurrentLaw(MODEL, adaptation_gain_per_a4_s=1e6)
    rows = _simulate_prescribed(wild, MODEL.p2_n, 0.5)
    assert np.all(np.abs(rows[:, 4:7] - MODEL.ideal_theta()) <= bound * (1 + 1e-12))
    assert np.all(np.isfinite(rows))


def _simulate_nes_mass(law, duration_s, period_s=1e-3, substeps=10, mass_kg=10.0,
                       stiffness_n_per_m=3000.0, free_length_m=0.4556):
    """A control mass on a spring, driven by a known force, the MR damper tracking (5-48)."""
    force = 0.0
    d, v = free_length_m, 0.0
    rows = []
    for k in range(int(round(duration_s / period_s))):
        t = k * period_s
        fdh = mr_nes_force_n(d, 1000.0, 30.0, free_length_m)
        step = law.update(-fdh, v, force, period_s)
        p2 = float(MODEL.p2_n(step.current_a))
        rate = float(MODEL.p1_per_s(step.current_a))
        h = period_s / substeps
        for j in range(substeps):
            tj = t + j * h
            target = MODEL.shape(v) * p2
            force = target + (force - target) * math.exp(-rate * h)
            drive = (900.0 * math.sin(2 * math.pi * 1.5 * tj)
                     + 300.0 * math.sin(2 * math.pi * 8 * tj))
            v += (-force - stiffness_n_per_m * (d - free_length_m) + drive) / mass_kg * h
            d += v * h
        rows.append((t, step.current_a, d - free_length_m, *step.theta))
    return np.array(rows)


def test_horizontal_damper_tracking_the_nes_force_is_mostly_bang_bang():
    law = AdaptiveCurrentLaw(MODEL, adaptation_gain_per_a4_s=1.0)
    rows = _simulate_nes_mass(law, 3.0)
    current = rows[:, 1]
    assert np.all((current >= 0.0) & (current <= IMAX))
    at_limits = np.mean((current <= 1e-9) | (current >= IMAX - 1e-9))
    assert at_limits > 0.8
    assert 0.02 < np.mean(current >= IMAX - 1e-9) < 0.98          # both limits are used
    assert np.max(np.abs(rows[:, 2])) < 0.15                        # bounded travel
    bound = law.parameter_bound_n / IMAX ** np.arange(2, 5)
    assert np.all(np.abs(rows[:, 3:6] - MODEL.ideal_theta()) < 0.5 * bound)


# --- the two cases --------------------------------------------------------------------------

def test_mr_skyhook_locks_and_pulls_a_rising_body_down():
    law = MrSkyhookController(skyhook_damping_n_s_per_m=2000.0, lock_position_m=0.42)
    out = law.update(0.0, 1e-3, {"body_velocity_mps": 0.5, "suspension_velocity_mps": 0.3,
                                 "vertical_force_n": 0.0})
    assert out.strut.mode == "lock" and out.strut.position_m == 0.42
    assert isinstance(out.setpoint, DamperCurrentCommand)
    assert out.setpoint.horizontal_current_a == 0.0
    assert out.diagnostics["desired_force_n"] == pytest.approx(-1000.0)
    assert out.diagnostics["clipped_force_n"] == pytest.approx(-1000.0)
    i = out.setpoint.vertical_current_a
    assert MODEL.steady_force_n(0.3, i) == pytest.approx(1000.0, rel=1e-6)   # tension 1 kN
    # suspension compressing: the damper can only push up, so the current goes to zero
    out = law.update(0.001, 1e-3, {"body_velocity_mps": 0.5, "suspension_velocity_mps": -0.3,
                                   "vertical_force_n": 0.0})
    assert out.setpoint.vertical_current_a == 0.0
    assert out.diagnostics["clipped_force_n"] > 0.0


def test_mr_nes_brakes_only_motion_away_from_the_free_length():
    law = MrNesController(nes_force_n=1000.0, nes_rate_per_m=30.0, free_length_m=0.45)
    base = {"body_velocity_mps": 0.0, "suspension_velocity_mps": 0.0, "vertical_force_n": 0.0,
            "strut_force_n": 0.0}
    away = law.update(0.0, 1e-3, {**base, "strut_position_m": 0.38, "strut_velocity_mps": -0.3})
    assert away.strut.mode == "release"
    expected = 1000.0 * math.sinh(30.0 * 0.07)
    assert away.diagnostics["horizontal_desired_force_n"] == pytest.approx(expected)
    assert away.setpoint.horizontal_current_a == pytest.approx(IMAX)   # saturated: bang
    assert away.diagnostics["horizontal_clipped_force_n"] > 0.0      # pushes back towards l0d
    back = law.update(0.001, 1e-3, {**base, "strut_position_m": 0.38, "strut_velocity_mps": 0.3})
    assert back.setpoint.horizontal_current_a == 0.0
    for name in ("vertical_current_a", "horizontal_theta0_n_per_a2", "vertical_tracking_error_n"):
        assert name in back.diagnostics


@pytest.mark.parametrize("cls", [MrSkyhookController, MrNesController])
def test_parameters_match_the_constructor(cls):
    keywords = set(inspect.signature(cls.__init__).parameters) - {"self"}
    assert {p.name for p in cls.parameters} == keywords
    defaults = {k: v.default for k, v in inspect.signature(cls.__init__).parameters.items()
                if k != "self"}
    for p in cls.parameters:
        assert defaults[p.name] == p.default and p.unit and p.description


@pytest.mark.parametrize("kwargs, name", [
    ({"skyhook_damping_n_s_per_m": -1.0}, "skyhook_damping_n_s_per_m"),
    ({"max_current_a": 0.0}, "max_current_a"),
    ({"adaptation_gain_per_a4_s": -1.0}, "adaptation_gain_per_a4_s"),
    ({"parameter_bound_n": math.nan}, "parameter_bound_n"),
    ({"lock_position_m": math.inf}, "lock_position_m"),
])
def test_bad_parameters_raise(kwargs, name):
    with pytest.raises(ValueError, match=name):
        MrSkyhookController(**kwargs)
    with pytest.raises(ValueError, match="nes_rate_per_m"):
        MrNesController(nes_rate_per_m=0.0)


def test_non_finite_inputs_turn_the_damper_off_and_freeze_the_estimate():
    law = AdaptiveCurrentLaw(MODEL, adaptation_gain_per_a4_s=5.0)
    before = law.theta.copy()
    for fd, v, f in ((math.nan, 0.3, 0.0), (500.0, math.nan, 0.0), (500.0, 0.3, math.nan)):
        step = law.update(fd, v, f, 1e-3)
        assert 0.0 <= step.current_a <= IMAX
        np.testing.assert_array_equal(law.theta, before)
    assert law.update(math.nan, 0.3, 0.0, 1e-3).current_a == 0.0
