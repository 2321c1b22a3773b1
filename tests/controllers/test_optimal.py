"""Optimal semi-active laws of chapter 2 (controllers/optimal.py and linear_quarter_car.py).

Known answers: the equations (2-2), (2-7), (2-8) written out from Table 2-1; a standard LQR with
cross weight solved here independently (scipy, ``K = R^-1 (B^T P + N^T)``); the value identity
(2-21); pointwise optimality of the clipping; a closed-loop simulation of the linear model over
the Gaussian speed hump of section 2.5.1.
"""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.linalg import solve_continuous_are

from controllers.base import ModulationCommand
from controllers.linear_quarter_car import QuarterCar2Dof, performance_index
from controllers.optimal import (
    OptimalDamperController, OptimalSequentialController, OptimalSimultaneousController,
    OptimalSpringController, STILL_MOTION, clipped_coefficient, optimal_force_gain,
    sequential_modulation,
    simultaneous_force_gains, simultaneous_modulation, single_modulation, solve_active_riccati,
    solve_residual_riccati, solve_simultaneous_riccati,
)

# Table 2-1 and section 2.5, written out here (not read from the module under test)
MS, MU, BS, KS, KT = 315.0, 37.5, 1500.0, 29500.0, 210000.0
BD_LO, BD_HI, KS_LO, KS_HI = 900.0, 1670.0, 17000.0, 30600.0
RHO1 = RHO2 = 1.0
B_IN = np.array([0.0, 1 / MS, 0.0, -1 / MU])        # x' = A x - b u
T_D = np.array([0.0, 1.0, 0.0, -1.0])
T_S = np.array([1.0, 0.0, 0.0, 0.0])
MEASUREMENT_NAMES = ("suspension_deflection_m", "body_velocity_mps", "tire_deflection_m",
                     "wheel_velocity_mps")


def a_matrix(ks, bs):
    return np.array([[0, 1, 0, -1], [-ks / MS, -bs / MS, 0, bs / MS], [0, 0, 0, 1],
                     [ks / MU, bs / MU, -KT / MU, -bs / MU]], dtype=float)


def independent_lqr(ks=KS, bs=BS):
    """Standard LQR with cross weight for u (the added element's force, N): zs'' = a.x - u/ms."""
    a = np.array([-ks / MS, -bs / MS, 0.0, bs / MS])
    q = np.outer(a, a) + np.diag([RHO1 ** 2, 0, RHO2 ** 2, 0])
    big_b = -B_IN.reshape(4, 1)
    n = (-a / MS).reshape(4, 1)
    r = np.array([[1 / MS ** 2]])
    p = solve_continuous_are(a_matrix(ks, bs), big_b, q, r, s=n)
    k = np.linalg.solve(r, big_b.T @ p + n.T)
    return p, k[0], (a_matrix(ks, bs), big_b, q, n, r)


P_REF, K_REF, LQR_REF = independent_lqr()


def total_optimal_force(x):
    """The active optimum's total suspension force (passive part included), N, pulling the
    body down when positive: u_total = passive + (-K x)."""
    x = np.asarray(x, dtype=float)
    return KS * x[0] + BS * (x[1] - x[3]) - K_REF @ x


states = st.lists(st.floats(-2.0, 2.0, allow_nan=False), min_size=4, max_size=4).map(np.array)


# ----------------------------------------------------------------------------- design model

def test_design_model_matrices_are_equations_2_2_to_2_8():
    car = QuarterCar2Dof()
    assert car == QuarterCar2Dof(315, 37.5, 1500, 29500, 210000)
    np.testing.assert_allclose(car.a_matrix(), a_matrix(KS, BS))
    np.testing.assert_allclose(car.b_vector("damper"), B_IN)
    np.testing.assert_allclose(car.b_vector("spring"), B_IN)
    np.testing.assert_allclose(car.t_vector("damper"), T_D)
    np.testing.assert_allclose(car.t_vector("spring"), T_S)
    np.testing.assert_allclose(car.road_vector(), [0, 0, -1, 0])
    # (2-8) entry by entry
    q = car.q_matrix(0.7, 1.3)
    expected = np.array([
        [0.7 ** 2 + KS ** 2 / MS ** 2, KS * BS / MS ** 2, 0, -KS * BS / MS ** 2],
        [KS * BS / MS ** 2, BS ** 2 / MS ** 2, 0, -BS ** 2 / MS ** 2],
        [0, 0, 1.3 ** 2, 0],
        [-KS * BS / MS ** 2, -BS ** 2 / MS ** 2, 0, BS ** 2 / MS ** 2]])
    np.testing.assert_allclose(q, expected, rtol=1e-12)


