"""The full-scale vehicle plants (sim_backend.vehicle) against known answers: the analytic
frequency response and modes of the linear two-DOF car, statics, an independent Lagrangian of
the three-DOF car, energy, the lock, the force elements inside the plant, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import curve_fit

from sim_backend.actuators import hydraulic_steady_pressure_pa
from sim_backend.roads import SPEED_40_MPH_MPS, RoadProfile
from sim_backend.two_dof_response import two_dof_frequency_response
from sim_backend.vehicle import VehiclePlant
from sim_backend.vehicle_params import describe_vehicle_params, load_vehicle_params, vehicle_param_names

G = 9.81


@pytest.fixture(scope="module")
def params():
    return load_vehicle_params()


# ---------------------------------------------------------------- parameters
def test_param_file_complete_with_provenance():
    table = describe_vehicle_params()
    assert tuple(table) == vehicle_param_names()
    for name, entry in table.items():
        assert entry["provenance"] in ("given", "estimated", "numerical"), name
        assert len(entry["note"]) > 20, name
    given = {"body_mass_kg": 315.0, "wheel_mass_kg": 37.5, "strut_damping_n_s_per_m": 1500.0,
             "strut_stiffness_n_per_m": 29500.0, "tire_stiffness_n_per_m": 210000.0,
             "design_control_position_m": 0.4556, "hydraulic_alpha_n_per_m5": 4.515e13,
             "supply_pressure_pa": 10342500.0, "piston_area_m2": 3.35e-4, "mr_a1": 1316.5,
             "mr_h0": 299.7733, "mr_v0": 0.6248}
    for name, value in given.items():
        assert table[name]["value"] == value and table[name]["provenance"] == "given", name
    assert table["valve_gain_m_per_a"]["provenance"] == "estimated"
    assert table["mr_velocity_unit_m_per_s"]["provenance"] == "estimated"


def test_overrides_and_their_errors():
    assert load_vehicle_params({"control_mass_kg": 8.0}).control_mass_kg == 8.0
    with pytest.raises(ValueError, match="no_such_parameter.*valid: body_mass_kg"):
        load_vehicle_params({"no_such_parameter": 1.0})
    with pytest.raises(ValueError, match="body_mass_kg"):
        load_vehicle_params({"body_mass_kg": -1.0})
    with pytest.raises(ValueError, match=r"MR damper force P2\(0.000 A\) = -500 N must be > 0"):
        load_vehicle_params({"mr_a0": -500.0})  # an MR damper that pushes with the motion
    with pytest.raises(ValueError, match="mr_b0 = 0.5 must be > 1"):
        load_vehicle_params({"mr_b0": 0.5})
    with pytest.raises(ValueError, match="MR damper at imax on the control mass"):
        load_vehicle_params({"integration_rate_hz": 2000.0})
    with pytest.raises(ValueError, match="modulated_damping_min"):
        load_vehicle_params({"modulated_damping_min_n_s_per_m": 2000.0})


def test_plant_constructor_errors():
    with pytest.raises(ValueError, match="kind"):
        VehiclePlant(kind="half_car")
    with pytest.raises(ValueError, match="force_elements"):
        VehiclePlant(force_elements="magic")
    with pytest.raises(ValueError, match="two_dof"):
        VehiclePlant(kind="two_dof", force_elements="mr")


# ---------------------------------------------------------------- roads
def test_bump_profile():
    bump = RoadProfile(kind="bump", height_m=0.08, length_m=3.0)
    assert bump.speed_mps == SPEED_40_MPH_MPS == pytest.approx(17.8816)
    assert bump.duration_s == pytest.approx(3.0 / 17.8816)
    t0, T = 1.0, bump.duration_s
    assert bump.evaluate(0.999, t0) == (0.0, 0.0, 0.0)
    assert bump.evaluate(t0 + T / 2, t0)[0] == pytest.approx(0.08, rel=1e-12)
    assert bump.evaluate(t0 + 1.001 * T, t0) == (0.0, 0.0, 0.0)
    assert RoadProfile(kind="bump", height_m=0.1, duration_s=0.2).length_m == pytest.approx(0.2 * 17.8816)
    _check_derivatives(bump, t0, np.linspace(t0 + 0.01 * T, t0 + 0.99 * T, 7))


def test_hump_profile():
    hump = RoadProfile(kind="hump")
    assert (hump.height_m, hump.spread_m) == (0.25, 3.5)
    sigma_t = 3.5 / 4 / SPEED_40_MPH_MPS
    centre = 5 * sigma_t
    assert hump.evaluate(centre, 0.0)[0] == pytest.approx(0.25, rel=1e-12)
    assert hump.evaluate(centre, 0.0)[1] == pytest.approx(0.0, abs=1e-12)
    # above 5 % of its height over 2 sqrt(2 ln 20) sigma = 4.28 m: "about 4 m" (line 2125)
    half_width_s = math.sqrt(2 * math.log(20)) * sigma_t
    assert hump.evaluate(centre + half_width_s, 0.0)[0] == pytest.approx(0.0125, rel=1e-9)
    assert 2 * half_width_s * SPEED_40_MPH_MPS == pytest.approx(4.28, abs=0.01)
    _check_derivatives(hump, 0.0, np.linspace(0.05, 0.45, 9))


def test_sine_profile_and_validation():
    sine = RoadProfile(kind="sine", amplitude_m=0.01, frequency_hz=2.0)
    assert sine.evaluate(2.125, 2.0)[0] == pytest.approx(0.01 * math.sin(2 * math.pi * 2 * 0.125))
    _check_derivatives(sine, 0.5, np.linspace(0.6, 1.6, 9))
    with pytest.raises(ValueError, match="exactly one of length_m and duration_s"):
        RoadProfile(kind="bump", height_m=0.1)
    with pytest.raises(ValueError, match="takes no speed_mps"):
        RoadProfile(kind="sine", amplitude_m=0.01, frequency_hz=1.0, speed_mps=10.0)
    with pytest.raises(ValueError, match="road kind"):
        RoadProfile(kind="pothole")


def _check_derivatives(profile, t0, times):
    eps = 1e-6
    for t in times:
        r, rd, rdd = profile.evaluate(t, t0)
        rp, rdp, _ = profile.evaluate(t + eps, t0)
        rm, rdm, _ = profile.evaluate(t - eps, t0)
        assert (rp - rm) / (2 * eps) == pytest.approx(rd, rel=1e-6, abs=1e-9)
        assert (rdp - rdm) / (2 * eps) == pytest.approx(rdd, rel=1e-6, abs=1e-6)


# ---------------------------------------------------------------- two-DOF car
def _fit_phasor(times, values, omega, t0):
    tau = np.asarray(times) - t0
    basis = np.column_stack([np.sin(omega * tau), np.cos(omega * tau)])
    (b, a), *_ = np.linalg.lstsq(basis, np.asarray(values), rcond=None)
    return b + 1j * a


@pytest.mark.parametrize("frequency_hz, damping, stiffness", [
    (1.0, None, None), (1.45, None, None), (4.0, None, None), (11.0, None, None),
    (1.45, 900.0, 17000.0),
])
def test_two_dof_matches_analytic_frequency_response(params, frequency_hz, damping, stiffness):
    plant = VehiclePlant(params, kind="two_dof")
    if damping is not None:
        plant.set_modulation(damping, stiffness)
    amplitude = 0.01
    t0 = plant.time_s
    plant.set_road(RoadProfile(kind="sine", amplitude_m=amplitude, frequency_hz=frequency_hz), t0)
    rate = plant.integration_rate_hz
    period_n = rate / frequency_hz
    plant.advance(int(round(math.ceil(6.0 * frequency_hz) * period_n)))     # transient out
    n_rec = int(round(math.ceil(2.0 * frequency_hz) * period_n))           # whole periods
    t_start = plant.time_s
    accel = plant.advance(n_rec)[0]
    accel_times = t_start + np.arange(n_rec) / rate
    times, susp, tire = [], [], []
    for _ in range(n_rec // 10):
        plant.advance(10)
        truth = plant.truth()
        times.append(plant.time_s)
        susp.append(truth["suspension_deflection_m"])
        tire.append(truth["tire_deflection_m"])
    omega = 2 * math.pi * frequency_hz
    expected = two_dof_frequency_response([frequency_hz], params, damping, stiffness)
    measured = {"body_accel": _fit_phasor(accel_times, accel, omega, t0),
                "suspension_deflection": _fit_phasor(times, susp, omega, t0),
                "tire_deflection": _fit_phasor(times, tire, omega, t0)}
    for name, phasor in measured.items():
        h = complex(expected[name][0])
        assert abs(phasor) / amplitude == pytest.approx(abs(h), rel=0.01), name
        assert abs(np.angle(phasor / amplitude / h)) < 0.01, name


def test_two_dof_static_deflections(params):
    plant = VehiclePlant(params, kind="two_dof")
    eq = plant.passive_equilibrium()
    assert eq["spring_deflection_m"] == pytest.approx(315.0 * G / 29500.0, rel=1e-12)
    assert eq["tire_deflection_m"] == pytest.approx(352.5 * G / 210000.0, rel=1e-12)
    # from the unloaded car (every spring at its free length) it settles under gravity
    plant.set_state(body_position_m=0.0, wheel_position_m=0.0)
    plant.advance(150000)
    state = plant.state()
    assert state["body_position_m"] - state["wheel_position_m"] == pytest.approx(
        -315.0 * G / 29500.0, rel=1e-6)
    assert state["wheel_position_m"] == pytest.approx(-352.5 * G / 210000.0, rel=1e-6)
    assert plant.truth()["suspension_deflection_m"] == pytest.approx(0.0, abs=1e-8)
    # a modulated stiffness acts on the deflection from static (2-2): the car at rest stays
    plant.reset_to_equilibrium()
    plant.set_modulation(1000.0, 17000.0)
    accel = plant.advance(1000)
    assert np.abs(accel).max() == 0.0


def test_two_dof_body_mode_damping_matches_theory(params):
    ms, mu, c, k, kt = 315.0, 37.5, 1500.0, 29500.0, 210000.0
    # (2-2) with x = [zs - zu, zs', zu - zr, zu']
    a = np.array([[0, 1, 0, -1], [-k / ms, -c / ms, 0, c / ms], [0, 0, 0, 1],
                  [k / mu, c / mu, -kt / mu, -c / mu]])
    lam = np.linalg.eigvals(a)
    body = min((x for x in lam if x.imag > 0), key=abs)
    zeta = -body.real / abs(body)
    plant = VehiclePlant(params, kind="two_dof")
    eq = plant.passive_equilibrium()
    plant.set_state(body_position_m=plant.state()["body_position_m"] + 0.02)
    times, zs = [], []
    for _ in range(600):
        plant.advance(100)
        times.append(plant.time_s)
        zs.append(plant.state()["body_position_m"] - eq["body_position_m"])
    times, zs = np.array(times), np.array(zs)
    window = times > 1.0                        # the wheel mode (sigma ~ 26 1/s) has died out

    def model(t, amp_c, amp_s, sigma, omega):
        return np.exp(sigma * (t - 1.0)) * (amp_c * np.cos(omega * t) + amp_s * np.sin(omega * t))

    (_, _, sigma, omega), _ = curve_fit(model, times[window], zs[window],
                                        p0=[0.005, 0.005, 1.1 * body.real, 0.95 * body.imag])
    assert sigma == pytest.approx(body.real, rel=0.01)
    assert omega == pytest.approx(body.imag, rel=0.01)
    assert -sigma / math.hypot(sigma, omega) == pytest.approx(zeta, rel=0.01)
    assert 0.2 < zeta < 0.3


def test_two_dof_modulation_clamped_and_strut_lock_refused(params):
    plant = VehiclePlant(params, kind="two_dof")
    assert plant.modulation == (1500.0, 29500.0)
    plant.set_modulation(5000.0, 1e5)
    assert plant.modulation == (1670.0, 30600.0)
    plant.set_modulation(10.0, 10.0)
    assert plant.modulation == (900.0, 17000.0)
    plant.set_passive_elements()
    assert plant.modulation == (1500.0, 29500.0)
    with pytest.raises(ValueError, match="two_dof"):
        plant.set_strut_lock(0.4)
    plant.set_strut_lock(None)
    assert not plant.has_control_mass
    with pytest.raises(ValueError, match="valve"):
        plant.set_valve_currents(1.0, 0.0)
    with pytest.raises(ValueError, match="MR"):
        plant.set_damper_currents(1.0, 0.0)
    with pytest.raises(ValueError, match="modulation"):
        VehiclePlant(params).set_modulation(1500.0, 29500.0)


# ---------------------------------------------------------------- three-DOF car: statics
def _closed_form_stiffness(p, ku=None):
    """Stiffness about (theta, d) at theta = 0, d = d0 from the geometry in closed form."""
    la, ld, hh, d = (p.arm_strut_length_m, p.arm_wheel_length_m, p.strut_mount_height_m,
                     p.design_control_position_m)
    ku = p.horizontal_strut_stiffness_n_per_m if ku is None else ku
    ls = math.hypot(d - la, hh)
    l_th, l_d = -la * hh / ls, (d - la) / ls
    l_thth = la / ls * (d - la * hh ** 2 / ls ** 2)
    l_thd = la * hh * (d - la) / ls ** 3
    l_dd = hh ** 2 / ls ** 3
    tension = ld * (p.body_mass_kg + p.control_mass_kg) * G / l_th      # moment balance at O
    ks = p.strut_stiffness_n_per_m
    return np.array([[ks * l_th ** 2 + tension * l_thth, ks * l_th * l_d + tension * l_thd],
                     [ks * l_th * l_d + tension * l_thd, ks * l_d ** 2 + tension * l_dd + ku]]), tension


def test_full_scale_passive_equilibrium(params):
    plant = VehiclePlant(params)
    eq = plant.passive_equilibrium()
    assert eq["strut_position_m"] == pytest.approx(0.4556, abs=1e-3)
    assert eq["theta_rad"] == pytest.approx(0.0, abs=1e-9)
    _, tension = _closed_form_stiffness(params)
    assert eq["strut_tension_n"] == pytest.approx(tension, rel=1e-9)
    assert eq["tire_force_n"] == pytest.approx((315.0 + 37.5 + params.control_mass_kg) * G)
    # released from a disturbed state the dynamics settle on the static solution
    plant.set_state(strut_position_m=0.48, theta_rad=0.03, body_velocity_mps=0.2)
    plant.advance(150000)
    state = plant.state()
    assert state["strut_position_m"] == pytest.approx(0.4556, abs=1e-6)
    assert state["theta_rad"] == pytest.approx(0.0, abs=1e-6)
    assert plant.tire_force_n == pytest.approx(eq["tire_force_n"], rel=1e-6)
    assert plant.suspension_travel_m == pytest.approx(0.0, abs=1e-6)


def test_mr_rest_force_shifts_the_equilibrium(params):
    plant = VehiclePlant(params, force_elements="mr")
    eq = plant.passive_equilibrium()
    # Table 5-4's v0: -Sb(0) P2(0) = 0.2733 x 164.8 N extending the strut and pushing md out
    assert eq["vertical_element_force_n"] == pytest.approx(45.04, abs=0.01)
    assert 0.4556 < eq["strut_position_m"] < 0.4556 + 0.003
    plant.set_state(strut_position_m=0.47, theta_rad=0.02)
    plant.advance(150000)
    assert plant.strut_position_m == pytest.approx(eq["strut_position_m"], abs=1e-6)
    assert plant.state()["theta_rad"] == pytest.approx(eq["theta_rad"], abs=1e-6)


def test_stiffness_and_stability_threshold(params):
    plant = VehiclePlant(params)
    expected, _ = _closed_form_stiffness(params)
    np.testing.assert_allclose(plant.static_stiffness_matrix(0.0, 0.4556), expected, rtol=1e-5)
    # the released car softens the wheel: 13.7 kN/m locked at d0, 9.9 released
    ld = params.arm_wheel_length_m
    assert expected[0, 0] / ld ** 2 == pytest.approx(13696.0, rel=1e-3)
    released = (expected[0, 0] - expected[0, 1] ** 2 / expected[1, 1]) / ld ** 2
    assert released == pytest.approx(9874.0, rel=1e-3)
    # statically unstable below ku_crit (the compressed leaning strut's negative stiffness on d)
    k0, _ = _closed_form_stiffness(params, ku=0.0)
    ku_crit = expected[0, 1] ** 2 / k0[0, 0] - k0[1, 1]
    assert ku_crit == pytest.approx(12575.0, rel=1e-3)
    VehiclePlant(load_vehicle_params({"horizontal_strut_stiffness_n_per_m": 1.02 * ku_crit}))
    with pytest.raises(ValueError, match="statically unstable"):
        VehiclePlant(load_vehicle_params({"horizontal_strut_stiffness_n_per_m": 0.98 * ku_crit}))


# ---------------------------------------------------------------- three-DOF car: dynamics
def _lagrangian_parts(p):
    """T, V and the Rayleigh function of the three-DOF car, written from the geometry."""
    dv = p.derived()
    ms, mu, md, ic = p.body_mass_kg, p.wheel_mass_kg, p.control_mass_kg, p.arm_inertia_kg_m2
    la, ld, hh = p.arm_strut_length_m, p.arm_wheel_length_m, p.strut_mount_height_m

    def strut_length(q):
        ys, th, d = q
        return math.sqrt(hh ** 2 + d ** 2 + la ** 2 - 2 * la * d * math.cos(th) - 2 * hh * la * math.sin(th))

    def kinetic(q, qd):
        ys, th, d = q
        wheel_v = qd[0] + ld * math.cos(th) * qd[1]          # the wheel moves vertically only
        return 0.5 * (ms + md) * qd[0] ** 2 + 0.5 * mu * wheel_v ** 2 + 0.5 * ic * qd[1] ** 2 \
            + 0.5 * md * qd[2] ** 2

    def potential(q, road_m):
        ys, th, d = q
        wheel = ys + ld * math.sin(th)
        return ((ms + md) * G * ys + mu * G * wheel
                + 0.5 * p.strut_stiffness_n_per_m * (strut_length(q) - dv["strut_free_length_m"]) ** 2
                + 0.5 * p.horizontal_strut_stiffness_n_per_m * (d - dv["horizontal_free_position_m"]) ** 2
                + 0.5 * p.tire_stiffness_n_per_m * (wheel - road_m) ** 2)

    def rayleigh_gradient(q, qd):
        """dR/dqd of R = 1/2 bs ls'^2 + 1/2 bu d'^2, ls' = grad(ls) . qd."""
        eps = 1e-6
        grad = np.array([(strut_length(np.add(q, eps * e)) - strut_length(np.subtract(q, eps * e)))
                         / (2 * eps) for e in np.eye(3)])
        out = p.strut_damping_n_s_per_m * float(grad @ qd) * grad
        out[2] += p.horizontal_strut_damping_n_s_per_m * qd[2]
        return out

    return kinetic, potential, rayleigh_gradient


