"""Experiments are data: their phases can be checked without running anything."""

import pytest

from rig.config import load_config
from rig.run.experiments import MotorSetpoint, make_experiment


def test_sine_phases_and_torque_profile():
    cfg = load_config(overrides={"tests": {"sine": {"torque_nm": 1.5, "settle_s": 2, "lock_s": 0.5,
                                                    "runup_s": 3, "duration_s": 10, "rampdown_s": 1}}})
    exp = make_experiment("sine", cfg.tests)
    assert [p.name for p in exp.phases] == ["settle", "lock", "runup", "excite", "rampdown"]
    assert exp.duration_s == pytest.approx(16.5)
    assert exp.phase_start_s("excite") == pytest.approx(5.5)
    runup = exp.phases[2]
    assert runup.motor.torque_at(0.0, runup.duration_s) == 0.0
    assert runup.motor.torque_at(0.5, runup.duration_s) == pytest.approx(0.75)
    assert runup.motor.torque_at(2.0, runup.duration_s) == pytest.approx(1.5)
    assert exp.phases[3].motor.torque_at(7.0, 10) == 1.5
    assert exp.phases[4].motor.torque_at(0.5, 1.0) == pytest.approx(0.75)
    assert exp.phases[0].motor.mode == "disabled"


def test_drop_phases_lift_then_release():
    cfg = load_config(overrides={"tests": {"drop": {"height_m": 0.03}}})
    exp = make_experiment("drop", cfg.tests)
    assert [p.name for p in exp.phases] == ["settle", "lock", "lift", "release", "record"]
    lift = exp.phases[2]
    assert lift.fixture == "lift" and lift.fixture_params == {"height_m": 0.03}
    assert exp.phases[3].fixture == "release" and exp.phases[3].duration_s == 0
    assert all(p.motor.mode == "disabled" for p in exp.phases)
    assert "release" in exp.describe()


def test_unknown_test():
    with pytest.raises(ValueError, match="unknown test"):
        make_experiment("wobble", load_config().tests)


def test_zero_length_ramp_is_a_step():
    assert MotorSetpoint("torque", 0.0, 2.0, 0.0).torque_at(0.0, 1.0) == 2.0