@given(states, st.floats(-5e3, 5e3))
def test_body_accel_is_the_second_row_of_the_state_equation_and_the_cost_is_2_3(x, u):
    car = QuarterCar2Dof()
    xdot = car.a_matrix() @ x - car.b_vector() * u
    accel = car.body_accel_mps2(x, u)
    assert accel == pytest.approx(xdot[1], rel=1e-12, abs=1e-9)
    q, n, r = car.lqr_weights(RHO1, RHO2)
    g = x @ q @ x + 2 * (x @ n[:, 0]) * u + r[0, 0] * u * u
    assert g == pytest.approx(accel ** 2 + (RHO1 * x[0]) ** 2 + (RHO2 * x[2]) ** 2,
                              rel=1e-9, abs=1e-9)


def test_performance_index_of_known_signals():
    t = np.linspace(0, 2 * np.pi, 20001)
    x = np.zeros((t.size, 4))
    x[:, 0] = np.sin(t)
    x[:, 2] = 2 * np.cos(t)
    j = performance_index(t, x, np.cos(t), 0.5, 3.0)
    assert j == pytest.approx(np.pi * (1 + 0.25 + 9.0 * 4), rel=1e-6)


def test_design_model_and_index_reject_bad_values():
    with pytest.raises(ValueError, match="body_mass_kg"):
        QuarterCar2Dof(body_mass_kg=0)
    with pytest.raises(ValueError, match="damping_n_s_per_m"):
        QuarterCar2Dof(damping_n_s_per_m=math.nan)
    with pytest.raises(ValueError, match="element"):
        QuarterCar2Dof.t_vector("inerter")
    with pytest.raises(ValueError, match="rho1_per_s2"):
        QuarterCar2Dof().q_matrix(-1, 1)
    with pytest.raises(ValueError, match="increasing"):
        performance_index([0, 0], np.zeros((2, 4)), [0, 0], 1, 1)


# ----------------------------------------------------------------------------- Riccati

def test_active_riccati_is_the_standard_lqr_with_cross_weight_and_satisfies_the_are():
    car = QuarterCar2Dof()
    p = solve_active_riccati(car, RHO1, RHO2)
    np.testing.assert_allclose(p, P_REF, rtol=1e-9, atol=1e-12)
    a, big_b, q, n, r = LQR_REF
    residual = a.T @ p + p @ a - (p @ big_b + n) @ np.linalg.solve(r, big_b.T @ p + n.T) + q
    assert np.max(np.abs(residual)) < 1e-8 * np.max(np.abs(q))
    assert np.allclose(p, p.T) and np.all(np.linalg.eigvalsh(p) > 0)
    # the dissertation's form: P_text = 2 P, Abar = A - ms b a^T, Bbar = ms^2 b b^T / 2 (2-13)
    acc = car.accel_vector()
    abar = car.a_matrix() - MS * np.outer(B_IN, acc)
    qbar = car.q_matrix(RHO1, RHO2) - np.outer(acc, acc)
    pt = 2 * p
    text_residual = abar.T @ pt + pt @ abar - pt @ (MS ** 2 / 2 * np.outer(B_IN, B_IN)) @ pt \
        + 2 * qbar
    assert np.max(np.abs(text_residual)) < 1e-8 * np.max(np.abs(q))
    # the closed loop of the active optimum is stable
    assert np.all(np.linalg.eigvals(a - big_b @ K_REF.reshape(1, 4)).real < 0)