def _euler_lagrange_accel(p, q, qd, road_m):
    kinetic, potential, rayleigh_gradient = _lagrangian_parts(p)
    q, qd = np.array(q, float), np.array(qd, float)
    e = np.eye(3)
    t00 = kinetic(q, 0 * qd)
    mass = np.array([[kinetic(q, e[i] + e[j]) - kinetic(q, e[i]) - kinetic(q, e[j]) + t00
                      for j in range(3)] for i in range(3)])
    for i in range(3):
        mass[i, i] = 2 * kinetic(q, e[i])
    h = 1e-6

    def dq(f, i):
        return (f(q + h * e[i]) - f(q - h * e[i])) / (2 * h)

    def mass_at(qq):
        return np.array([[2 * kinetic(qq, e[i]) if i == j else
                          kinetic(qq, e[i] + e[j]) - kinetic(qq, e[i]) - kinetic(qq, e[j])
                          for j in range(3)] for i in range(3)])

    mdot = sum(((mass_at(q + h * e[k]) - mass_at(q - h * e[k])) / (2 * h)) * qd[k] for k in range(3))
    dt_dq = np.array([dq(lambda qq: kinetic(qq, qd), i) for i in range(3)])
    dv_dq = np.array([dq(lambda qq: potential(qq, road_m), i) for i in range(3)])
    dr_dqd = rayleigh_gradient(q, qd)
    return np.linalg.solve(mass, -mdot @ qd + dt_dq - dv_dq - dr_dqd)


