"""Freshness means new information (issue 13): a status frame that repeats the previous one bit
for bit, or whose values stand still while its own speed says they must move, does not keep the
device fresh; it goes stale after its timeout as a silent one does. A device at rest sending the
same values, or any device whose values change, stays fresh."""

import uuid

import can
import pytest

from drivers import protocol
from drivers.can_bus import open_bus
from drivers.errors import DeviceStaleError
from drivers.motor import NEWS_ANGLE_RAD, RoadMotorDriver
from drivers.network import CanNetwork
from drivers.strut import NEWS_TRAVEL_M, ControlStrutDriver


class Wire:
    """The rig PC's network and a peer that sends hand-made status frames, on a manual clock."""

    def __init__(self):
        channel = f"test-freshness-{uuid.uuid4()}"
        self.t = 0.0
        self.pc = open_bus("virtual", channel, None)
        self.peer = open_bus("virtual", channel, None)
        self.network = CanNetwork(self.pc, lambda: self.t)
        self.motor = RoadMotorDriver(self.network)
        self.strut = ControlStrutDriver(self.network)

    def send(self, message, node_id, signals):
        fid = protocol.frame_id(message, node_id)
        data = protocol.encode(message, signals, fid)
        self.peer.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        return data

    def motor_status(self, counter, speed_rad_s=10.0, angle_rad=1.0, current_a=2.0):
        return self.send(protocol.MOTOR_STATUS, 1, {
            "CrankAngle": angle_rad, "CrankSpeed": speed_rad_s, "MotorCurrent": current_a,
            "DriveState": "enabled_torque", "FaultCode": 0, "Counter": counter % 16})

    def strut_status(self, counter, velocity_mps=0.05, position_m=0.34, force_n=-170.0):
        return self.send(protocol.STRUT_STATUS, 2, {
            "Position": position_m, "Velocity": velocity_mps, "Force": force_n,
            "StrutState": "released", "FaultCode": 0, "Counter": counter % 16})

    def at(self, t):
        self.t = t
        self.network.poll()

    def close(self):
        self.pc.shutdown()
        self.peer.shutdown()


@pytest.fixture
def wire():
    w = Wire()
    yield w
    w.close()


def test_the_identical_frame_again_is_no_news(wire):
    period, timeout = 0.002, wire.motor.status_timeout_s
    data = wire.motor_status(0, speed_rad_s=0.0)  # at rest: not the values, the counter is the point
    wire.at(0.0)
    for k in range(1, 8):
        wire.peer.send(can.Message(arbitration_id=protocol.frame_id(protocol.MOTOR_STATUS, 1), data=data,
                                   is_extended_id=False))
        wire.at(k * period)
        assert wire.motor.status_count == k + 1  # received and decoded ...
        assert wire.motor.is_fresh(wire.t) == (k * period <= timeout + 1e-9)  # ... but no news
    assert wire.motor.uninformative_count == 7 and wire.motor.counter.repeat_count == 7
    assert wire.motor.status_record(wire.t)["age_s"] == pytest.approx(7 * period)
    with pytest.raises(DeviceStaleError):
        wire.motor.require_fresh(wire.t)
    wire.motor_status(1, speed_rad_s=0.0)  # the counter moves on: news again
    wire.at(8 * period)
    assert wire.motor.is_fresh(wire.t) and wire.motor.status_age_s(wire.t) == 0.0


def test_frozen_values_of_a_turning_crank_are_no_news(wire):
    period, timeout = 0.002, wire.motor.status_timeout_s
    wire.motor_status(0, speed_rad_s=10.0, angle_rad=1.0)
    wire.at(0.0)
    fresh = []
    for k in range(1, 8):
        wire.motor_status(k, speed_rad_s=10.0, angle_rad=1.0)  # counter and CRC new, values not
        wire.at(k * period)
        fresh.append(wire.motor.is_fresh(wire.t))
    # 10 rad/s for 2 ms is 0.02 rad, beyond NEWS_ANGLE_RAD: from the first repeat on, no news
    assert 10.0 * period > NEWS_ANGLE_RAD
    assert fresh == [k * period <= timeout + 1e-9 for k in range(1, 8)]
    assert wire.motor.status.counter == 7  # the latest frame is what the driver shows


def test_a_crank_at_rest_may_repeat_its_values_and_a_moving_one_that_reports_news_is_fresh(wire):
    for k in range(40):
        wire.motor_status(k, speed_rad_s=0.0, angle_rad=1.0)
        wire.strut_status(k, velocity_mps=0.0)  # a locked strut at rest: the same values
        wire.at(k * 0.002)
    assert wire.motor.is_fresh(wire.t) and wire.strut.is_fresh(wire.t)
    assert wire.motor.uninformative_count == 0 and wire.strut.uninformative_count == 0
    for k in range(40, 80):  # turning slowly: the angle moves by a count now and then
        wire.motor_status(k, speed_rad_s=0.01, angle_rad=1.0 + 0.01 * (k - 40) * 0.002)
        wire.at(k * 0.002)
        assert wire.motor.is_fresh(wire.t)


def test_frozen_values_of_a_moving_strut_are_no_news(wire):
    period, timeout = 0.001, wire.strut.status_timeout_s
    velocity = 0.01  # m/s: NEWS_TRAVEL_M takes 10 ms
    wire.strut_status(0, velocity_mps=velocity)
    wire.at(0.0)
    fresh = []
    for k in range(1, 30):
        wire.strut_status(k, velocity_mps=velocity)
        wire.at(k * period)
        fresh.append(wire.strut.is_fresh(wire.t))
    news_s = NEWS_TRAVEL_M / velocity
    last_news_s = max(k * period for k in range(30) if k * period <= news_s + 1e-9)
    assert fresh == [k * period - last_news_s <= timeout + 1e-9 for k in range(1, 30)]
    assert not fresh[-1]