def test_riccati_solution_does_not_depend_on_the_fixed_part_and_double_problems_reduce_to_it():
    lower = QuarterCar2Dof(damping_n_s_per_m=BD_LO, stiffness_n_per_m=KS_LO)
    p_lower = solve_active_riccati(lower, RHO1, RHO2)
    np.testing.assert_allclose(p_lower, P_REF, rtol=1e-7, atol=1e-10)
    np.testing.assert_allclose(solve_simultaneous_riccati(lower, RHO1, RHO2), P_REF,
                               rtol=1e-7, atol=1e-10)
    for element, v1 in (("damper", 0.0), ("damper", 770.0), ("spring", 13600.0)):
        np.testing.assert_allclose(solve_residual_riccati(lower, element, v1, RHO1, RHO2),
                                   P_REF, rtol=1e-7, atol=1e-10)
    # (2-69): each element of the two-input problem asks for half of the active force
    halves = simultaneous_force_gains(lower, p_lower)
    np.testing.assert_allclose(halves.sum(axis=0), optimal_force_gain(lower, p_lower), rtol=1e-9)
    np.testing.assert_allclose(halves[0], halves[1], rtol=1e-12)


UNCONSTRAINED_CASES = [(car, optimal_force_gain(car, solve_active_riccati(car, RHO1, RHO2)))
                       for car in (QuarterCar2Dof(), QuarterCar2Dof(damping_n_s_per_m=BD_LO))]


@given(states)
def test_unconstrained_single_modulation_is_the_active_lqr_theorem_2_1(x):
    for car, gain in UNCONSTRAINED_CASES:
        added_force = total_optimal_force(x) - (car.stiffness_n_per_m * x[0]
                                                + car.damping_n_s_per_m * (x[1] - x[3]))
        for element, t in (("damper", T_D), ("spring", T_S)):
            w = t @ x
            v = single_modulation(x, gain, element, math.inf)
            if abs(w) > 1e-6:
                assert v.unclipped_coefficient * w == pytest.approx(added_force, rel=1e-6,
                                                                    abs=1e-6)


# ----------------------------------------------------------------------------- clipping

@settings(max_examples=300, deadline=None)
@given(st.floats(-1e6, 1e6), st.floats(-10, 10), st.floats(0, 1e5))
def test_clipping_is_in_bounds_and_minimises_the_force_error_2_21(force, w, vmax):
    v, _ = clipped_coefficient(force, w, vmax)
    assert 0.0 <= v <= vmax
    if abs(w) <= STILL_MOTION:                   # the element does not move: v* = 0
        assert v == 0.0
        return
    grid = np.linspace(0.0, vmax, 2001)
    best = np.min((grid * w - force) ** 2)
    assert (v * w - force) ** 2 <= best * (1 + 1e-12) + 1e-9


LAWS = {cls: cls() for cls in (OptimalDamperController, OptimalSpringController,
                               OptimalSequentialController, OptimalSimultaneousController)}


@settings(max_examples=200, deadline=None)
@given(states, st.sampled_from(list(LAWS)))
def test_controllers_command_within_the_device_bounds(x, cls):
    law = LAWS[cls]
    cmd = law.update(0.0, 0.001, dict(zip(MEASUREMENT_NAMES, map(float, x))))
    d, k = cmd.setpoint.damping_n_s_per_m, cmd.setpoint.stiffness_n_per_m
    assert BD_LO <= d <= BD_HI and KS_LO <= k <= KS_HI
    assert cmd.diagnostics["fallback_nominal"] == 0.0
    if cls is OptimalDamperController:
        assert k == KS
    if cls is OptimalSpringController:
        assert d == BS
    assert cmd.diagnostics["optimal_body_force_n"] == pytest.approx(-total_optimal_force(x),
                                                                   rel=1e-7, abs=1e-6)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.sampled_from([math.nan, math.inf, -math.inf])),
                min_size=4, max_size=4),
       st.sampled_from(list(LAWS)))
def test_non_finite_or_overflowing_measurements_never_give_a_non_finite_command(values, cls):
    cmd = LAWS[cls].update(0.0, 0.001, dict(zip(MEASUREMENT_NAMES, values)))
    assert math.isfinite(cmd.setpoint.damping_n_s_per_m)
    assert math.isfinite(cmd.setpoint.stiffness_n_per_m)
    assert all(math.isfinite(v) for v in cmd.diagnostics.values())
    if not all(math.isfinite(v) for v in values):
        assert cmd.setpoint == ModulationCommand(BS, KS)
        assert cmd.diagnostics["fallback_nominal"] == 1.0


# ----------------------------------------------------------------------------- signs

def _command(law, x):
    return law.update(0.0, 0.001, dict(zip(MEASUREMENT_NAMES, map(float, x)))).setpoint