def test_three_dof_accelerations_match_an_independent_lagrangian(params):
    plant = VehiclePlant(params)
    road = RoadProfile(kind="sine", amplitude_m=0.02, frequency_hz=3.0)
    plant.set_road(road, plant.time_s - 0.04)
    eq = plant.passive_equilibrium()
    state = dict(body_position_m=eq["body_position_m"] + 0.01, body_velocity_mps=0.4,
                 theta_rad=0.12, theta_rate_rad_s=-1.5, strut_position_m=0.47,
                 strut_velocity_mps=0.3)
    plant.set_state(**state)
    r_m = plant.road_state()[0]
    assert abs(r_m) > 0.01
    h = 1.0 / plant.integration_rate_hz
    out = plant.advance(1)
    after = plant.state()
    plant_accel = np.array([(after["body_velocity_mps"] - state["body_velocity_mps"]) / h,
                            (after["theta_rate_rad_s"] - state["theta_rate_rad_s"]) / h,
                            (after["strut_velocity_mps"] - state["strut_velocity_mps"]) / h])
    expected = _euler_lagrange_accel(
        params, [state["body_position_m"], state["theta_rad"], state["strut_position_m"]],
        [state["body_velocity_mps"], state["theta_rate_rad_s"], state["strut_velocity_mps"]], r_m)
    np.testing.assert_allclose(plant_accel, expected, rtol=1e-6, atol=1e-5)
    assert out[0, 0] == pytest.approx(plant_accel[0], rel=1e-9)
    ld, th, thd = params.arm_wheel_length_m, state["theta_rad"], state["theta_rate_rad_s"]
    wheel = plant_accel[0] + ld * (math.cos(th) * plant_accel[1] - math.sin(th) * thd ** 2)
    assert out[1, 0] == pytest.approx(wheel, rel=1e-9)


