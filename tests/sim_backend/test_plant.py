"""Physics of the simulated rig (sim_backend.plant, sim_backend.params) against known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_backend.params import (describe, fitted_bounds, load_rig_params, rig_param_names)
from sim_backend.plant import RigPlant, slider_height_m, slider_height_slope_m_per_rad

RATE_HZ = 5000.0
DT = 1.0 / RATE_HZ

# damping, friction and the gear's transmission error off: a conservative rig
CONSERVATIVE = {
    "strut_damping_n_s_per_m": 1e-12, "horizontal_strut_damping_n_s_per_m": 1e-12,
    "tire_damping_n_s_per_m": 1e-12, "platform_damping_n_s_per_m": 1e-12,
    "control_mass_friction_n": 0.0, "body_guide_friction_n": 0.0,
    "platform_guide_friction_n": 0.0, "gear_transmission_error_rad": 0.0,
}


def run(plant: RigPlant, seconds: float, record=()):
    n = int(round(seconds * plant.integration_rate_hz))
    dt = 1.0 / plant.integration_rate_hz
    out = {name: np.empty(n) for name in record}
    for i in range(n):
        plant.step(dt)
        for name, arr in out.items():
            arr[i] = getattr(plant, name)
    return out


# ---------------------------------------------------------------- parameters
def test_param_file_complete_with_provenance():
    table = describe()
    assert tuple(table) == rig_param_names()
    for name, entry in table.items():
        assert entry["provenance"] in ("given", "estimated", "fitted", "numerical"), name
        assert entry["note"], name
    for name, (lo, hi) in fitted_bounds().items():
        assert table[name]["provenance"] == "fitted"
        assert lo <= table[name]["value"] <= hi, name
    assert describe("gear_ratio")["value"] == 49.0
    assert describe("gear_ratio")["provenance"] == "given"


def test_overrides_and_unknown_names():
    p = load_rig_params({"body_mass_kg": 41.5})
    assert p.body_mass_kg == 41.5
    with pytest.raises(KeyError, match="no_such_parameter"):
        load_rig_params({"no_such_parameter": 1.0})
    with pytest.raises(ValueError):
        load_rig_params({"body_mass_kg": -1.0})


# ---------------------------------------------------------------- kinematics
@pytest.mark.parametrize("phi", np.linspace(0.0, 2 * math.pi, 13))
def test_slider_crank_kinematics(phi):
    rc, lc = 0.01, 0.1
    h = 1e-6
    numeric = (slider_height_m(phi + h, rc, lc) - slider_height_m(phi - h, rc, lc)) / (2 * h)
    assert slider_height_slope_m_per_rad(phi, rc, lc) == pytest.approx(numeric, abs=1e-9)
    expected = rc * math.cos(phi) + math.sqrt(lc ** 2 - rc ** 2 * math.sin(phi) ** 2) - lc
    assert slider_height_m(phi, rc, lc) == pytest.approx(expected, abs=1e-15)


def test_slider_crank_dead_centres():
    assert slider_height_m(0.0, 0.01, 0.1) == pytest.approx(0.01)
    assert slider_height_m(math.pi, 0.01, 0.1) == pytest.approx(-0.01)
    assert slider_height_slope_m_per_rad(0.0, 0.01, 0.1) == pytest.approx(0.0, abs=1e-15)


# ---------------------------------------------------------------- statics
def test_static_equilibrium_balances_forces():
    plant = RigPlant()
    eq = plant.passive_equilibrium()
    p = plant.params
    g = p.gravity_m_per_s2
    weight = (p.body_mass_kg + p.wheel_mass_kg + p.control_mass_kg) * g
    assert abs(eq["static_residual_moment_nm"]) < 1e-9
    assert abs(eq["static_residual_force_n"]) < 1e-9
    assert eq["tire_force_n"] == pytest.approx(weight)
    # the plant at rest in this state stays there (accelerations zero)
    run(plant, 0.2)
    assert abs(plant.body_accel_mps2) < 1e-9
    assert abs(plant.road_accel_mps2) < 1e-9
    assert plant.tire_force_n == pytest.approx(weight, rel=1e-9)
    assert plant.strut_position_m == pytest.approx(eq["strut_position_m"], abs=1e-12)


def test_settling_released_converges_to_passive_equilibrium():
    plant = RigPlant()
    eq = plant.passive_equilibrium()
    plant.set_state(body_position_m=eq["body_position_m"] + 0.01,
                    strut_position_m=eq["strut_position_m"] + 0.005, theta_rad=0.02)
    run(plant, 25.0)
    assert plant.strut_position_m == pytest.approx(eq["strut_position_m"], abs=2e-4)
    assert plant.body_position_m == pytest.approx(eq["body_position_m"], abs=5e-4)
    assert plant.theta_rad == pytest.approx(eq["theta_rad"], abs=2e-3)


# ---------------------------------------------------------------- dynamics
def _linear_model(p, eq, derived):
    """Analytic M and K (Hessian of the potential) of the locked rig, q = [ys, theta, yp]."""
    la, ld, hh, d = p.arm_strut_length_m, p.arm_wheel_length_m, p.strut_mount_height_m, eq["strut_position_m"]
    th = eq["theta_rad"]
    s, c = math.sin(th), math.cos(th)
    ls = math.sqrt(hh * hh + d * d + la * la - 2 * la * d * c - 2 * hh * la * s)
    ls1 = la * (d * s - hh * c) / ls
    ls2 = (la * d * c + la * hh * s - ls1 * ls1) / ls
    ks, kt, kp = p.strut_stiffness_n_per_m, p.tire_stiffness_n_per_m, p.platform_stiffness_n_per_m
    mu = p.wheel_mass_kg
    mt = p.body_mass_kg + mu + p.control_mass_kg
    delta = eq["road_position_m"] - eq["body_position_m"] - ld * s
    k_tt = (ks * (ls1 ** 2 + (ls - derived["strut_free_length_m"]) * ls2)
            - mu * p.gravity_m_per_s2 * ld * s + kt * (ld * c) ** 2 + kt * delta * ld * s)
    K = np.array([[kt, kt * ld * c, -kt],
                  [kt * ld * c, k_tt, -kt * ld * c],
                  [-kt, -kt * ld * c, kt + kp]])
    M = np.array([[mt, mu * ld * c, 0.0],
                  [mu * ld * c, p.arm_inertia_kg_m2 + mu * ld * ld, 0.0],
                  [0.0, 0.0, p.platform_mass_kg]])
    return M, K


def _energy(plant: RigPlant) -> float:
    p, dv = plant.params, plant.params.derived()
    x = plant.state()
    g = p.gravity_m_per_s2
    mu, ld, la, hh = p.wheel_mass_kg, p.arm_wheel_length_m, p.arm_strut_length_m, p.strut_mount_height_m
    mt = p.body_mass_kg + mu + p.control_mass_kg
    th, vth, vys = x["theta_rad"], x["theta_rate_rad_s"], x["body_velocity_mps"]
    d = x["strut_position_m"]
    kin = (0.5 * mt * vys ** 2 + mu * ld * math.cos(th) * vys * vth
           + 0.5 * (p.arm_inertia_kg_m2 + mu * ld ** 2) * vth ** 2
           + 0.5 * p.platform_mass_kg * x["road_velocity_mps"] ** 2)
    ls = math.sqrt((d - la * math.cos(th)) ** 2 + (hh - la * math.sin(th)) ** 2)
    delta = x["road_position_m"] - x["body_position_m"] - ld * math.sin(th)
    e = (slider_height_m(x["crank_angle_rad"], p.crank_radius_m, p.rod_length_m)
         - x["road_position_m"] - p.platform_pin_clearance_m)
    pot = (0.5 * p.strut_stiffness_n_per_m * (ls - dv["strut_free_length_m"]) ** 2
           + mt * g * x["body_position_m"] + mu * g * ld * math.sin(th)
           + 0.5 * p.tire_stiffness_n_per_m * max(delta, 0.0) ** 2
           + 0.5 * p.platform_stiffness_n_per_m * max(e, 0.0) ** 2
           + p.platform_mass_kg * g * x["road_position_m"])
    return kin + pot


def test_locked_small_oscillation_matches_linearisation_and_conserves_energy():
    plant = RigPlant(load_rig_params(CONSERVATIVE))
    eq = plant.passive_equilibrium()
    plant.set_strut_lock(eq["strut_position_m"])
    M, K = _linear_model(plant.params, eq, plant.params.derived())
    w2, modes = np.linalg.eig(np.linalg.solve(M, K))
    order = np.argsort(w2.real)
    f_body_hz = math.sqrt(w2.real[order[0]]) / (2 * math.pi)
    shape = modes[:, order[0]].real
    shape = shape / shape[0] * 1e-3          # 1 mm of body displacement along the body mode
    plant.set_state(body_position_m=eq["body_position_m"] + shape[0],
                    theta_rad=eq["theta_rad"] + shape[1],
                    road_position_m=eq["road_position_m"] + shape[2])
    e0 = _energy(plant)
    rec = run(plant, 6.0, record=("body_position_m",))
    y = rec["body_position_m"] - eq["body_position_m"]
    up = np.flatnonzero((y[:-1] < 0.0) & (y[1:] >= 0.0))
    # sub-sample crossing times
    t = (up + (-y[up]) / (y[up + 1] - y[up])) * DT
    f_sim_hz = (len(t) - 1) / (t[-1] - t[0])
    assert len(t) >= 4
    assert f_sim_hz == pytest.approx(f_body_hz, rel=5e-3)
    # symplectic integrator: no energy drift beyond a tiny bounded error
    de = abs(_energy(plant) - e0)
    mode_energy = 0.5 * shape @ K @ shape
    assert de < 5e-3 * mode_energy


def _released_linear_model(plant):
    """M and the numerical Hessian of the potential of the released rig, q = [ys, theta, d, yp]."""
    p, dv, eq = plant.params, plant.params.derived(), plant.passive_equilibrium()
    g = p.gravity_m_per_s2
    mu, ld, la, hh = p.wheel_mass_kg, p.arm_wheel_length_m, p.arm_strut_length_m, p.strut_mount_height_m
    mt = p.body_mass_kg + mu + p.control_mass_kg
    r0 = slider_height_m(eq["crank_angle_rad"], p.crank_radius_m, p.rod_length_m)

    def pot(q):
        ys, th, d, yp = q
        ls = math.hypot(d - la * math.cos(th), hh - la * math.sin(th))
        return (0.5 * p.strut_stiffness_n_per_m * (ls - dv["strut_free_length_m"]) ** 2
                + 0.5 * p.horizontal_strut_stiffness_n_per_m * (d - dv["horizontal_free_position_m"]) ** 2
                + 0.5 * p.tire_stiffness_n_per_m * (yp - ys - ld * math.sin(th)) ** 2
                + 0.5 * p.platform_stiffness_n_per_m * (r0 - yp - p.platform_pin_clearance_m) ** 2
                + mt * g * ys + mu * g * ld * math.sin(th) + p.platform_mass_kg * g * yp)

    q0 = np.array([eq["body_position_m"], eq["theta_rad"], eq["strut_position_m"], eq["road_position_m"]])
    e = 1e-5
    K = np.zeros((4, 4))
    for i in range(4):
        for j in range(4):
            def f(a, b):
                q = q0.copy()
                q[i] += a
                q[j] += b
                return pot(q)
            K[i, j] = (f(e, e) - f(e, -e) - f(-e, e) + f(-e, -e)) / (4 * e * e)
    c = math.cos(eq["theta_rad"])
    M = np.diag([mt, p.arm_inertia_kg_m2 + mu * ld * ld, p.control_mass_kg, p.platform_mass_kg])
    M[0, 1] = M[1, 0] = mu * ld * c
    return M, K


def test_released_control_mass_softens_the_body_mode():
    """Known answer of the variable-stiffness geometry: releasing B (passive) lowers the body
    mode below the locked one (static condensation of d: 1 - K_td^2 / (K_tt K_dd)), and the
    released plant oscillates at the linearisation's frequency."""
    plant = RigPlant(load_rig_params(CONSERVATIVE))
    eq = plant.passive_equilibrium()
    M, K = _released_linear_model(plant)
    w2, modes = np.linalg.eig(np.linalg.solve(M, K))
    order = np.argsort(w2.real)
    f_passive_hz = math.sqrt(w2.real[order[0]]) / (2 * math.pi)
    locked = [0, 1, 3]
    w2l = np.linalg.eigvals(np.linalg.solve(M[np.ix_(locked, locked)], K[np.ix_(locked, locked)]))
    f_fixed_hz = math.sqrt(np.sort(w2l.real)[0]) / (2 * math.pi)
    assert f_passive_hz < 0.85 * f_fixed_hz           # about 1.04 vs 1.33 Hz with the file's values
    shape = modes[:, order[0]].real
    shape = shape / shape[0] * 1e-3
    plant.set_state(body_position_m=eq["body_position_m"] + shape[0],
                    theta_rad=eq["theta_rad"] + shape[1],
                    strut_position_m=eq["strut_position_m"] + shape[2],
                    road_position_m=eq["road_position_m"] + shape[3])
    rec = run(plant, 8.0, record=("body_position_m",))
    y = rec["body_position_m"] - eq["body_position_m"]
    up = np.flatnonzero((y[:-1] < 0.0) & (y[1:] >= 0.0))
    t = (up + (-y[up]) / (y[up + 1] - y[up])) * DT
    assert len(t) >= 4
    assert (len(t) - 1) / (t[-1] - t[0]) == pytest.approx(f_passive_hz, rel=5e-3)


