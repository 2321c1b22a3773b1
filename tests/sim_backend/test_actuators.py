"""Force elements of the vehicle plant (sim_backend.actuators) against the published equations.

The expected values are computed here from Table 5-2 / 5-4 as printed and the unit reading
documented in sim_backend/vehicle_params.yaml (P2 in N, Sb's velocity in in/s), not through the
module's constants.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_backend.actuators import (HydraulicActuator, MRDamper, hydraulic_pressure_rate,
                                   hydraulic_pressure_step, hydraulic_steady_pressure_pa,
                                   mr_force_rate, mr_force_step, mr_shape, mr_steady_force_n,
                                   spool_rate, spool_step)
from sim_backend.vehicle_params import hydraulic_constants, load_vehicle_params, mr_constants

# Table 5-2 (line 4667)
ALPHA, BETA, GAMMA, TAU, PS, AREA = 4.515e13, 1.0, 1.545e9, 1.0 / 30.0, 10342500.0, 3.35e-4
K_VALVE = 1e-3                     # assumption of vehicle_params.yaml
# Table 5-4 (line 4971), velocity in in/s, force in N
A = (164.8, 1316.5, 1407.8, -1562.8, 388.8)
B0, B1, B2, V0_IN_S = 5.8646, 0.0060, 0.2536, 0.6248
H0, H1, H2 = 299.7733, -210.32, 566.0
INCH_M = 0.0254


def table_p2(i):
    return sum(a * i ** k for k, a in enumerate(A))


def table_sb(v_mps):
    """5-40 with the powers as printed, velocity converted to in/s."""
    vr = v_mps / INCH_M - V0_IN_S
    base = B0 + B1 * abs(vr)
    return (base ** (B2 * vr) - base ** (-B2 * vr)) / (B0 ** (B2 * vr) + B0 ** (-B2 * vr))


def table_p1(i):
    return H0 + H1 * i + H2 * i * i


@pytest.fixture(scope="module")
def params():
    return load_vehicle_params()


@pytest.fixture(scope="module")
def hyd(params):
    return hydraulic_constants(params)


@pytest.fixture(scope="module")
def mr(params):
    return mr_constants(params)


# ---------------------------------------------------------------- hydraulic actuator
def test_constants_are_table_5_2(hyd):
    np.testing.assert_allclose(hyd[:7], [ALPHA, BETA, GAMMA, TAU, PS, AREA, K_VALVE], rtol=1e-15)


@pytest.mark.parametrize("current_a", [1e-3, 1.5e-3, -2e-3, 0.05])
def test_blocked_piston_pressure_tends_to_steady_state_of_5_4(params, current_a):
    # beta PL = gamma xv sqrt(Ps - sgn(xv) PL), xv = K u: a quadratic in sqrt(Ps - |PL|)
    g = GAMMA * K_VALVE * abs(current_a)
    root = (-g + math.sqrt(g * g + 4 * BETA ** 2 * PS)) / (2 * BETA)
    expected = math.copysign(PS - root ** 2, current_a)
    act = HydraulicActuator(params)
    for _ in range(40000):                       # 40 s at 1 ms (slowest rate 1.3 1/s)
        act.step(1e-3, current_a, 0.0)
    assert act.spool_m == pytest.approx(K_VALVE * current_a, rel=1e-12)
    assert act.pressure_pa == pytest.approx(expected, rel=1e-9)
    assert act.force_n == pytest.approx(AREA * expected, rel=1e-9)
    assert hydraulic_steady_pressure_pa(current_a, act.constants) == pytest.approx(expected, rel=1e-12)
    # and it is where the rate of 5-4 vanishes
    rate = hydraulic_pressure_rate(act.pressure_pa, act.spool_m, 0.0, act.constants)
    assert abs(rate) < 1e-6 * BETA * PS


def test_half_supply_pressure_needs_milliamps(hyd):
    # the scale the assumption K = 1 mm/A implies: PL = Ps/2 at gamma K u = sqrt(Ps/2) beta
    u = math.sqrt(PS / 2) * BETA / (GAMMA * K_VALVE)
    assert hydraulic_steady_pressure_pa(u, hyd) == pytest.approx(PS / 2, rel=1e-12)
    assert 1e-3 < u < 2e-3


@pytest.mark.parametrize("pl, xv, vp", [
    (0.0, 1e-3, 0.0), (5e6, 2e-4, 0.3), (-8e6, -5e-4, -0.7), (9.9e6, 1e-3, -0.2),
    (1.2e7, 3e-4, 0.0), (-1.1e7, 2e-3, 0.1), (2e6, 0.0, 0.5), (1.0e7, 1e-6, 0.0),
])
def test_pressure_step_is_backward_euler_of_5_4(hyd, pl, xv, vp):
    no_relief = hyd.copy()
    no_relief[7] = 1e12
    h = 1e-4
    new = hydraulic_pressure_step(pl, xv, vp, h, no_relief)
    residual = new - pl - h * hydraulic_pressure_rate(new, xv, vp, no_relief)
    assert abs(residual) < 1e-6                  # Pa, on pressures of 1e6-1e7 Pa


def test_pressure_step_stable_where_explicit_euler_is_not(hyd):
    # blocked at 1 A the steady state sits 45 Pa below Ps, local rate ~1e5 1/s: h rate ~ 11
    u = 1.0
    expected = hydraulic_steady_pressure_pa(u, hyd)
    assert PS - expected == pytest.approx((BETA * PS / (GAMMA * K_VALVE * u)) ** 2, rel=1e-3)
    pl_implicit = pl_explicit = expected - 1e3
    xv = K_VALVE * u
    for _ in range(50):
        pl_implicit = hydraulic_pressure_step(pl_implicit, xv, 0.0, 1e-4, hyd)
        pl_explicit = pl_explicit + 1e-4 * hydraulic_pressure_rate(pl_explicit, xv, 0.0, hyd)
    assert pl_implicit == pytest.approx(expected, abs=1e-3)
    assert abs(pl_explicit - expected) > 10.0   # explicit Euler chatters around it


def test_closed_valve_oil_column(hyd):
    # xv = 0: PL' = -alpha A vp - beta PL, so PL(t) = -alpha A vp (1 - exp(-beta t)) / beta
    vp, t_end, h = 0.02, 0.01, 1e-5
    pl = 0.0
    for _ in range(int(round(t_end / h))):
        pl = hydraulic_pressure_step(pl, 0.0, vp, h, hyd)
    exact = -ALPHA * AREA * vp * (1 - math.exp(-BETA * t_end)) / BETA
    assert pl == pytest.approx(exact, rel=1e-4)
    # the oil column's stiffness: alpha A^2 = 5.07e6 N/m
    assert AREA * pl / (vp * t_end) == pytest.approx(-ALPHA * AREA ** 2, rel=1e-2)


def test_relief_limits_pressure(hyd):
    pl = 0.0
    for _ in range(1000):
        pl = hydraulic_pressure_step(pl, 0.0, 0.5, 1e-4, hyd)
    assert pl == -hyd[7] == -PS
    act = HydraulicActuator()
    for _ in range(100):
        act.step(1e-3, 0.0, -1.0)
    assert act.force_n == pytest.approx(AREA * PS)


def test_spool_follows_first_order_lag(hyd):
    xv, h = 0.0, 1e-3
    for _ in range(50):
        xv = spool_step(xv, 2.0, math.exp(-h / TAU), hyd)
    assert xv == pytest.approx(K_VALVE * 2.0 * (1 - math.exp(-0.05 / TAU)), rel=1e-12)
    assert spool_rate(0.0, 2.0, hyd) == pytest.approx(K_VALVE * 2.0 / TAU)


# ---------------------------------------------------------------- MR damper
def test_mr_constants_are_table_5_4_in_si(mr):
    np.testing.assert_allclose(mr[:5], A)
    np.testing.assert_allclose(mr[5:9], [B0, B1 / INCH_M, B2 / INCH_M, V0_IN_S * INCH_M])
    np.testing.assert_allclose(mr[9:14], [H0, H1, H2, 0.0, 2.0])


@pytest.mark.parametrize("v", [-1.0, -0.3, -0.05, 0.0, 0.05, 0.3, 0.5, 1.0, 1.5])
@pytest.mark.parametrize("i", [0.0, 0.5, 1.0, 2.0])
def test_mr_steady_force_is_sb_times_p2(params, v, i):
    damper = MRDamper(params)
    for _ in range(100):                  # 0.1 s, P1 >= 280 1/s: exp(-28)
        damper.step(1e-3, v, i)
    expected = table_sb(v) * table_p2(i)
    assert damper.force_n == pytest.approx(expected, rel=1e-9, abs=1e-9)
    assert mr_steady_force_n(v, i, damper.constants) == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_mr_hysteresis_filter_is_first_order(mr):
    # from Fh = 0 at constant v, i: Fh(t) = Sb P2 (1 - exp(-P1 t)), 5-46
    v, i, h = 0.4, 1.2, 1e-4
    fh = 0.0
    decay = math.exp(-table_p1(i) * h)
    for _ in range(20):
        fh = mr_force_step(fh, v, i, decay, mr)
    expected = table_sb(v) * table_p2(i) * (1 - math.exp(-table_p1(i) * 20 * h))
    assert fh == pytest.approx(expected, rel=1e-12)
    # rate function = -P1 Fh + P1 Sb P2
    assert mr_force_rate(100.0, v, i, mr) == pytest.approx(
        table_p1(i) * (table_sb(v) * table_p2(i) - 100.0), rel=1e-12)


def test_mr_force_sign_follows_relative_velocity(mr):
    v0 = V0_IN_S * INCH_M
    for i in (0.0, 1.0, 2.0):
        for v in np.linspace(-2.0, 2.0, 81):
            f = mr_steady_force_n(v, i, mr)
            assert np.sign(f) == np.sign(v - v0), (v, i)
            if abs(v) > v0:                 # passive outside the offset band
                assert f * v > 0.0, (v, i)
        assert mr_steady_force_n(v0, i, mr) == pytest.approx(0.0, abs=1e-9)
    # Table 5-4's offset: at rest the damper pushes with Sb(0) P2(i), Sb(0) = -tanh(b2 v0 ln b0)
    approx_sb0 = -math.tanh(B2 * V0_IN_S * math.log(B0 + B1 * V0_IN_S))
    assert mr_shape(0.0, mr) == pytest.approx(approx_sb0, rel=1e-3)
    assert mr_shape(0.0, mr) == pytest.approx(-0.2733, abs=1e-4)


def test_mr_forces_plausible_for_an_automotive_damper(mr):
    f = mr_steady_force_n(0.5, 1.0, mr)
    assert 1000.0 < f < 3000.0
    assert f == pytest.approx(1883.0, abs=1.0)
    assert mr_steady_force_n(1.0, 2.0, mr) == pytest.approx(1.4652 * table_p2(2.0), rel=1e-3)
    # P2 rises monotonically over [0, imax] and P1 stays positive (5-44)
    i = np.linspace(0.0, 2.0, 201)
    assert np.all(np.diff(table_p2(i)) > 0)
    assert table_p1(i).min() > 279.0


def test_mr_current_clamped(params):
    a, b, c = MRDamper(params), MRDamper(params), MRDamper(params)
    for _ in range(100):
        a.step(1e-3, 0.3, 3.5)
        b.step(1e-3, 0.3, 2.0)
        c.step(1e-3, 0.3, -1.0)
    assert a.force_n == b.force_n
    assert c.force_n == pytest.approx(table_sb(0.3) * table_p2(0.0), rel=1e-9)


def test_rates_match_steps_for_small_steps(hyd, mr):
    h = 1e-8
    pl, xv, vp = 3e6, 4e-4, 0.2
    assert (hydraulic_pressure_step(pl, xv, vp, h, hyd) - pl) / h == pytest.approx(
        hydraulic_pressure_rate(pl, xv, vp, hyd), rel=1e-4)
    fh, v, i = 250.0, -0.2, 0.7
    decay = math.exp(-table_p1(i) * h)
    assert (mr_force_step(fh, v, i, decay, mr) - fh) / h == pytest.approx(
        mr_force_rate(fh, v, i, mr), rel=1e-4)


def test_loader_refuses_nonpositive_filter_rate():
    with pytest.raises(ValueError, match="P1"):
        load_vehicle_params({"mr_h0": 10.0})


def test_steps_validate_dt(params):
    with pytest.raises(ValueError, match="dt_s"):
        HydraulicActuator(params).step(0.0, 1.0)
    with pytest.raises(ValueError, match="dt_s"):
        MRDamper(params).step(-1.0, 0.1, 1.0)