def test_three_dof_energy_conserved_without_damping():
    p = load_vehicle_params({"strut_damping_n_s_per_m": 0.0, "horizontal_strut_damping_n_s_per_m": 0.0})
    kinetic, potential, _ = _lagrangian_parts(p)
    plant = VehiclePlant(p)
    eq = plant.passive_equilibrium()
    q_eq = [eq["body_position_m"], eq["theta_rad"], eq["strut_position_m"]]
    e_eq = potential(q_eq, 0.0)
    plant.set_state(theta_rad=0.04, theta_rate_rad_s=1.0, strut_position_m=0.465,
                    body_velocity_mps=0.2)
    energy = []
    for _ in range(3000):
        plant.advance(10)
        s = plant.state()
        q = [s["body_position_m"], s["theta_rad"], s["strut_position_m"]]
        qd = [s["body_velocity_mps"], s["theta_rate_rad_s"], s["strut_velocity_mps"]]
        assert abs(p.arm_wheel_length_m * math.sin(q[1])) < p.wheel_bump_travel_m   # no stop
        energy.append(kinetic(q, qd) + potential(q, 0.0) - e_eq)
    energy = np.array(energy)
    assert energy[0] > 20.0                                   # J of oscillation
    assert np.ptp(energy) < 0.01 * energy[0]                  # O(omega h) fluctuation only
    assert abs(energy[-500:].mean() - energy[:500].mean()) < 1e-3 * energy[0]   # no drift


