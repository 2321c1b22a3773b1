"""Plausibility between command and response, and a disconnected accelerometer (issue 13): pure
decisions of the supervisor on hand-made ticks, each with its fault-free counterpart."""

import math

import numpy as np
import pytest

from rig.config import load_config, weakened_settings
from rig.run.supervisor import DeviceHealth, LoopHealth, Supervisor

NAN = math.nan
DT = 0.001
KT = 0.15  # the default safety.plausibility.motor_torque_constant_nm_per_a


def supervisor(**safety):
    return Supervisor(load_config(overrides={"safety": safety} if safety else None))


def health(state="enabled_torque", strut="released"):
    return {"road_motor": DeviceHealth(0.001, 0.006, 0, state),
            "control_strut": DeviceHealth(0.0, 0.003, 0, strut)}


def tick(torque_nm, current_a, speed_rad_s, lock_m=NAN, position_m=0.34):
    return {"crank_speed_rad_s": speed_rad_s, "motor_current_a": current_a, "motor_torque_nm": torque_nm,
            "strut_position_m": position_m, "strut_velocity_mps": 0.0, "strut_force_n": 100.0,
            "strut_lock_command_m": lock_m}


def events_of(sup, ticks, statuses=None, start_s=0.1):
    got = []
    for i, meas in enumerate(ticks):
        got += [(round(start_s + i * DT, 6), e) for e in
                sup.check(start_s + i * DT, meas, None, statuses or health(), LoopHealth())]
    return got


def test_a_motor_that_follows_raises_nothing_on_the_back_emf_limit_or_at_rest():
    sup = Supervisor(load_config(overrides={"devices": {"road_motor": {"max_torque_nm": 1.0}}}))
    ticks = ([tick(0.5, 0.5 / KT, 1.0)] * 50            # following exactly
             + [tick(1.0, 2.8, 10.1)] * 50              # the back-EMF limit: less current, fast crank
             + [tick(2.0, 1.0 / KT - 0.5, 0.5)] * 50    # beyond max_torque_nm: the engine sends 1 N m
             + [tick(0.0, 0.0, 0.0)] * 50)              # disabled, at rest
    assert events_of(sup, ticks) == [] and sup.action is None


def test_current_beyond_the_command_trips_after_the_response_time():
    """commands_ignored: the drive keeps 3.65 A while the command ramps to zero."""
    sup = supervisor()
    got = events_of(sup, [tick(1.0, 2.8, 10.0)] * 10 + [tick(0.1, 3.65, 10.0)] * 40)
    assert len(got) == 1
    t, event = got[0]
    assert event.signal == "road_motor.not_following" and event.action == "controlled_stop"
    # wrong from t = 0.110 s on; tripped once more than motor_response_s (20 ms) had passed
    assert t == pytest.approx(0.110 + 0.021)
    assert event.value == pytest.approx(3.65) and event.threshold == pytest.approx(0.1 / KT)
    assert "does not follow" in event.reason and sup.action == "controlled_stop"


def test_no_current_nor_speed_for_a_torque_commanded_trips_and_a_short_glitch_does_not():
    sup = supervisor()
    glitch = [tick(1.0, 0.0, 0.0)] * 15 + [tick(1.0, 1.0 / KT, 0.2)] * 30  # 15 ms < 20 ms
    assert events_of(sup, glitch) == []
    got = events_of(sup, [tick(1.0, 0.0, 0.0)] * 40, start_s=0.2)
    assert [e.signal for _, e in got] == ["road_motor.not_following"]
    # the wrong sign is no following either
    sup = supervisor()
    got = events_of(sup, [tick(-1.0, 1.0 / KT, 0.0)] * 40)
    assert [e.signal for _, e in got] == ["road_motor.not_following"]


def test_a_non_stop_action_clears_when_the_motor_follows_again():
    sup = supervisor(plausibility={"motor_action": "indicate"})
    got = events_of(sup, [tick(0.0, 5.0, 0.0)] * 40 + [tick(0.0, 0.0, 0.0)] * 5)
    assert [(e.action, e.level) for _, e in got] == [("indicate", "hard"), ("clear", "clear")]