def test_damper_law_signs_on_hand_picked_states():
    law = OptimalDamperController()
    # body moving up, wheel still: the active optimum pulls the body down (skyhook-like) with
    # ~445 N per m/s, less than the softest damper gives: the lower bound
    x = [0.0, 1.0, 0.0, 0.0]
    assert 0 < total_optimal_force(x) < BD_LO * 1.0
    assert _command(law, x).damping_n_s_per_m == BD_LO
    # body moving up, suspension extending slowly (wheel rising almost as fast): the optimal
    # force per unit extension rate exceeds the hardest damper: the upper bound
    x = [0.0, 1.0, 0.0, 0.9]
    assert total_optimal_force(x) / 0.1 > BD_HI
    assert _command(law, x).damping_n_s_per_m == BD_HI
    # body moving up while the suspension compresses: a damper would push the body up, against
    # the optimum (v' <= 0, region R1): the lower bound
    x = [0.0, 1.0, 0.0, 1.5]
    assert total_optimal_force(x) > 0
    assert _command(law, x).damping_n_s_per_m == BD_LO


def test_spring_law_signs_on_hand_picked_states():
    law = OptimalSpringController()
    # body and wheel rising together, suspension extended 1 cm: the spring pulls the body
    # down, which the optimum wants far more of than the stiffest spring gives
    x = [0.01, 1.0, 0.0, 1.0]
    assert total_optimal_force(x) / 0.01 > KS_HI
    assert _command(law, x).stiffness_n_per_m == KS_HI
    # same motion with the suspension compressed: the spring pushes the body up: lower bound
    assert _command(law, [-0.01, 1.0, 0.0, 1.0]).stiffness_n_per_m == KS_LO
    # extended at rest: the optimum wants an almost free body (~315 N/m): lower bound
    x = [0.01, 0.0, 0.0, 0.0]
    assert 0 < total_optimal_force(x) / 0.01 < KS_LO
    assert _command(law, x).stiffness_n_per_m == KS_LO


# ----------------------------------------------------------------------------- double laws

LOWER = QuarterCar2Dof(damping_n_s_per_m=BD_LO, stiffness_n_per_m=KS_LO)
G_LOWER = optimal_force_gain(LOWER, P_REF)
G_HALVES = simultaneous_force_gains(LOWER, P_REF)
VD, VS = BD_HI - BD_LO, KS_HI - KS_LO


def _applied(mod, x):
    return mod.added_damping_n_s_per_m * (x[1] - x[3]) + mod.added_stiffness_n_per_m * x[0]


@settings(max_examples=200, deadline=None)
@given(st.floats(0.001, 0.05), st.floats(0.01, 1.0), st.floats(-1.0, 1.0),
       st.floats(0.05, 0.95))
def test_sequential_and_simultaneous_apply_the_same_optimal_force_without_saturation(
        deflection, rate, wheel_velocity, frac_d):
    # build a state whose added optimal force splits in halves that neither element saturates:
    # u* / (2 w_d) = frac_d * v_d,max is imposed; the spring's share then follows and is
    # required to be unsaturated as well (hypothesis rejects the rest)
    x = np.array([deflection, wheel_velocity + rate, 0.0, wheel_velocity])
    target = 2 * frac_d * VD * rate
    x[2] = (target - G_LOWER @ x) / G_LOWER[2]
    u_star = G_LOWER @ x
    assert u_star == pytest.approx(target, rel=1e-9)
    assume(0 < u_star / (2 * deflection) < VS)
    seq = sequential_modulation(x, G_LOWER, "damper", VD, VS)
    sim = simultaneous_modulation(x, G_HALVES, VD, VS)
    assert _applied(seq, x) == pytest.approx(u_star, rel=1e-9)
    assert _applied(sim, x) == pytest.approx(u_star, rel=1e-9)
    if frac_d < 0.5:                            # u* / w_d < v_d,max: the damper does it all
        assert seq.added_stiffness_n_per_m == pytest.approx(0.0, abs=1e-9)
    assert sim.added_damping_n_s_per_m == pytest.approx(frac_d * VD, rel=1e-9)