def test_drop_tire_is_unilateral_and_wheel_leaves_road():
    plant = RigPlant()
    g = plant.params.gravity_m_per_s2
    plant.hold_lifted(0.02)
    run(plant, 1.5)
    gap = plant.wheel_position_m - plant.road_position_m
    assert gap == pytest.approx(0.02, abs=2e-4)
    assert plant.tire_force_n == 0.0
    assert abs(plant.body_accel_mps2) < 1e-2          # held (the fixture still tracks the hanging wheel)
    plant.release()
    rec = run(plant, 3.0, record=("tire_force_n", "body_accel_mps2", "road_accel_mps2",
                                 "wheel_position_m", "road_position_m"))
    ft = rec["tire_force_n"]
    first = int(np.argmax(ft > 0.0))
    t_fall = first * DT
    # free fall of 20 mm (guide friction of a few N on 45 kg barely slows it)
    assert t_fall == pytest.approx(math.sqrt(2 * 0.02 / g), rel=0.06)
    assert np.all(ft >= 0.0)
    assert rec["body_accel_mps2"][first // 2] == pytest.approx(-g, rel=0.02)
    assert np.max(np.abs(rec["road_accel_mps2"][first:])) > 1.0   # the platform sees the impact
    weight = (plant.params.body_mass_kg + plant.params.wheel_mass_kg
              + plant.params.control_mass_kg) * g
    assert ft[-1] == pytest.approx(weight, rel=0.05)               # settled back on the road


def test_strut_lock_moves_at_bounded_speed_then_holds():
    plant = RigPlant()
    eq = plant.passive_equilibrium()
    target = eq["strut_position_m"] + 0.01
    plant.set_strut_lock(target)
    rec = run(plant, 1.5, record=("strut_velocity_mps", "strut_position_m"))
    assert np.max(np.abs(rec["strut_velocity_mps"])) <= plant.params.strut_lock_speed_m_per_s + 1e-12
    assert plant.strut_position_m == pytest.approx(target, abs=1e-6)
    # held: the lock now carries the strut's horizontal force, the mass does not move
    run(plant, 1.0)
    assert plant.strut_position_m == pytest.approx(target, abs=1e-6)
    plant.set_strut_lock(None)
    run(plant, 10.0)
    assert plant.strut_position_m == pytest.approx(eq["strut_position_m"], abs=5e-4)


def _speed_over_revolutions(plant, seconds):
    """Mean crank speeds over the whole revolutions of a record: (time mean, angle mean,
    mean delivered motor torque, revolutions). The angle mean sum(w^2)/sum(w) is the one the
    energy balance per revolution fixes (the tire load's gravity part then averages to zero)."""
    rec = run(plant, seconds, record=("crank_angle_rad", "crank_speed_rad_s", "motor_torque_nm"))
    ph = np.unwrap(rec["crank_angle_rad"])
    revs = np.floor((ph - ph[0]) / (2 * math.pi))
    end = int(np.searchsorted(revs, revs[-1]))
    w = rec["crank_speed_rad_s"][:end]
    return w.mean(), float(np.sum(w * w) / np.sum(w)), rec["motor_torque_nm"][:end].mean(), int(revs[-1])


def test_crank_speed_balances_torque_friction_and_back_emf():
    p = load_rig_params()
    plant = RigPlant(p)
    plant.set_crank_hold(False)
    plant.set_motor_torque(2.0)                        # far above what the back-EMF lets through
    run(plant, 5.0)
    _, speed, torque, revs = _speed_over_revolutions(plant, 6.0)
    assert revs >= 3
    n, eta = p.gear_ratio, p.gear_efficiency
    slope = p.motor_torque_constant_nm_per_a ** 2 / p.motor_winding_resistance_ohm
    # eta N slope (w_nl - N w) = T_coulomb + b w  (the load's mean torque is small)
    expected = ((eta * n * slope * p.motor_no_load_speed_rad_s - p.crank_coulomb_friction_nm)
                / (p.crank_viscous_friction_nm_s_per_rad + eta * n * n * slope))
    assert speed == pytest.approx(expected, rel=0.02)
    assert speed < p.motor_no_load_speed_rad_s / n
    assert torque == pytest.approx(slope * (p.motor_no_load_speed_rad_s - n * speed), rel=0.02)
    assert plant.motor_current_a == pytest.approx(plant.motor_torque_nm / p.motor_torque_constant_nm_per_a)


def test_crank_speed_balances_friction_below_the_voltage_limit():
    p = load_rig_params({"motor_no_load_speed_rad_s": 1.0e5})   # no back-EMF limit
    plant = RigPlant(p)
    plant.set_crank_hold(False)
    torque_nm = 0.2
    plant.set_motor_torque(torque_nm)
    run(plant, 8.0)
    time_mean, speed, torque, revs = _speed_over_revolutions(plant, 8.0)
    assert revs >= 2
    assert torque == pytest.approx(torque_nm)
    # energy per revolution: (eta N T - T_c) 2 pi = b_c integral(w dphi) + losses of the rig
    expected = (p.gear_efficiency * p.gear_ratio * torque_nm - p.crank_coulomb_friction_nm) \
        / p.crank_viscous_friction_nm_s_per_rad
    assert speed == pytest.approx(expected, rel=0.03)
    assert speed < expected                       # the rig's damping takes a little
    # constant torque, varying load: the crank slows on the up-stroke (speed ripple)
    assert time_mean < speed


def test_crank_hold_and_rest_angle():
    plant = RigPlant()
    assert plant.crank_angle_rad == pytest.approx(plant.params.crank_rest_angle_rad % (2 * math.pi))
    plant.set_motor_torque(1.0)        # held: no torque reaches the crank
    run(plant, 0.5)
    assert plant.crank_speed_rad_s == 0.0
    assert plant.motor_torque_nm == 0.0


def test_deterministic_bit_identical():
    def one():
        plant = RigPlant()
        plant.set_crank_hold(False)
        plant.set_motor_torque(0.6)
        rec = run(plant, 1.5, record=("body_accel_mps2", "wheel_accel_mps2", "road_accel_mps2"))
        plant.hold_lifted(0.01)
        rec2 = run(plant, 0.3, record=("strut_force_n",))
        return np.concatenate([rec["body_accel_mps2"], rec["wheel_accel_mps2"],
                               rec["road_accel_mps2"], rec2["strut_force_n"]])
    a, b = one(), one()
    assert a.tobytes() == b.tobytes()


def test_step_substeps_and_time():
    plant = RigPlant()
    plant.step(1e-3)                   # 5 substeps
    assert plant.time_s == pytest.approx(1e-3)
    with pytest.raises(ValueError):
        plant.step(0.0)


# ---------------------------------------------------------------- the compiled kernel
# Checkpoints of the pure-Python plant (the semi-implicit Euler closure this kernel replaced),
# printed with repr() from that implementation on CPython 3.11 / glibc x86_64 before the switch
# to numba: one row per checkpoint of each scenario below, REFERENCE_FIELDS then time_s.
PURE_PYTHON_REFERENCE = {
    "sine": [
        [0.002788544384788268, 0.01026600241593013, 0.34202293034710235, 0.00903703785114201,
         0.0099125952489247, 10.065625842803486, -0.7916632920570548, -1.0776369342474799,
         -0.8024044931329857, 417.30556062655074, -164.6755664211546, 0.5344384806198441,
         1.9999999999998124],
        [-0.007931203384825957, 0.020543252925358687, 0.3438980094635771, 0.0018036573770137435,
         5.050442230309117, 9.970935255629529, 0.3807278579612534, -0.08980390035866392,
         -1.9899254950070389, 470.50057041586825, -187.61196190265906, 0.6, 2.4999999999997575],
    ],
    "drop": [
        [0.03554552504135418, -0.15922135341150703, 0.31475053403370695, -0.010535487451318748,
         3.141592653589793, 0.0, 0.0, 0.5948990928687982, -1.0086331706842757, 195.812543057501,
         -44.87082026391889, 0.0, 0.4999999999999776],
        [0.02554339929623891, -0.13400014639522814, 0.3186641789309359, -0.011037600550540993,
         3.141592653589793, 0.0, 0.2864124785177647, -0.06189761580538833, -0.017235217488219854,
         460.74150147213965, -121.56759876147797, 0.0, 0.5999999999999666],
        [-0.011595318917279157, -0.009463756851478853, 0.3380019553995841, -0.01101722769592996,
         3.141592653589793, 0.0, 0.012834242586510397, -0.00012691583919424362,
         -2.9771081209285468e-05, 450.0114098759409, -162.13177581153553, 0.0, 1.4999999999998674],
    ],
    "lock": [
        [0.003431996315844542, 0.00802303219930381, 0.3414430651606044, 0.009024608645365794,
         6.257251013632722, 10.064742796779006, -0.7290639214893632, -1.154560874510847,
         -0.7955580883264781, 419.5491666402945, -164.57175478686574, 0.5360293141977195,
         0.4999999999999776],
        [-0.009791154974596998, 0.02571345353927248, 0.34444273503679557, 0.0014717216259993156,
         5.016320202465345, 10.01753408868814, 0.29891014422581996, -0.01301947946703047,
         -1.0020185457128294, 467.45949714268306, -189.65031126560166, 0.6225141253357904,
         0.9999999999999225],
        [-0.014257757365560843, 0.003937792143527668, 0.34073535305446573, -0.00934308263107818,
         3.776550480201806, 10.051085509906251, 0.8132304829582653, 0.833526865601687,
         -0.33418716317783204, 491.674311396345, -184.7317836378242, 0.5606672541428743,
         1.4999999999998674],
        [-0.013867864241930542, 0.003910101568872615, 0.3409036313861268, -0.00925058620780681,
         3.776550480201806, 0.0, -0.00038957003975110047, 4.698233280185128e-06,
         8.143683695097932e-06, 453.57684226033973, -173.1928560558842, 0.0, 1.7999999999998344],
    ],
}

REFERENCE_FIELDS = ("body_position_m", "theta_rad", "strut_position_m", "road_position_m",
                    "crank_angle_rad", "crank_speed_rad_s", "body_accel_mps2", "wheel_accel_mps2",
                    "road_accel_mps2", "tire_force_n", "strut_force_n", "motor_torque_nm")


def _sine(plant, advance):
    plant.set_crank_hold(False)
    plant.set_motor_torque(0.6)
    yield advance(plant, 2.0)
    for _ in range(500):               # 5 substeps per step(); the crank wraps past 2 pi
        plant.step(1e-3)
    yield plant


def _drop(plant, advance):
    plant.hold_lifted(0.02)
    yield advance(plant, 0.5)
    plant.release()
    yield advance(plant, 0.1)          # tire off the road
    yield advance(plant, 0.9)


def _lock(plant, advance):
    plant.set_crank_hold(False)
    plant.set_motor_torque(1.0)
    yield advance(plant, 0.5)
    plant.set_strut_lock(plant.strut_position_m + 0.003)
    yield advance(plant, 0.5)
    plant.set_strut_lock(None)
    yield advance(plant, 0.5)
    plant.set_crank_hold(True)
    yield advance(plant, 0.3)


SCENARIOS = {"sine": _sine, "drop": _drop, "lock": _lock}


def _by_steps(plant, seconds):
    for _ in range(int(round(seconds * RATE_HZ))):
        plant.step(DT)
    return plant


def _checkpoints(scenario, advance):
    plant = RigPlant()
    return [[getattr(p, name) for name in REFERENCE_FIELDS] + [p.time_s]
            for p in SCENARIOS[scenario](plant, advance)]


def _by_advance(plant, seconds):
    n = int(round(seconds * RATE_HZ))
    accel = plant.advance(n)
    assert accel.shape == (3, n)
    assert accel[:, -1].tolist() == [plant.body_accel_mps2, plant.wheel_accel_mps2,
                                     plant.road_accel_mps2]
    return plant


@pytest.mark.parametrize("scenario", list(SCENARIOS))
@pytest.mark.parametrize("advance", [_by_steps, _by_advance], ids=["step", "advance"])
def test_compiled_plant_reproduces_pure_python_reference(scenario, advance):
    """Bit-identical on the machine the reference was printed on (same libm); the tolerance,
    1e-12 of each quantity's scale, only leaves room for another platform's sin/cos/sqrt
    rounding (the kernel has no reassociation or fused multiply-add: numba without fastmath)."""
    got = np.array(_checkpoints(scenario, advance))
    ref = np.array(PURE_PYTHON_REFERENCE[scenario])
    assert got.shape == ref.shape
    every = np.concatenate([np.array(rows) for rows in PURE_PYTHON_REFERENCE.values()])
    scale = np.max(np.abs(every), axis=0)
    assert np.all(np.abs(got - ref) <= 1e-12 * scale), np.abs(got - ref) / scale


NO_JIT = pytest.mark.skipif(__import__("numba").config.DISABLE_JIT,
                            reason="NUMBA_DISABLE_JIT is set: the kernel runs interpreted")


@NO_JIT
def test_compiled_kernel_matches_interpreted_kernel_bit_for_bit(monkeypatch):
    """numba's machine code and the same kernel run by the interpreter agree to the last bit."""
    from sim_backend import plant as plant_module

    def trajectory():
        plant = RigPlant()
        plant.set_crank_hold(False)
        plant.set_motor_torque(0.8)
        plant.set_state(crank_angle_rad=6.2, crank_speed_rad_s=10.0)   # wraps within the run
        a = plant.advance(200)
        plant.set_strut_lock(plant.strut_position_m - 0.002)
        plant.hold_lifted(0.01)
        for _ in range(40):
            plant.step(1e-3)
        b = plant.advance(100)
        return np.concatenate([a.ravel(), b.ravel(), plant._v])

    compiled = trajectory()
    assert plant_module.integrate_rig.signatures      # it really ran compiled
    monkeypatch.setattr(plant_module, "integrate_rig", plant_module.integrate_rig.py_func)
    interpreted = trajectory()
    assert compiled.tobytes() == interpreted.tobytes()


def test_advance_equals_steps_bit_for_bit():
    def drive(plant, go):
        plant.set_crank_hold(False)
        plant.set_motor_torque(1.0)
        yield go(plant, 1300)
        plant.set_strut_lock(plant.strut_position_m + 0.002)
        yield go(plant, 7)
        plant.hold_lifted(0.015)
        yield go(plant, 2000)
        plant.release()
        plant.set_crank_hold(True)
        yield go(plant, 1)
        yield go(plant, 999)

    def by_steps(plant, n):
        out = np.empty((3, n))
        for i in range(n):
            plant.step(DT)
            out[:, i] = plant.body_accel_mps2, plant.wheel_accel_mps2, plant.road_accel_mps2
        return out

    buffer = np.full((3, 2500), np.nan)

    def by_advance(plant, n):
        return plant.advance(n, buffer)[:, :n].copy()

    a, b = RigPlant(), RigPlant()
    for sa, sb in zip(drive(a, by_steps), drive(b, by_advance)):
        assert sa.tobytes() == sb.tobytes()
        assert a.state() == b.state()
        assert a.time_s == b.time_s
        assert (a.tire_force_n, a.strut_force_n, a.motor_torque_nm, a.platform_drive_force_n) \
            == (b.tire_force_n, b.strut_force_n, b.motor_torque_nm, b.platform_drive_force_n)
    assert np.isnan(buffer[:, 2000:]).all()          # columns beyond n untouched
    assert a.time_s == pytest.approx(4307 * DT)


def test_advance_rejects_bad_arguments():
    plant = RigPlant()
    with pytest.raises(ValueError):
        plant.advance(0)
    with pytest.raises(ValueError):
        plant.advance(5, np.empty((3, 4)))
    with pytest.raises(ValueError):
        plant.advance(5, np.empty((2, 5)))
    with pytest.raises(ValueError):
        plant.advance(5, np.empty((3, 5), dtype=np.float32))
    assert plant.time_s == 0.0


@NO_JIT
def test_kernel_compiles_without_a_writable_cache(monkeypatch):
    """No cache directory numba can write to: the kernel is still compiled (in memory)."""
    import numba.core.caching as caching

    from sim_backend.jit import compiled

    def twice(a):
        return 2.0 * a

    monkeypatch.setattr(caching.CacheImpl, "_locator_classes", [])
    with pytest.raises(RuntimeError, match="no locator"):
        import numba
        numba.njit(cache=True)(twice)
    kernel = compiled(twice)
    assert kernel(1.5) == 3.0
    assert type(kernel._cache).__name__ == "NullCache"


@pytest.mark.parametrize("daq_rate_hz,tick_s", [(5000.0, 1e-3), (2500.0, 1e-3), (1000.0, 1e-3),
                                                 (10000.0, 1e-3), (5000.0, 7e-4), (2000.0, 7e-4)])
def test_simulated_rig_samples_the_daq_after_the_right_substeps(monkeypatch, daq_rate_hz, tick_s):
    """DAQ sample k holds the plant's accelerations after substep ceil(k * rate / daq rate):
    the sample count after substep s is floor(s * daq_rate / rate)."""
    from sim_backend.daq import SimSensor
    from sim_backend.simulated_rig import STANDARD_GRAVITY_MPS2, SimDeviceSettings, SimulatedRig

    rig = SimulatedRig(
        can_channel=f"test_plant_daq_{daq_rate_hz:g}_{tick_s:g}",
        motor=SimDeviceSettings(1, 0.002, 10.0), strut=SimDeviceSettings(2, 0.001, 10.0),
        daq_channel_names=["road", "body", "wheel"], daq_sample_rate_hz=daq_rate_hz,
        sensors=[SimSensor(0.1)] * 3, daq_range_v=10.0, seed=1)
    try:
        samples, substeps = [], []
        monkeypatch.setattr(rig.daq, "append_accel_g", lambda g: samples.append(np.array(g)))
        advance = rig.plant.advance
        monkeypatch.setattr(rig.plant, "advance", lambda n: substeps.append(advance(n).copy())
                            or substeps[-1])
        rig.plant.hold_lifted(0.01)                 # lift, then drop: the body moves
        ticks = 300
        for k in range(1, ticks + 1):
            if k == 200:
                rig.plant.release()
            rig.advance_to(k * tick_s)
    finally:
        rig.close()
    total_steps = int(round(ticks * tick_s * RATE_HZ))
    per_substep = np.concatenate(substeps, axis=1)
    assert per_substep.shape == (3, total_steps)
    got = np.concatenate(samples, axis=1) * STANDARD_GRAVITY_MPS2
    n = int(total_steps * daq_rate_hz / RATE_HZ)
    assert got.shape == (3, n)
    k = np.arange(1, n + 1)
    at = np.ceil(k * RATE_HZ / daq_rate_hz).astype(int) - 1
    expected = per_substep[[2, 0, 1]][:, at]
    np.testing.assert_allclose(got, expected, rtol=1e-15, atol=0.0)
    assert np.ptp(expected[1]) > 0.5            # the fall: a record that is not all zero


def test_simulated_daq_time_stamps_are_the_plant_times_of_the_samples():
    """Sample k is the state after the substep at which the count reaches k + 1: at 5 kHz on
    the 5 kHz plant, sample k is stamped (k + 1) / 5000 s, so the last sample of a block is the
    plant's state now (no sample is labelled one period early)."""
    from sim_backend.daq import SimSensor
    from sim_backend.simulated_rig import SimDeviceSettings, SimulatedRig

    rig = SimulatedRig(
        can_channel="test_plant_daq_time", motor=SimDeviceSettings(1, 0.002, 10.0),
        strut=SimDeviceSettings(2, 0.001, 10.0), daq_channel_names=["road", "body", "wheel"],
        daq_sample_rate_hz=RATE_HZ, sensors=[SimSensor(0.1)] * 3, daq_range_v=10.0, seed=1)
    try:
        rig.daq.start()
        for k in (1, 2, 3):
            rig.advance_to(k * 1e-3)
            block = rig.daq.read()
            last_s = block.first_sample_time_s + (block.n_samples - 1) / block.sample_rate_hz
            assert last_s == pytest.approx(rig.now_s(), abs=1e-12) == pytest.approx(k * 1e-3)
            assert block.first_sample_time_s == pytest.approx((k - 1) * 1e-3 + 1 / RATE_HZ, abs=1e-12)
    finally:
        rig.close()


# The fit's experiment and the Table 4-1 known answers: tests/studies/test_fit.py.
