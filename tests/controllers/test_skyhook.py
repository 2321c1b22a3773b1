"""Skyhook, on-off skyhook, groundhook, hybrid and ADD (controllers/skyhook.py).

The closed-loop checks put the vertical element under a body on a spring with the wheel held
still (so the suspension velocity is the body velocity): with ideal force tracking the skyhook
body is a damped oscillator with a known solution. The actuator (5-4..5-6) and the MR damper
(5-46) are integrated here.
"""

import inspect
import math

import numpy as np
import pytest

from controllers.base import DamperCurrentCommand, ValveCommand
from controllers.mr import MrDamperModel
from controllers.nes import TRACKER_PARAMETERS, HydraulicDesign
from controllers.skyhook import (MR_DEVICE_PARAMETERS, STANDARD_GRAVITY_MPS2, AddController,
                                 GroundhookController, HybridController, SkyhookActiveController,
                                 SkyhookController, SkyhookOnOffController, add_force_n,
                                 groundhook_force_n, hybrid_force_n, skyhook_force_n,
                                 skyhook_onoff_force_n)

MODEL = MrDamperModel()
PERIOD_S = 1e-3


# --- force laws -------------------------------------------------------------------------------

def test_skyhook_pulls_a_rising_body_down():
    assert skyhook_force_n(0.5, 3000.0) == pytest.approx(-1500.0)
    assert skyhook_force_n(-0.2, 3000.0) == pytest.approx(600.0)


def test_onoff_skyhook_switches_on_the_sign_of_body_times_relative_velocity():
    # body up, suspension extending: on (a damper can pull the body down)
    assert skyhook_onoff_force_n(0.5, 0.3, 4000.0, 300.0) == pytest.approx(-1200.0)
    # body up, suspension compressing: a damper would push the body up: off
    assert skyhook_onoff_force_n(0.5, -0.3, 4000.0, 300.0) == pytest.approx(90.0)
    assert skyhook_onoff_force_n(-0.5, -0.3, 4000.0, 300.0) == pytest.approx(1200.0)
    assert skyhook_onoff_force_n(-0.5, 0.3, 4000.0, 300.0) == pytest.approx(-90.0)


def test_groundhook_acts_against_the_wheel():
    # wheel moving up: the element pushes the wheel down, so the body up
    assert groundhook_force_n(0.4, 1500.0) == pytest.approx(600.0)


def test_hybrid_blends_skyhook_and_groundhook():
    vs, vu, c = 0.3, -0.5, 2000.0
    assert hybrid_force_n(vs, vu, c, 1.0) == pytest.approx(skyhook_force_n(vs, c))
    assert hybrid_force_n(vs, vu, c, 0.0) == pytest.approx(groundhook_force_n(vu, c))
    for a in (0.25, 0.5, 0.7):
        expected = a * skyhook_force_n(vs, c) + (1 - a) * groundhook_force_n(vu, c)
        assert hybrid_force_n(vs, vu, c, a) == pytest.approx(expected)


def test_add_switches_on_the_sign_of_acceleration_times_relative_velocity():
    assert add_force_n(2.0, 0.2, 4000.0, 300.0) == pytest.approx(-800.0)
    assert add_force_n(-2.0, 0.2, 4000.0, 300.0) == pytest.approx(-60.0)
    assert add_force_n(-2.0, -0.2, 4000.0, 300.0) == pytest.approx(800.0)


# --- MR realisation ---------------------------------------------------------------------------

def test_mr_skyhook_current_reproduces_the_force_when_passive():
    law = SkyhookController(skyhook_damping_n_s_per_m=3000.0)
    out = law.update(0.0, PERIOD_S, {"body_velocity_mps": 0.5, "suspension_velocity_mps": 0.3})
    assert out.strut is None and isinstance(out.setpoint, DamperCurrentCommand)
    assert out.diagnostics["desired_force_n"] == pytest.approx(-1500.0)
    # the damper's tension 1.5 kN at 0.3 m/s extension, i.e. -1.5 kN on the body
    i = out.setpoint.vertical_current_a
    assert 0 < i < 2 and MODEL.steady_force_n(0.3, i) == pytest.approx(1500.0, rel=1e-9)
    assert math.isnan(out.diagnostics["tracking_error_n"])      # no force measured: no error
    # compressing while the body rises: no passive pull-down exists, the current goes off
    out = law.update(PERIOD_S, PERIOD_S, {"body_velocity_mps": 0.5,
                                          "suspension_velocity_mps": -0.3})
    assert out.setpoint.vertical_current_a == 0.0
    assert out.diagnostics["clipped_force_n"] == pytest.approx(
        -MODEL.shape(-0.3) * MODEL.p2_n(0.0))