@settings(max_examples=300, deadline=None)
@given(states)
def test_sequential_is_pointwise_best_over_the_box_and_order_free(x):
    u_star = G_LOWER @ x
    seq_d = sequential_modulation(x, G_LOWER, "damper", VD, VS)
    seq_s = sequential_modulation(x, G_LOWER, "spring", VD, VS)
    sim = simultaneous_modulation(x, G_HALVES, VD, VS)
    for mod in (seq_d, seq_s, sim):
        assert 0 <= mod.added_damping_n_s_per_m <= VD and 0 <= mod.added_stiffness_n_per_m <= VS
    # the corners and a grid of the box: nothing beats the sequential law's force error
    vd, vs = np.meshgrid(np.linspace(0, VD, 41), np.linspace(0, VS, 41))
    box_best = np.min((vd * (x[1] - x[3]) + vs * x[0] - u_star) ** 2)
    tol = 1e-9 * (1 + u_star ** 2)
    err_d = (_applied(seq_d, x) - u_star) ** 2
    assert err_d <= box_best + tol
    assert err_d <= (_applied(sim, x) - u_star) ** 2 + tol
    assert _applied(seq_s, x) == pytest.approx(_applied(seq_d, x), rel=1e-9, abs=1e-6)
    # with unlimited devices the simultaneous law is the active optimum too (2-65 tight)
    free = simultaneous_modulation(x, G_HALVES, math.inf, math.inf)
    wd, ws = x[1] - x[3], x[0]
    if abs(wd) > 1e-9 and abs(ws) > 1e-9:
        assert (free.unclipped_damping_n_s_per_m * wd + free.unclipped_stiffness_n_per_m * ws
                == pytest.approx(u_star, rel=1e-6, abs=1e-6))


# ----------------------------------------------------------------------------- closed loop

SPEED_MPS = 40 * 0.44704          # 40 mph
HUMP_HEIGHT_M = 0.25
# "a gaussian function of height 25cm and spread 3.5m", "length of about 4m" (2.5.1): read as
# the Gaussian whose +-2 sigma spread is 3.5 m (sigma = 0.875 m); it is above 5 % of its height
# over 2 sigma sqrt(2 ln 20) = 4.3 m. (sigma = 3.5 m would make the hump ~15 m long.)
HUMP_SIGMA_M = 3.5 / 4
HUMP_START_M = 5.0                # distance from the start to the crest


def road_rate(t):
    s = SPEED_MPS * t - HUMP_START_M
    return -HUMP_HEIGHT_M * s / HUMP_SIGMA_M ** 2 * math.exp(-0.5 * (s / HUMP_SIGMA_M) ** 2) \
        * SPEED_MPS


A_BARE = a_matrix(0.0, 0.0)        # the car without suspension elements
L_ROAD = np.array([0.0, 0.0, -1.0, 0.0])


def simulate(law, x0=(0, 0, 0, 0), duration_s=3.0, control_dt=1e-3, substeps=2, road=True):
    """RK4 of the linear quarter car with the commanded coefficients held for each control
    period. Integrates, as extra states, J (2-3) and the (2-21) residual
    (u_total / ms - ms b^T P x)^2. ``law(x)`` returns (damping, stiffness) or ("force", u)."""
    h = control_dt / substeps
    c_vec = MS * (P_REF @ B_IN)       # u_total* = ms^2 b^T P x  (any fixed split)

    def deriv(z, t, coeffs):
        x = z[:4]
        u = coeffs[1] if coeffs[0] == "force" else coeffs[0] * (x[1] - x[3]) + coeffs[1] * x[0]
        acc = -u / MS
        dx = A_BARE @ x - B_IN * u + (L_ROAD * road_rate(t) if road else 0.0)
        g = acc * acc + (RHO1 * x[0]) ** 2 + (RHO2 * x[2]) ** 2
        return np.concatenate([dx, [g, (u / MS - c_vec @ x) ** 2]]), acc

    z = np.concatenate([np.asarray(x0, dtype=float), [0.0, 0.0]])
    times, xs, accs = [], [], []
    steps = int(round(duration_s / control_dt))
    for k in range(steps):
        t0 = k * control_dt
        coeffs = law(z[:4].copy())
        for j in range(substeps):
            t = t0 + j * h
            k1, acc = deriv(z, t, coeffs)
            times.append(t)
            xs.append(z[:4].copy())
            accs.append(acc)
            k2, _ = deriv(z + h / 2 * k1, t + h / 2, coeffs)
            k3, _ = deriv(z + h / 2 * k2, t + h / 2, coeffs)
            k4, _ = deriv(z + h * k3, t + h, coeffs)
            z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return z, (np.array(times), np.array(xs), np.array(accs))