def test_lock_holds(params):
    plant = VehiclePlant(params)
    plant.set_strut_lock(0.40)
    plant.advance(2000)                                     # 0.2 s at the lock speed 0.1 m/s
    assert plant.strut_position_m == pytest.approx(0.4556 - 0.02, abs=1e-12)
    plant.advance(8000)
    assert plant.strut_position_m == pytest.approx(0.40, abs=1e-12)
    plant.set_road(RoadProfile(kind="bump", height_m=0.08, length_m=3.0), plant.time_s)
    positions, lock_forces = [], []
    for _ in range(1500):
        plant.advance(10)
        positions.append(plant.strut_position_m)
        lock_forces.append(plant.horizontal_strut_force_n)
    assert np.abs(np.array(positions) - 0.40).max() < 1e-9
    assert np.ptp(lock_forces) > 200.0                      # the lock carries the load
    plant.set_strut_lock(None)
    plant.advance(100000)                 # 10 s: the slowest mode decays at 1.2 1/s
    assert plant.strut_position_m == pytest.approx(0.4556, abs=1e-5)
    with pytest.raises(ValueError, match="finite"):
        plant.set_strut_lock(float("nan"))


def test_bump_response_travel_and_truth(params):
    plant = VehiclePlant(params)
    wheel0 = plant.passive_equilibrium()["wheel_position_m"]
    ld = params.arm_wheel_length_m
    plant.set_road(RoadProfile(kind="bump", height_m=0.08, length_m=3.0), plant.time_s)
    travel, road = [], []
    for _ in range(4000):
        plant.advance(10)
        truth, state = plant.truth(), plant.state()
        travel.append(truth["suspension_deflection_m"])
        road.append(truth["road_height_m"])
        # 5.2.4: travel = vertical distance of the mass centres (body O, wheel) minus static
        assert truth["suspension_deflection_m"] == pytest.approx(-ld * math.sin(state["theta_rad"]), abs=1e-12)
        # the travel sensor sits on the strut: it measures the strut's length change
        la, hh = params.arm_strut_length_m, params.strut_mount_height_m
        th, d = state["theta_rad"], state["strut_position_m"]
        ls = math.hypot(d - la * math.cos(th), hh - la * math.sin(th))
        assert plant.suspension_travel_m == pytest.approx(ls - params.derived()["strut_static_length_m"], abs=1e-12)
        wheel = state["body_position_m"] + ld * math.sin(state["theta_rad"])
        assert truth["tire_deflection_m"] == pytest.approx(
            wheel - truth["road_height_m"] - wheel0, abs=1e-12)
    assert max(road) == pytest.approx(0.08, rel=1e-3)
    assert min(travel) < -0.03                              # the bump compresses the suspension
    assert abs(travel[-1]) < 1e-3                           # and it settles back