def test_mr_groundhook_and_add_commands():
    law = GroundhookController(groundhook_damping_n_s_per_m=1500.0)
    out = law.update(0.0, PERIOD_S, {"wheel_velocity_mps": 0.4, "suspension_velocity_mps": -0.3})
    assert MODEL.steady_force_n(-0.3, out.setpoint.vertical_current_a) == pytest.approx(-600.0)
    law = AddController(max_damping_n_s_per_m=4000.0, min_damping_n_s_per_m=300.0)
    on = law.update(0.0, PERIOD_S, {"body_accel_g": 0.2, "suspension_velocity_mps": 0.2})
    off = law.update(0.0, PERIOD_S, {"body_accel_g": -0.2, "suspension_velocity_mps": 0.2})
    assert on.diagnostics["desired_force_n"] == pytest.approx(-800.0)
    assert off.diagnostics["desired_force_n"] == pytest.approx(-60.0)
    assert on.setpoint.vertical_current_a > off.setpoint.vertical_current_a
    assert STANDARD_GRAVITY_MPS2 == 9.80665


def test_mr_onoff_saturates_when_on():
    law = SkyhookOnOffController(on_damping_n_s_per_m=10000.0, off_damping_n_s_per_m=0.0)
    on = law.update(0.0, PERIOD_S, {"body_velocity_mps": 0.5, "suspension_velocity_mps": 0.5})
    off = law.update(0.0, PERIOD_S, {"body_velocity_mps": -0.5, "suspension_velocity_mps": 0.5})
    assert on.setpoint.vertical_current_a == pytest.approx(2.0)
    assert off.setpoint.vertical_current_a == 0.0


def _simulate_body(law, duration_s, device, mass_kg=315.0, stiffness_n_per_m=29500.0,
                   x0_m=0.05, substeps=10):
    """Body on a spring over a still wheel; the vertical element is the law's device."""
    plant = HydraulicDesign()
    x, v, force, spool = x0_m, 0.0, 0.0, 0.0
    h = PERIOD_S / substeps
    rows = []
    for k in range(int(round(duration_s / PERIOD_S))):
        t = k * PERIOD_S
        meas = {"body_velocity_mps": v, "suspension_velocity_mps": v, "vertical_force_n": force}
        out = law.update(t, PERIOD_S, meas)
        current = out.setpoint.vertical_current_a
        for _ in range(substeps):
            if device == "hydraulic":
                area = plant.piston_area_m2
                head = max(plant.supply_pressure_pa - math.copysign(1.0, spool) * force / area, 0)
                force += h * (-plant.beta_per_s * force - plant.alpha_n_per_m5 * area * area * v
                              + plant.gamma * area * spool * math.sqrt(head))
                spool += h * ((-spool + plant.valve_gain_m_per_a * current)
                              / plant.valve_time_constant_s)
            else:
                target = -MODEL.shape(v) * MODEL.p2_n(current)   # on the body: minus tension
                force = target + (force - target) * math.exp(-MODEL.p1_per_s(current) * h)
            v += h * (-stiffness_n_per_m * x + force) / mass_kg
            x += h * v
        rows.append((t + PERIOD_S, x, v, force, current))
    return np.array(rows)


def _damped_oscillator(t, x0, m, k, c):
    wn = math.sqrt(k / m)
    zeta = c / (2 * math.sqrt(k * m))
    wd = wn * math.sqrt(1 - zeta ** 2)
    return x0 * np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta * wn / wd * np.sin(wd * t))


def test_hydraulic_skyhook_makes_the_body_a_skyhook_damped_oscillator():
    c = 1000.0
    law = SkyhookActiveController(skyhook_damping_n_s_per_m=c, lock_position_m=0.43)
    rows = _simulate_body(law, 2.0, "hydraulic", substeps=20)
    expected = _damped_oscillator(rows[:, 0], 0.05, 315.0, 29500.0, c)
    assert np.max(np.abs(rows[:, 1] - expected)) < 0.03 * 0.05
    m = rows[:, 0] > 0.2
    tracking = rows[m, 3] + c * rows[m, 2]
    assert np.sqrt(np.mean(tracking ** 2)) < 0.05 * np.sqrt(np.mean((c * rows[m, 2]) ** 2))


def test_mr_skyhook_is_passive_and_damps_at_least_as_fast():
    c = 1000.0
    rows = _simulate_body(SkyhookController(skyhook_damping_n_s_per_m=c), 2.0, "mr")
    # the damper's force never feeds energy in: F v_rel <= 0 (up to its v0 offset)
    power = rows[:, 3] * rows[:, 2]
    assert np.all(power[np.abs(rows[:, 2]) > 2 * MODEL.v0_mps] <= 0.0)
    assert np.all((rows[:, 4] >= 0.0) & (rows[:, 4] <= 2.0))
    # energy left after 2 s: no more than the ideal skyhook's (the off-state force adds damping)
    t = rows[:, 0]
    ideal = _damped_oscillator(t, 0.05, 315.0, 29500.0, c)
    ideal_v = np.gradient(ideal, t)
    energy = 0.5 * 29500.0 * rows[-200:, 1] ** 2 + 0.5 * 315.0 * rows[-200:, 2] ** 2
    energy_ideal = 0.5 * 29500.0 * ideal[-200:] ** 2 + 0.5 * 315.0 * ideal_v[-200:] ** 2
    assert energy.mean() <= energy_ideal.mean()
    # and in the first swing, where the desired force is well inside the damper's range,
    # it follows the skyhook solution
    first = t < 0.25
    assert np.max(np.abs(rows[first, 1] - ideal[first])) < 0.05 * 0.05