def controller_law(controller):
    def law(x):
        cmd = controller.update(0.0, 1e-3, dict(zip(MEASUREMENT_NAMES, map(float, x))))
        return cmd.setpoint.damping_n_s_per_m, cmd.setpoint.stiffness_n_per_m
    return law


def test_value_identity_2_21_and_active_value_2_14_in_closed_loop():
    x0 = np.array([0.05, 0.3, -0.01, -0.5])
    v0 = x0 @ P_REF @ x0
    # clipped damper law: J = x0' Pa x0 - x(T)' Pa x(T) + integral of the residual (2-21)
    z, _ = simulate(controller_law(OptimalDamperController()), x0, duration_s=2.0, road=False)
    x_end = z[:4]
    assert z[4] == pytest.approx(v0 - x_end @ P_REF @ x_end + z[5], rel=1e-6)
    assert z[4] > v0                       # the constraint costs something
    # unconstrained (active) optimum: residual ~0 (only the 1 ms hold), so the cost so far and
    # the cost-to-go add up to x0' Pa x0 (2-14)
    za, _ = simulate(lambda x: ("force", total_optimal_force(x)), x0, duration_s=2.0,
                     road=False)
    assert za[5] < 1e-4 * v0
    assert za[4] + za[:4] @ P_REF @ za[:4] == pytest.approx(v0, rel=1e-4)


@pytest.mark.slow
def test_speed_hump_double_beats_best_single_beats_passive_section_2_5():
    laws = {
        "passive": lambda x: (BS, KS),
        "damper": controller_law(OptimalDamperController()),
        "spring": controller_law(OptimalSpringController()),
        "sequential": controller_law(OptimalSequentialController()),
        "sequential-spring-first": controller_law(OptimalSequentialController(
            first_element="spring")),
        "simultaneous": controller_law(OptimalSimultaneousController()),
    }
    j = {}
    for name, law in laws.items():
        z, (t, x, acc) = simulate(law, duration_s=3.0)
        j[name] = z[4]
        # the trapezoid index of the record agrees with the integrated one
        assert performance_index(t, x, acc, RHO1, RHO2) == pytest.approx(z[4], rel=1e-2)
    print("speed hump J (m^2/s^3): " + ", ".join(f"{k} {v:.2f}" for k, v in j.items()))
    best_single = min(j["damper"], j["spring"])
    assert j["passive"] > best_single > max(j["sequential"], j["simultaneous"])
    # the two double laws perform almost the same (the text's "negligible" degradation)
    assert abs(j["simultaneous"] - j["sequential"]) < 0.05 * j["sequential"]
    assert j["sequential-spring-first"] == pytest.approx(j["sequential"], rel=1e-6)


# ----------------------------------------------------------------------------- parameters

def test_controller_parameters_and_validation():
    for cls, name in ((OptimalDamperController, "optimal-damper"),
                      (OptimalSpringController, "optimal-spring"),
                      (OptimalSequentialController, "optimal-sequential"),
                      (OptimalSimultaneousController, "optimal-simultaneous")):
        assert cls.name == name
        assert cls.produced_commands == ("setpoint.modulation",)
        assert cls.required_measurements == MEASUREMENT_NAMES
        defaults = {p.name: p.default for p in cls.parameters}
        assert defaults["min_damping_n_s_per_m"] == BD_LO
        assert defaults["max_stiffness_n_per_m"] == KS_HI
        law = cls(**defaults)          # every listed parameter is a constructor keyword
        assert law.settings == defaults
        with pytest.raises(ValueError, match="min_damping_n_s_per_m"):
            cls(min_damping_n_s_per_m=2000.0)
        with pytest.raises(ValueError, match="nominal_stiffness_n_per_m"):
            cls(nominal_stiffness_n_per_m=40000.0)
        with pytest.raises(ValueError, match="rho1_per_s2"):
            cls(rho1_per_s2=math.nan)
        with pytest.raises(ValueError, match="body_mass_kg"):
            cls(body_mass_kg=0.0)
    with pytest.raises(ValueError, match="element"):
        OptimalSequentialController(first_element="inerter")