# ---------------------------------------------------------------- force elements in the plant
def test_hydraulic_horizontal_actuator_blocked_by_the_lock(params):
    plant = VehiclePlant(params, force_elements="hydraulic")
    plant.set_strut_lock(0.4556)
    plant.advance(1000)
    before = plant.horizontal_strut_force_n
    plant.set_valve_currents(0.0, 0.01)
    assert plant.commanded_currents_a == (0.0, 0.01)
    plant.advance(40000)
    expected = params.piston_area_m2 * hydraulic_steady_pressure_pa(0.01, plant._hyd)
    assert plant.strut_force_n == pytest.approx(expected, rel=1e-6)
    assert plant.strut_force_n == pytest.approx(
        params.piston_area_m2 * plant.state()["horizontal_pressure_pa"], rel=1e-12)
    assert plant.horizontal_strut_force_n - before == pytest.approx(-expected, rel=1e-3)


def test_hydraulic_vertical_actuator_lifts_the_body(params):
    plant = VehiclePlant(params, force_elements="hydraulic")
    # locked: otherwise the horizontal actuator's closed valve leaks (beta) and md creeps
    plant.set_strut_lock(0.4556)
    plant.set_valve_currents(0.1, 0.0)
    plant.advance(200000)
    # the piston comes to rest on the rebound stop: blocked, at the steady pressure of 5-4
    expected = params.piston_area_m2 * hydraulic_steady_pressure_pa(0.1, plant._hyd)
    assert plant.vertical_force_n == pytest.approx(expected, rel=1e-5)
    assert plant.truth()["suspension_deflection_m"] > 0.09  # pushing the body up extends it
    assert plant.suspension_travel_m > 0.06                 # along the strut (motion ratio ~0.76)
    assert abs(plant.truth()["suspension_velocity_mps"]) < 1e-5