# --- construction -----------------------------------------------------------------------------

def test_devices_set_what_is_required_and_produced():
    assert SkyhookController().produced_commands == ("setpoint.damper",)
    assert "vertical_force_n" not in SkyhookController().required_measurements
    adaptive = SkyhookController(adaptation_gain_per_a4_s=1.0)
    assert "vertical_force_n" in adaptive.required_measurements
    hydraulic = HybridController(device="hydraulic")
    assert hydraulic.produced_commands == ("setpoint.valve",)
    assert set(hydraulic.required_measurements) == {"body_velocity_mps", "wheel_velocity_mps",
                                                    "suspension_velocity_mps", "vertical_force_n"}
    out = hydraulic.update(0.0, PERIOD_S, {"body_velocity_mps": 0.1, "wheel_velocity_mps": 0.0,
                                           "suspension_velocity_mps": 0.1,
                                           "vertical_force_n": 0.0})
    assert isinstance(out.setpoint, ValveCommand) and out.setpoint.horizontal_current_a == 0.0
    active = SkyhookActiveController(lock_position_m=0.41)
    assert active.produced_commands == ("strut.mode", "strut.position_m", "setpoint.valve")
    out = active.update(0.0, PERIOD_S, {"body_velocity_mps": 0.1, "suspension_velocity_mps": 0.1,
                                        "vertical_force_n": 0.0})
    assert out.strut.mode == "lock" and out.strut.position_m == 0.41
    names = {c.name for c in (SkyhookController, SkyhookOnOffController, GroundhookController,
                              HybridController, AddController, SkyhookActiveController)}
    assert names == {"skyhook", "skyhook-onoff", "groundhook", "hybrid", "add", "skyhook-active"}


@pytest.mark.parametrize("cls", [SkyhookController, SkyhookOnOffController, GroundhookController,
                                 HybridController, AddController])
def test_parameters_match_the_constructor(cls):
    signature = inspect.signature(cls.__init__).parameters
    law = {k for k in signature if k not in ("self", "device", "device_options")}
    names = {p.name for p in cls.parameters}
    assert names == law | {p.name for p in MR_DEVICE_PARAMETERS}
    for p in cls.parameters:
        if p.name in signature:
            assert signature[p.name].default == p.default
        assert p.unit and p.description
    assert set(cls().required_measurements) == set(cls.required_measurements)


def test_active_parameters_match_the_constructor():
    signature = inspect.signature(SkyhookActiveController.__init__).parameters
    names = {p.name for p in SkyhookActiveController.parameters}
    assert names == {"skyhook_damping_n_s_per_m", "lock_position_m"} | {
        p.name for p in TRACKER_PARAMETERS}
    assert signature["lock_position_m"].default == 0.4556


@pytest.mark.parametrize("make, name", [
    (lambda: SkyhookController(skyhook_damping_n_s_per_m=-1.0), "skyhook_damping_n_s_per_m"),
    (lambda: SkyhookController(device="pneumatic"), "device"),
    (lambda: SkyhookController(tracking_bandwidth_rad_s=100.0), "unknown mr option"),
    (lambda: SkyhookController(device="hydraulic", max_current_a=1.0), "unknown hydraulic"),
    (lambda: SkyhookController(max_current_a=-1.0), "max_current_a"),
    (lambda: HybridController(skyhook_fraction=1.5), "skyhook_fraction"),
    (lambda: SkyhookOnOffController(off_damping_n_s_per_m=math.nan), "off_damping_n_s_per_m"),
    (lambda: AddController(max_damping_n_s_per_m=-3.0), "max_damping_n_s_per_m"),
    (lambda: SkyhookActiveController(lock_position_m=math.nan), "lock_position_m"),
    (lambda: SkyhookActiveController(lock_position_m=-1.0), r"lock_position_m must be in \[0, 0.65\]"),
    (lambda: SkyhookOnOffController(on_damping_n_s_per_m=300.0, off_damping_n_s_per_m=4000.0),
     "off_damping_n_s_per_m .* must not exceed on_damping_n_s_per_m"),
    (lambda: AddController(max_damping_n_s_per_m=100.0, min_damping_n_s_per_m=300.0),
     "min_damping_n_s_per_m .* must not exceed max_damping_n_s_per_m"),
])
def test_bad_parameters_raise(make, name):
    with pytest.raises(ValueError, match=name):
        make()