def test_a_strut_commanded_to_lock_must_report_locked_within_its_deadline():
    lock = 0.34
    sup = supervisor()
    # locks after 50 ms: inside the 100 ms deadline
    ok = [tick(0.0, 0.0, 0.0, lock_m=lock)] * 50
    assert events_of(sup, ok, health(strut="moving")) == []
    assert events_of(sup, [tick(0.0, 0.0, 0.0, lock_m=lock)] * 200, health(strut="locked"), start_s=0.15) == []
    # a strut that never locks: the event at the first tick beyond 100 ms
    sup = supervisor()
    got = events_of(sup, [tick(0.0, 0.0, 0.0, lock_m=lock)] * 150, health(strut="released"))
    assert len(got) == 1
    t, event = got[0]
    assert event.signal == "control_strut.not_locked" and event.action == "controlled_stop"
    assert t == pytest.approx(0.1 + 0.101) and event.threshold == pytest.approx(0.1)
    assert "does not report locked" in event.reason and "released" in event.reason


def test_a_lock_position_moving_on_before_the_strut_locks_does_not_restart_the_deadline():
    sup = supervisor()
    ticks = [tick(0.0, 0.0, 0.0, lock_m=0.30 + 1e-4 * i) for i in range(150)]
    got = events_of(sup, ticks, health(strut="moving"))
    assert [e.signal for _, e in got] == ["control_strut.not_locked"]


def road_block(rng, amplitude_g, t0, n=5, rate=5000.0, omega=10.0):
    lsb_g = 10.0 / 2**16 / 0.1
    t = t0 + np.arange(n) / rate
    clean = amplitude_g * np.sin(omega * t)
    block = np.vstack([clean, clean, clean]) + rng.normal(0.0, 0.002, (3, n))
    return np.round(block / lsb_g) * lsb_g


def test_a_channel_flat_at_zero_volts_while_the_crank_turns_is_disconnected():
    rng = np.random.default_rng(1)
    sup, lsb_g = supervisor(), 10.0 / 2**16 / 0.1
    got = []
    for i in range(600):
        t = i * DT
        block = road_block(rng, 0.05, t)
        if t >= 0.2:
            block[2] = rng.integers(-1, 2, 5) * lsb_g  # the road channel: 0 V and 1 LSB of noise
        got += [(round(t, 6), e) for e in sup.check(t, tick(1.0, 6.0, 10.0), block, health(), LoopHealth())]
    assert len(got) == 1
    t, event = got[0]
    assert event.signal == "road_accel_g.disconnected" and event.action == "controlled_stop"
    assert 0.2 < t <= 0.2 + 0.2 + DT  # within the 0.2 s window of the onset
    assert event.value < 0.003 and "reads no motion" in event.reason


def test_a_quiet_channel_with_the_crank_at_rest_or_slow_is_not_disconnected():
    rng = np.random.default_rng(2)
    sup = supervisor()
    for i in range(600):
        t = i * DT
        speed = 0.0 if i < 300 else 3.0  # below disconnected_min_crank_speed_rad_s (4)
        block = road_block(rng, 0.0, t)  # noise only: 0.002 g, below the floor
        assert sup.check(t, tick(0.0, 0.0, speed), block, health(), LoopHealth()) == []
    # a moving road seen through the same window is no event either
    sup = supervisor()
    for i in range(600):
        t = i * DT
        assert sup.check(t, tick(1.0, 6.0, 10.0), road_block(rng, 0.05, t), health(), LoopHealth()) == []


def test_weaker_plausibility_and_disconnection_settings_are_reported():
    config = load_config(overrides={"safety": {
        "plausibility": {"motor_response_s": 1.0, "strut_action": "indicate"},
        "sensors": {"disconnected_floor_g": 0.0}}})
    weaker = weakened_settings(config)
    assert "safety.plausibility.motor_response_s: 0.02 -> 1" in weaker
    assert "safety.plausibility.strut_action: controlled_stop -> indicate" in weaker
    assert "safety.sensors.disconnected_floor_g: 0.003 -> 0" in weaker
    assert weakened_settings(load_config()) == []