def test_mr_dampers_resist_motion_in_the_plant(params):
    plant = VehiclePlant(params, force_elements="mr")
    plant.set_damper_currents(1.0, 3.0)
    assert plant.commanded_currents_a == (1.0, 2.0)
    plant.set_road(RoadProfile(kind="bump", height_m=0.08, length_m=3.0), plant.time_s)
    vertical, horizontal = [], []
    for _ in range(1500):
        plant.advance(10)
        truth = plant.truth()
        if abs(truth["suspension_velocity_mps"]) > 0.1:
            vertical.append(truth["vertical_force_n"] * truth["suspension_velocity_mps"] < 0)
        if abs(truth["strut_velocity_mps"]) > 0.05:
            horizontal.append(truth["strut_force_n"] * truth["strut_velocity_mps"] < 0)
    assert len(vertical) > 50 and len(horizontal) > 20
    assert np.mean(vertical) > 0.9 and np.mean(horizontal) > 0.9
    with pytest.raises(ValueError, match="hydraulic"):
        plant.set_valve_currents(1.0, 1.0)
    plant.set_passive_elements()
    assert plant.commanded_currents_a == (0.0, 0.0)
    with pytest.raises(ValueError, match="MR"):
        VehiclePlant(params, force_elements="hydraulic").set_damper_currents(1.0, 1.0)


