"""The road-generator drive law (sim_backend.actuators.drive_torque_nm) and its coupling to the
crank: the two laws of ``motor_drive_model``, each against its own equation and on the plant."""

import math

import pytest

from sim_backend.actuators import drive_torque_nm
from sim_backend.params import DRIVE_MODELS, load_rig_params
from sim_backend.plant import RigPlant

P = load_rig_params()
KT, R, PEAK = P.motor_torque_constant_nm_per_a, P.motor_winding_resistance_ohm, P.motor_peak_torque_nm
V = KT * P.motor_no_load_speed_rad_s
CURRENT, BACK_EMF = DRIVE_MODELS["current_loop"], DRIVE_MODELS["back_emf_limited"]


def torque(cmd, w, model):
    return drive_torque_nm(cmd, w, KT, R, V, PEAK, model)


def test_current_loop_makes_the_command_at_any_speed_below_the_voltage_limit():
    for w in (0.0, 100.0, 300.0):
        assert torque(1.0, w, CURRENT) == 1.0
        assert torque(-1.0, -w, CURRENT) == -1.0
    # at the voltage limit the back-EMF limits the current: Kt (V - Kt w) / R
    w = 0.98 * P.motor_no_load_speed_rad_s
    assert torque(1.0, w, CURRENT) == pytest.approx(KT * (V - KT * w) / R, rel=1e-12)
    assert torque(1.0, w, CURRENT) < 1.0
    assert torque(1.0, 1.01 * P.motor_no_load_speed_rad_s, CURRENT) < 0.0  # above no-load: it brakes


def test_back_emf_limited_law_is_the_command_at_stall_and_falls_with_speed():
    assert torque(1.0, 0.0, BACK_EMF) == 1.0
    slope = KT * KT / R
    for w in (5.0, 20.0):
        assert torque(1.0, w, BACK_EMF) == pytest.approx(1.0 - slope * w, rel=1e-12)
    assert torque(1.0, 1.0 / slope, BACK_EMF) == pytest.approx(0.0, abs=1e-12)   # its free speed
    # still limited by the peak current (driven backwards fast, the voltage term is large)
    assert torque(PEAK, -400.0, BACK_EMF) == PEAK


def crank_speed_rad_s(model, cmd, seconds=6.0):
    plant = RigPlant(load_rig_params({"motor_drive_model": model}))
    plant.set_crank_hold(False)
    plant.set_motor_torque(cmd)
    plant.advance(int(4.0 * P.integration_rate_hz))          # run-up
    n = int(seconds * P.integration_rate_hz) // 50
    total = 0.0
    for _ in range(n):
        plant.advance(50)
        total += plant.crank_speed_rad_s
    return total / n, plant


def test_the_plant_runs_each_law():
    # current loop at 1 N m: on the voltage limit, near no-load speed through 49:1
    w_cl, plant = crank_speed_rad_s(CURRENT, 1.0, seconds=2.0)
    w_nl_crank = P.motor_no_load_speed_rad_s / P.gear_ratio
    assert 0.9 * w_nl_crank < w_cl < w_nl_crank
    assert plant.motor_torque_nm < 1.0
    # back-EMF limited at 1 N m: the command is only the stall torque; the crank balances
    # eta N (T - Kt^2/R N w) against its friction, far below the current loop's speed
    w_be, plant = crank_speed_rad_s(BACK_EMF, 1.0, seconds=2.0)
    n, eta = P.gear_ratio, P.gear_efficiency
    slope = eta * n * n * KT * KT / R
    balance = (eta * n * 1.0 - P.crank_coulomb_friction_nm) / (slope + P.crank_viscous_friction_nm_s_per_rad)
    assert w_be == pytest.approx(balance, rel=0.2)    # the platform's load torque is the rest
    assert w_be < 0.1 * w_cl


def test_an_unknown_drive_law_is_refused():
    with pytest.raises(ValueError, match="motor_drive_model = 2 is not a drive law"):
        load_rig_params({"motor_drive_model": 2.0})
    assert math.isclose(load_rig_params({"motor_drive_model": 1.0}).motor_drive_model, 1.0)
