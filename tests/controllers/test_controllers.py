"""The fixed and passive cases: pure laws with known outputs."""

import math

import pytest

from controllers.base import Commands, StrutCommand
from controllers.fixed import FixedController
from controllers.passive import PassiveController


def test_passive_always_releases():
    law = PassiveController()
    for t in (0.0, 1.0, 100.0):
        assert law.update(t, 0.001, {}) == Commands(strut=StrutCommand("release"))


def test_fixed_releases_while_settling_then_locks_at_the_mean_of_the_second_half():
    law = FixedController(settle_s=1.0)
    dt = 0.001
    # first half: values that must be ignored; second half: a known mean of 0.12 m
    for k in range(1000):
        t = k * dt
        position = 0.50 if t < 0.5 else 0.12 + 0.01 * math.sin(2 * math.pi * 10 * t)
        cmd = law.update(t, dt, {"strut_position_m": position})
        assert cmd.strut.mode == "release"
    cmd = law.update(1.0, dt, {"strut_position_m": 0.3})
    assert cmd.strut.mode == "lock"
    assert cmd.strut.position_m == pytest.approx(0.12, abs=1e-4)
    # the lock position stays, whatever is measured afterwards
    assert law.update(2.0, dt, {"strut_position_m": 0.0}).strut.position_m == cmd.strut.position_m


def test_fixed_reset_forgets_the_lock_position():
    law = FixedController(settle_s=0.01)
    for k in range(10):
        law.update(k * 0.001, 0.001, {"strut_position_m": 0.2})
    law.update(0.02, 0.001, {"strut_position_m": 0.2})
    assert law.lock_position_m == pytest.approx(0.2)
    law.reset()
    assert law.lock_position_m is None


def test_fixed_refuses_to_lock_without_a_measurement():
    law = FixedController(settle_s=0.01)
    for k in range(10):
        law.update(k * 0.001, 0.001, {"strut_position_m": math.nan})
    with pytest.raises(RuntimeError, match="no valid strut position"):
        law.update(0.02, 0.001, {"strut_position_m": math.nan})


def test_strut_command_rejects_unknown_modes():
    with pytest.raises(ValueError, match="unknown strut mode"):
        StrutCommand("wobble")