# ---------------------------------------------------------------- determinism
def _scripted_run(params, kind, force_elements, chunks):
    plant = VehiclePlant(params, kind=kind, force_elements=force_elements)
    if kind == "two_dof":
        plant.set_road(RoadProfile(kind="sine", amplitude_m=0.01, frequency_hz=4.0), 0.0)
    else:
        plant.set_road(RoadProfile(kind="bump", height_m=0.1, length_m=2.0), 0.01)
    cols = []
    done = 0
    for i, n in enumerate(chunks):
        if i == len(chunks) // 2:
            if force_elements == "mr":
                plant.set_damper_currents(1.5, 0.5)
            elif force_elements == "hydraulic":
                plant.set_valve_currents(0.02, -0.01)
            elif kind == "two_dof":
                plant.set_modulation(1000.0, 20000.0)
        cols.append(plant.advance(n).copy())
        done += n
    return np.hstack(cols), plant.truth(), plant.state()


@pytest.mark.parametrize("kind, force_elements", [
    ("full_scale", "none"), ("full_scale", "hydraulic"), ("full_scale", "mr"), ("two_dof", "none")])
def test_advance_equals_single_steps_and_reruns_are_identical(params, kind, force_elements):
    batched = _scripted_run(params, kind, force_elements, [1500, 1500])
    single = _scripted_run(params, kind, force_elements, [1] * 3000)
    again = _scripted_run(params, kind, force_elements, [1500, 1500])
    np.testing.assert_array_equal(batched[0], single[0])
    assert batched[1] == single[1] == again[1]
    assert batched[2] == single[2] == again[2]
    np.testing.assert_array_equal(batched[0], again[0])
    assert np.abs(batched[0][0]).max() > 0.1


def test_step_and_advance_outputs(params):
    plant = VehiclePlant(params)
    with pytest.raises(ValueError, match="n_substeps"):
        plant.advance(0)
    with pytest.raises(ValueError, match="shape"):
        plant.advance(5, out=np.empty((2, 5)))
    out = np.zeros((3, 8))
    assert plant.advance(5, out=out) is out
    t = plant.time_s
    plant.step(0.01)
    assert plant.time_s == pytest.approx(t + 0.01, abs=1e-15)
    plant.reset_to_equilibrium()
    assert plant.time_s == pytest.approx(t + 0.01, abs=1e-15)
    assert plant.strut_position_m == 0.4556
