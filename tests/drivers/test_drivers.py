"""The rig PC's drivers against the simulated ECUs over a python-can ``virtual`` bus, and both
against independent peers (cantools' Tester and frames built by hand from the documented
layout), with the CRC-8/AUTOSAR of byte 7 computed by the bitwise implementation of this file.

The plant is a small test double defined here: the crank is an inertia (motor reflected through
the gearhead) with viscous and Coulomb friction, the strut a rate-limited first-order servo when
locked and a first-order relaxation to its rest position when released.
"""

from __future__ import annotations

import math
import struct
import uuid

import can
import cantools
import pytest

from drivers import protocol
from drivers.can_bus import open_bus
from drivers.errors import DeviceFaultError, DeviceStaleError, ProtocolError
from drivers.motor import MotorStatus, RoadMotorDriver
from drivers.network import CanNetwork, RawFrame
from drivers.strut import (ControlStrutDriver, StrutDriveMonitor, StrutStatus, StrutTravelMonitor,
                           StrutTravelStatus)
from sim_backend.ecus import SimMotorEcu, SimStrutEcu
from independent_crc import crc8_autosar, with_crc  # noqa: E402

DT_S = 0.001






def test_the_crc_of_this_file_is_crc8_autosar():
    assert crc8_autosar(b"123456789") == 0xDF


class BitFlipBus:
    """A device's bus with one data bit of every frame flipped (``rx``: frames it receives,
    ``tx``: frames it sends), walking through all 64 bit positions; ``active`` switches it."""

    def __init__(self, inner, direction):
        self._inner = inner
        self.direction = direction
        self.active = False
        self.flipped = 0
        self.flipped_ids = []

    def __getattr__(self, name):
        return getattr(self._inner, name)

    def _flip(self, msg):
        data = bytearray(msg.data)
        bit = self.flipped % (8 * len(data))
        data[bit // 8] ^= 1 << (bit % 8)
        self.flipped += 1
        self.flipped_ids.append(msg.arbitration_id)
        return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                           is_extended_id=msg.is_extended_id, data=bytes(data))

    def send(self, msg, timeout=None):
        if self.active and self.direction == "tx":
            msg = self._flip(msg)
        self._inner.send(msg, timeout)

    def recv(self, timeout=None):
        msg = self._inner.recv(timeout)
        if msg is not None and self.active and self.direction == "rx" and len(msg.data) == 8:
            msg = self._flip(msg)
        return msg


class PlantDouble:
    """An honest little rig: crank inertia with friction, strut as a first-order servo."""

    gear_ratio = 49.0
    crank_inertia_kg_m2 = 1.2  # motor rotor reflected through 49^2 dominates
    viscous_nm_s_per_rad = 0.5
    coulomb_nm = 1.0
    torque_constant_nm_per_a = 0.15
    strut_rest_m = 0.34
    strut_rate_limit_mps = 0.02
    strut_gain_1_per_s = 20.0
    strut_relax_1_per_s = 5.0
    strut_stiffness_n_per_m = 5000.0

    def __init__(self):
        self.time_s = 0.0
        self.motor_torque_nm = 0.0
        self.crank_hold = False
        self.crank_angle = 0.0
        self.crank_speed_rad_s = 0.0
        self.lock_target_m: float | None = None
        self.strut_position_m = 0.32
        self.strut_velocity_mps = 0.0
        self.hold_calls = 0
        self.lock_calls = 0

    # the members the ECUs use
    def set_motor_torque(self, torque_nm):
        self.motor_torque_nm = float(torque_nm)

    def set_crank_hold(self, hold):
        self.crank_hold = bool(hold)
        self.hold_calls += 1

    @property
    def crank_angle_rad(self):
        return self.crank_angle % (2 * math.pi)

    @property
    def motor_current_a(self):
        return self.motor_torque_nm / self.torque_constant_nm_per_a

    def set_strut_lock(self, position_m):
        self.lock_target_m = position_m
        self.lock_calls += 1

    @property
    def strut_force_n(self):
        return self.strut_stiffness_n_per_m * (self.strut_rest_m - self.strut_position_m)

    def step(self, dt_s):
        if self.crank_hold:
            self.crank_speed_rad_s = 0.0
        else:
            w = self.crank_speed_rad_s
            load = self.viscous_nm_s_per_rad * w + self.coulomb_nm * math.tanh(w / 0.05)
            accel = (self.gear_ratio * self.motor_torque_nm - load) / self.crank_inertia_kg_m2
            self.crank_speed_rad_s = w + accel * dt_s
            self.crank_angle += self.crank_speed_rad_s * dt_s
        if self.lock_target_m is None:
            v = self.strut_relax_1_per_s * (self.strut_rest_m - self.strut_position_m)
        else:
            v = self.strut_gain_1_per_s * (self.lock_target_m - self.strut_position_m)
            v = max(-self.strut_rate_limit_mps, min(self.strut_rate_limit_mps, v))
        self.strut_velocity_mps = v
        self.strut_position_m += v * dt_s
        self.time_s += dt_s


class Clock:
    def __init__(self):
        self.steps = 0

    def __call__(self):
        return self.steps * DT_S


class Rig:
    """PC side and device side on one virtual channel, advanced like the engine's loop:
    read (poll), write (commands, heartbeat), then the simulated world (ECUs, plant)."""

    def __init__(self, motor_node=1, strut_node=2, heartbeat=True, **ecu_kwargs):
        self.channel = f"test-drivers-{uuid.uuid4()}"
        self.buses = []
        self.clock = Clock()
        self.plant = PlantDouble()
        self.network = CanNetwork(self.bus(), self.clock)
        self.motor = RoadMotorDriver(self.network, node_id=motor_node)
        self.strut = ControlStrutDriver(self.network, node_id=strut_node)
        self.drive = StrutDriveMonitor(self.network, node_id=strut_node)
        motor_kwargs = {k[6:]: v for k, v in ecu_kwargs.items() if k.startswith("motor_")}
        strut_kwargs = {k[6:]: v for k, v in ecu_kwargs.items() if k.startswith("strut_")}
        self.motor_ecu = SimMotorEcu(self.bus(), self.plant, node_id=motor_node, **motor_kwargs)
        self.strut_ecu = SimStrutEcu(self.bus(), self.plant, node_id=strut_node, **strut_kwargs)
        self.heartbeat = heartbeat

    def bus(self, **kwargs):
        bus = open_bus("virtual", self.channel, None, **kwargs)
        self.buses.append(bus)
        return bus

    @property
    def now_s(self):
        return self.clock()

    def cycle(self, command=None):
        self.network.poll()
        if self.heartbeat:
            self.network.tick(self.now_s)
        if command is not None:
            command()
        now = self.now_s
        self.motor_ecu.process(now)
        self.strut_ecu.process(now)
        self.plant.step(DT_S)
        self.clock.steps += 1

    def run(self, duration_s, command=None):
        for _ in range(int(round(duration_s / DT_S))):
            self.cycle(command)

    def close(self):
        for bus in self.buses:
            bus.shutdown()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


# ------------------------------------------------------------------------------ motor
def test_torque_command_reaches_the_plant_and_the_status_comes_back(rig):
    rig.cycle(rig.motor.enable)
    rig.run(0.2, lambda: rig.motor.command_torque(0.1))
    assert rig.plant.motor_torque_nm == pytest.approx(0.1, abs=5e-4)
    assert rig.plant.crank_hold is False
    rig.cycle()
    status = rig.motor.require_fresh(rig.now_s)
    assert isinstance(status, MotorStatus)
    assert status.state == "enabled_torque"
    assert status.fault_code == 0
    assert status.current_a == pytest.approx(0.1 / 0.15, abs=0.025)  # 0.05 A steps
    # the status frame is at most two cycles old: compare with the plant's recent speed
    assert status.crank_speed_rad_s > 0.5
    assert status.crank_speed_rad_s == pytest.approx(rig.plant.crank_speed_rad_s, rel=0.05)
    assert 0.0 <= status.crank_angle_rad < 2 * math.pi
    assert rig.motor.counter_gap_count == 0
    assert rig.motor.status_count >= 100  # one status every 2 ms over 0.2 s
    assert rig.motor_ecu.repeated_command_count == 0


def test_torque_is_clamped_to_the_drives_peak():
    rig = Rig(motor_peak_torque_nm=1.0)
    try:
        rig.cycle(rig.motor.enable)
        rig.run(0.01, lambda: rig.motor.command_torque(3.0))
        assert rig.plant.motor_torque_nm == 1.0
        rig.run(0.01, lambda: rig.motor.command_torque(-4.5))
        assert rig.plant.motor_torque_nm == -1.0
    finally:
        rig.close()


def test_velocity_mode_regulates_crank_speed(rig):
    rig.cycle(rig.motor.enable)
    rig.run(3.0, lambda: rig.motor.command_velocity(3.0))
    assert rig.plant.crank_speed_rad_s == pytest.approx(3.0, rel=0.01)
    rig.cycle()
    assert rig.motor.status.state == "enabled_velocity"
    assert rig.motor.status.crank_speed_rad_s == pytest.approx(3.0, rel=0.01)
    # the steady torque balances the friction: (0.5 * 3 + 1) / 49 N m at the motor shaft
    assert rig.plant.motor_torque_nm == pytest.approx((0.5 * 3.0 + 1.0) / 49.0, rel=0.05)


def test_disable_zeroes_torque_and_holds_the_crank(rig):
    rig.cycle(rig.motor.enable)
    rig.run(0.05, lambda: rig.motor.command_torque(0.2))
    rig.cycle(rig.motor.disable)
    rig.run(0.01, rig.motor.resend)
    assert rig.plant.motor_torque_nm == 0.0
    assert rig.plant.crank_hold is True
    assert rig.plant.crank_speed_rad_s == 0.0
    assert rig.motor.status.state == "disabled"


def test_set_points_while_disabled_never_start_the_motor(rig):
    rig.run(0.05, lambda: rig.motor.command_torque(0.5))
    assert rig.motor.enabled is False
    assert rig.plant.motor_torque_nm == 0.0
    assert rig.plant.crank_hold is True
    assert rig.motor.status.state == "disabled"


def test_out_of_range_command_sends_nothing(rig):
    rig.cycle(rig.motor.enable)
    sent = rig.network.tx_count
    with pytest.raises(ProtocolError):
        rig.motor.command_torque(6.0)
    with pytest.raises(ProtocolError):
        rig.strut.lock(0.7)
    assert rig.network.tx_count == sent
    assert rig.motor.torque_nm == 0.0


def test_motor_command_timeout_stops_the_drive_and_latches(rig):
    rig.cycle(rig.motor.enable)
    rig.run(0.05, lambda: rig.motor.command_torque(0.2))
    last_command_s = rig.motor_ecu.last_command_s
    # the PC stops commanding (its heartbeat goes on)
    while rig.motor_ecu.state != "fault":
        rig.cycle()
        assert rig.now_s < 1.0
    tripped_s = rig.now_s - DT_S  # the ECU tripped in the last cycle's process()
    assert tripped_s - last_command_s == pytest.approx(0.051, abs=1e-6)
    assert rig.plant.motor_torque_nm == 0.0
    assert rig.plant.crank_hold is True
    rig.run(0.005)
    assert rig.motor.status.state == "fault"
    assert rig.motor.status.fault_code == protocol.FaultCode.COMMAND_TIMEOUT
    with pytest.raises(DeviceFaultError, match="command_timeout"):
        rig.motor.check_fault()
    # torque commands do not restart a faulted drive
    rig.run(0.01, lambda: rig.motor.command_torque(0.2))
    assert rig.plant.motor_torque_nm == 0.0 and rig.motor.status.state == "fault"
    # disable acknowledges, enable restarts
    rig.cycle(rig.motor.disable)
    rig.run(0.004, rig.motor.resend)
    assert rig.motor.status.state == "disabled" and rig.motor.status.fault_code == 0
    rig.motor.check_fault()
    rig.cycle(rig.motor.enable)
    rig.run(0.01, lambda: rig.motor.command_torque(0.2))
    assert rig.plant.motor_torque_nm == pytest.approx(0.2)


def test_repeated_counters_do_not_feed_the_watchdog(rig):
    rig.cycle(rig.motor.enable)
    frozen = {"DriveMode": "torque", "TorqueCommand": 0.2, "VelocityCommand": 0.0, "Counter": 9}
    rig.run(0.1, lambda: rig.network.send("MotorCommand", 1, frozen))
    assert rig.motor_ecu.state == "fault"
    assert rig.motor_ecu.fault_code == protocol.FaultCode.COMMAND_TIMEOUT
    assert rig.motor_ecu.repeated_command_count >= 50


def test_pc_fault_state_stops_every_device(rig):
    rig.cycle(rig.motor.enable)
    rig.run(0.02, lambda: (rig.motor.command_torque(0.2), rig.strut.lock(0.33)))
    rig.network.set_pc_state("fault")
    # the heartbeat is due every 100 ms; run until it went out
    rig.run(0.11, lambda: (rig.motor.resend(), rig.strut.resend()))
    assert rig.motor_ecu.fault_code == protocol.FaultCode.PC_FAULT
    assert rig.strut_ecu.fault_code == protocol.FaultCode.PC_FAULT
    assert rig.plant.motor_torque_nm == 0.0
    assert rig.plant.lock_target_m == pytest.approx(rig.plant.strut_position_m, abs=1e-3)


def test_lost_pc_heartbeat_stops_the_drive(rig):
    rig.cycle(rig.motor.enable)
    rig.run(0.05, lambda: rig.motor.command_torque(0.1))
    rig.heartbeat = False  # commands go on, the PC's own heartbeat stops
    rig.run(0.5, lambda: rig.motor.command_torque(0.1))
    assert rig.motor_ecu.fault_code == protocol.FaultCode.HEARTBEAT_LOST
    assert rig.plant.motor_torque_nm == 0.0


# ------------------------------------------------------------------------------ strut
def test_strut_lock_moves_then_locks_then_releases(rig):
    rig.cycle(lambda: rig.strut.lock(0.33))
    assert rig.plant.lock_target_m == pytest.approx(0.33, abs=5e-6)
    rig.run(0.1, rig.strut.resend)
    assert rig.strut.status.state == "moving"  # 10 mm at 20 mm/s takes about 0.5 s
    rig.run(1.0, rig.strut.resend)
    status = rig.strut.require_fresh(rig.now_s)
    assert isinstance(status, StrutStatus)
    assert status.state == "locked"
    assert status.position_m == pytest.approx(0.33, abs=2e-4)
    assert status.force_n == pytest.approx(5000.0 * (0.34 - rig.plant.strut_position_m), abs=0.2)
    assert rig.plant.lock_calls == 1  # the lock came with the first cycle; resends change nothing
    rig.cycle(rig.strut.release)
    rig.run(0.01)
    assert rig.plant.lock_target_m is None
    assert rig.strut.status.state == "released"
    assert rig.strut.counter_gap_count == 0


def test_strut_command_timeout_holds_where_it_is_and_latches(rig):
    rig.run(0.02, lambda: rig.strut.lock(0.33))
    rig.run(0.06)
    held_m = rig.plant.lock_target_m
    assert held_m is not None and held_m != 0.33  # held where it was (still moving to 0.33)
    assert held_m == pytest.approx(rig.plant.strut_position_m, abs=1e-3)
    assert rig.strut.status.state == "fault"
    assert rig.strut.status.fault_code == protocol.FaultCode.COMMAND_TIMEOUT
    with pytest.raises(DeviceFaultError):
        rig.strut.check_fault()
    rig.run(0.01, lambda: rig.strut.lock(0.33))
    assert rig.plant.lock_target_m == held_m  # energising commands are ignored in fault
    rig.cycle(rig.strut.release)
    rig.run(0.003, rig.strut.resend)
    assert rig.plant.lock_target_m is None
    assert rig.strut.status.state == "released" and rig.strut.status.fault_code == 0


def test_reserved_strut_modes_are_refused(rig):
    rig.run(0.01, lambda: rig.strut.lock(0.33))
    rig.cycle(lambda: rig.network.send("StrutCommand", 2, {"StrutMode": "force", "LockPosition": 0.0}))
    rig.run(0.003)
    assert rig.strut.status.state == "fault"
    assert rig.strut.status.fault_code == protocol.FaultCode.UNSUPPORTED_MODE
    assert rig.plant.lock_target_m == pytest.approx(rig.plant.strut_position_m, abs=1e-3)


# ------------------------------------------------------------------------------ freshness
def test_silent_device_becomes_stale_after_its_timeout(rig):
    rig.run(0.02)
    assert rig.motor.is_fresh(rig.now_s) and rig.strut.is_fresh(rig.now_s)
    assert rig.motor.status_timeout_s == pytest.approx(0.006)
    assert rig.strut.status_timeout_s == pytest.approx(0.003)
    rig.motor_ecu.muted = True
    rig.cycle()  # drains the last status sent before the mute
    last_s = rig.motor.status.received_s
    while rig.motor.is_fresh(rig.now_s):
        rig.cycle()
    assert rig.now_s - last_s == pytest.approx(0.007, abs=1e-9)  # first age beyond 6 ms
    assert rig.motor.status_age_s(rig.now_s) > 0.006
    with pytest.raises(DeviceStaleError):
        rig.motor.require_fresh(rig.now_s)
    assert rig.strut.is_fresh(rig.now_s)  # the other device is still talking
    rig.motor_ecu.muted = False
    rig.run(0.003)
    assert rig.motor.is_fresh(rig.now_s)


def test_no_status_yet_is_stale():
    r = Rig()
    try:
        assert r.motor.status is None
        assert r.motor.status_age_s(0.0) == math.inf
        assert not r.motor.is_fresh(0.0)
        with pytest.raises(DeviceStaleError):
            r.strut.require_fresh(0.0)
        r.motor.check_fault()  # no status, no fault
    finally:
        r.close()


# ------------------------------------------------------------------------------ measurements
def test_each_driver_gives_its_measurements_and_the_log_record_of_its_status(rig):
    """What the engine asks every driver each tick: its measurement keys (NaN before the first
    status) and the log record of its latest status (docs/run-log-format.md)."""
    drivers = (rig.motor, rig.strut, rig.drive)
    measurements = {}
    for driver in drivers:
        assert driver.status_record(0.0) is None
        driver.measure_into(measurements)
    assert list(measurements) == ["crank_angle_rad", "crank_speed_rad_s", "motor_current_a", "strut_position_m",
                                  "strut_velocity_mps", "strut_force_n", "strut_current_a"]
    assert list(measurements) == [k for d in drivers for k in d.measurement_names]
    assert all(math.isnan(v) for v in measurements.values())

    def command():
        rig.motor.command_torque(0.1)
        rig.strut.lock(0.33)

    rig.cycle(rig.motor.enable)
    rig.run(0.3, command)
    rig.cycle()
    now_s = rig.now_s + 0.0005
    for driver in drivers:
        driver.measure_into(measurements)
    motor, strut, drive = rig.motor.status, rig.strut.status, rig.drive.status
    assert measurements == {"crank_angle_rad": motor.crank_angle_rad, "crank_speed_rad_s": motor.crank_speed_rad_s,
                            "motor_current_a": motor.current_a, "strut_position_m": strut.position_m,
                            "strut_velocity_mps": strut.velocity_mps, "strut_force_n": strut.force_n,
                            "strut_current_a": drive.current_a}
    assert measurements["crank_speed_rad_s"] > 0.5 and measurements["strut_current_a"] != 0.0
    record = rig.motor.status_record(now_s)
    assert record == {"time_s": now_s, "crank_angle_rad": motor.crank_angle_rad,
                      "crank_speed_rad_s": motor.crank_speed_rad_s, "current_a": motor.current_a,
                      "state": "enabled_torque", "fault_code": 0, "counter": motor.counter,
                      "age_s": rig.motor.status_age_s(now_s)}
    assert list(record) == ["time_s", "crank_angle_rad", "crank_speed_rad_s", "current_a", "state",
                            "fault_code", "counter", "age_s"]
    assert type(record["state"]) is str and type(record["fault_code"]) is int and type(record["counter"]) is int
    record = rig.strut.status_record(now_s)
    assert record == {"time_s": now_s, "position_m": strut.position_m, "velocity_mps": strut.velocity_mps,
                      "force_n": strut.force_n, "state": str(strut.state), "fault_code": 0, "counter": strut.counter,
                      "age_s": rig.strut.status_age_s(now_s)}
    assert list(record) == ["time_s", "position_m", "velocity_mps", "force_n", "state", "fault_code",
                            "counter", "age_s"]
    assert type(record["state"]) is str and record["state"] in ("moving", "locked")
    record = rig.drive.status_record(now_s)
    assert record == {"time_s": now_s, "current_a": drive.current_a, "counter": drive.counter,
                      "age_s": rig.drive.status_age_s(now_s)}
    assert list(record) == ["time_s", "current_a", "counter", "age_s"]
    assert 0.0 < record["age_s"] < rig.drive.status_timeout_s


def test_the_travel_monitor_gives_the_horizontal_force_as_the_strut_force(rig):
    """On the vehicle models the StrutTravel frame's horizontal force (+-16 kN) replaces the
    StrutStatus force (+-3 kN) as strut_force_n: read after the strut, it wins."""
    travel = StrutTravelMonitor(rig.network, node_id=2)
    measurements = {}
    rig.strut.measure_into(measurements)
    travel.measure_into(measurements)
    assert list(measurements) == ["strut_position_m", "strut_velocity_mps", "strut_force_n",
                                  "suspension_travel_m", "vertical_force_n"]
    assert all(math.isnan(v) for v in measurements.values()) and travel.status_record(0.0) is None
    rig.strut.status = StrutStatus(0.33, 0.01, 3000.0, "locked", 0, 5, 0.010)  # saturated on the wire
    travel.status = StrutTravelStatus(0.012, -250.5, 3465.0, 9, 0.011)
    rig.strut.measure_into(measurements)
    travel.measure_into(measurements)
    assert measurements == {"strut_position_m": 0.33, "strut_velocity_mps": 0.01, "strut_force_n": 3465.0,
                            "suspension_travel_m": 0.012, "vertical_force_n": -250.5}
    record = travel.status_record(0.0115)
    assert record == {"time_s": 0.0115, "suspension_travel_m": 0.012, "vertical_force_n": -250.5,
                      "horizontal_force_n": 3465.0, "counter": 9, "age_s": pytest.approx(0.0005)}
    assert list(record) == ["time_s", "suspension_travel_m", "vertical_force_n", "horizontal_force_n",
                            "counter", "age_s"]
    travel.status = None  # no StrutTravel yet: the force is unknown, whatever StrutStatus says
    travel.measure_into(measurements)
    assert math.isnan(measurements["strut_force_n"]) and measurements["strut_position_m"] == 0.33


# ------------------------------------------------------------------------------ bad frames
def test_unknown_and_malformed_frames_are_counted_and_ignored(rig):
    rogue = rig.bus()
    rig.run(0.01)
    good = rig.motor.status
    status_count = rig.motor.status_count
    rig.network.poll()
    rig.network.drain_frame_log()
    base_rx = rig.network.rx_count
    frames = [
        can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False),  # unknown id
        can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=True),  # 29-bit id
        can.Message(arbitration_id=0x181, is_remote_frame=True, dlc=8, is_extended_id=False),
        can.Message(arbitration_id=0x181, data=bytes(4), is_extended_id=False),  # short
        can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False),  # CRC wrong
        can.Message(arbitration_id=0x182, data=bytes(6) + bytes([0x09, 0]), is_extended_id=False),  # CRC wrong
        # a well-formed StrutStatus with the CRC of node 1's id: rejected on 0x182
        can.Message(arbitration_id=0x182, data=with_crc(0x181, bytes(7)), is_extended_id=False),
    ]
    for msg in frames:
        rogue.send(msg)
    assert rig.network.poll() == len(frames)
    assert rig.network.unknown_count == 3
    assert rig.network.malformed_count == 4
    assert rig.network.crc_error_count == 3
    assert rig.network.counters()["crc_error_count"] == 3
    assert rig.network.rx_count == base_rx + len(frames)
    assert rig.motor.status is good and rig.motor.status_count == status_count
    log = rig.network.drain_frame_log()
    assert [f.arbitration_id for f in log] == [m.arbitration_id for m in frames]
    assert all(f.direction == "rx" for f in log)
    # the ECU ignores the same kind of garbage on its side
    rogue.send(can.Message(arbitration_id=0x201, data=bytes(3), is_extended_id=False))
    rogue.send(can.Message(arbitration_id=0x201, data=with_crc(0x201, bytes([0x0F]) + bytes(6)),
                           is_extended_id=False))  # CRC right, DriveMode 15 unknown
    # torque mode, counter 3, 1 N m: with a wrong CRC it must not start the drive
    rogue.send(can.Message(arbitration_id=0x201, data=bytes([0x31, 0xE8, 0x03, 0, 0, 0, 0, 0]),
                           is_extended_id=False))
    rogue.send(can.Message(arbitration_id=0x301, data=bytes(8), is_extended_id=False))
    malformed, ignored = rig.motor_ecu.malformed_count, rig.motor_ecu.ignored_count
    crc_errors = rig.motor_ecu.crc_error_count
    rig.cycle()
    assert rig.motor_ecu.malformed_count == malformed + 3
    assert rig.motor_ecu.crc_error_count == crc_errors + 1
    assert rig.motor_ecu.ignored_count >= ignored + 1
    assert rig.motor_ecu.state == "disabled"
    assert rig.plant.motor_torque_nm == 0.0


def test_a_command_with_any_flipped_bit_is_ignored_by_the_ecu(rig):
    rig.run(0.002)
    rig.network.poll()
    for bit in range(64):
        frame = protocol.make_frame("MotorCommand", 1, {"DriveMode": "torque", "Counter": bit % 16,
                                                        "TorqueCommand": 0.5, "VelocityCommand": 0.0})
        data = bytearray(frame.data)
        data[bit // 8] ^= 1 << (bit % 8)
        rig.network.bus.send(can.Message(arbitration_id=0x201, data=bytes(data), is_extended_id=False))
        rig.motor_ecu.process(rig.now_s)
    assert rig.motor_ecu.crc_error_count == 64 and rig.motor_ecu.malformed_count == 64
    assert rig.motor_ecu.state == "disabled" and rig.plant.motor_torque_nm == 0.0
    assert rig.motor_ecu.last_command_s is None  # none of them counted as a command


def test_corrupted_commands_make_the_drive_stop_on_its_command_timeout():
    r = Rig()
    try:
        flip = BitFlipBus(r.motor_ecu.bus, "rx")
        r.motor_ecu.bus = flip
        torques = set()
        r.cycle(r.motor.enable)
        r.run(0.05, lambda: r.motor.command_torque(0.2))
        last_good_s = r.motor_ecu.last_command_s
        flip.active = True  # from now on every command and heartbeat reaching the drive is corrupted
        start_s = r.now_s
        while r.motor_ecu.state != "fault":
            r.cycle(lambda: r.motor.command_torque(0.2))
            torques.add(r.plant.motor_torque_nm)
            assert r.now_s - start_s < 0.2
        tripped_s = r.now_s - DT_S
        assert r.motor_ecu.fault_code == protocol.FaultCode.COMMAND_TIMEOUT
        assert tripped_s - last_good_s == pytest.approx(0.051, abs=1e-6)  # the 50 ms watchdog
        assert torques <= {0.2, 0.0}  # no corrupted set point ever reached the plant
        assert r.plant.motor_torque_nm == 0.0 and r.plant.crank_hold is True
        # every corrupted command and heartbeat was counted (the strut's frames it ignores by id)
        assert r.motor_ecu.crc_error_count == sum(i in (0x201, 0x700) for i in flip.flipped_ids) >= 50
        assert r.motor_ecu.last_command_s == last_good_s
        r.run(0.005, lambda: r.motor.command_torque(0.2))
        with pytest.raises(DeviceFaultError, match="command_timeout"):
            r.motor.check_fault()  # the PC learns it from the (intact) status
    finally:
        r.close()


def test_corrupted_statuses_are_counted_and_the_device_goes_stale():
    r = Rig()
    try:
        flip = BitFlipBus(r.strut_ecu.bus, "tx")
        r.strut_ecu.bus = flip
        r.run(0.02)
        assert r.strut.is_fresh(r.now_s)
        flip.active = True
        r.cycle()  # drains the last intact status
        good, count = r.strut.status, r.strut.status_count
        r.run(0.01)
        r.network.poll()
        assert r.strut.status is good and r.strut.status_count == count
        assert not r.strut.is_fresh(r.now_s)
        assert r.network.crc_error_count == r.network.malformed_count == flip.flipped
        assert flip.flipped_ids.count(0x182) == 11 and flip.flipped_ids.count(0x2A2) == 3
        assert not r.drive.is_fresh(r.now_s + 0.001)  # the last intact one was received at 16 ms
        assert r.motor.is_fresh(r.now_s)  # the motor's statuses are intact
    finally:
        r.close()


def test_duplicate_routing_is_refused(rig):
    with pytest.raises(ProtocolError):
        RoadMotorDriver(rig.network, node_id=1)


# ------------------------------------------------------------------------------ the log
def test_raw_frame_log_has_every_frame_in_both_directions(rig):
    sniffer = rig.bus()
    rig.run(0.03, lambda: (rig.motor.command_torque(0.0), rig.strut.lock(0.33)))
    rig.network.poll()
    log = rig.network.drain_frame_log()
    seen = []
    while (msg := sniffer.recv(0.0)) is not None:
        seen.append(msg)
    tx = [f for f in log if f.direction == "tx"]
    rx = [f for f in log if f.direction == "rx"]
    assert len(tx) == rig.network.tx_count == 30 + 30 + 1  # motor, strut, one heartbeat
    assert len(rx) == rig.network.rx_count == (rig.motor_ecu.status_count + rig.strut_ecu.status_count
                                               + rig.strut_ecu.drive_count)
    assert sorted((m.arbitration_id, bytes(m.data)) for m in seen) == sorted(
        (f.arbitration_id, f.data) for f in log
    )
    assert all(isinstance(f, RawFrame) and len(f.data) == 8 for f in log)
    times = [f.time_s for f in log]
    assert times == sorted(times)
    assert rig.network.drain_frame_log() == []
    assert rig.network.frame_log_dropped == 0


def test_frame_log_limit_drops_oldest_and_counts():
    channel = f"test-log-{uuid.uuid4()}"
    bus = open_bus("virtual", channel, None)
    try:
        t = [0.0]
        net = CanNetwork(bus, lambda: t[0], frame_log_limit=3)
        for i in range(5):
            t[0] = float(i)
            net.send("StrutCommand", 2, {"StrutMode": "release", "LockPosition": 0.0})
        log = net.drain_frame_log()
        assert [f.time_s for f in log] == [2.0, 3.0, 4.0]
        assert [f.data[0] >> 4 for f in log] == [2, 3, 4]  # counters
        assert net.frame_log_dropped == 2
    finally:
        bus.shutdown()


def test_heartbeat_every_period_on_a_fixed_grid():
    channel = f"test-hb-{uuid.uuid4()}"
    bus = open_bus("virtual", channel, None)
    try:
        net = CanNetwork(bus, lambda: 0.0)
        sent = [k for k in range(1000) if net.tick(k * 0.001)]
        assert sent == [0, 100, 200, 300, 400, 500, 600, 700, 800, 900]
        assert net.tick(1.35) and not net.tick(1.36) and net.tick(1.45)  # late: one, then period
        with pytest.raises(ValueError):
            net.set_pc_state("sleepy")
    finally:
        bus.shutdown()


# ------------------------------------------------------------------------------ node ids
def test_node_ids_from_config_shift_every_frame():
    r = Rig(motor_node=5, strut_node=9)
    try:
        sniffer = r.bus()
        r.cycle(r.motor.enable)
        r.run(0.01, lambda: (r.motor.command_torque(0.1), r.strut.lock(0.33)))
        ids = set()
        while (msg := sniffer.recv(0.0)) is not None:
            ids.add(msg.arbitration_id)
        assert ids == {0x185, 0x189, 0x2A9, 0x205, 0x209, 0x700}
        assert r.plant.motor_torque_nm == pytest.approx(0.1)
        assert r.motor.status.state == "enabled_torque"
        assert r.strut.status.state == "moving"
        assert r.network.unknown_count == 0
    finally:
        r.close()


# ------------------------------------------------------------------------------ determinism
def test_same_calls_give_the_same_frames():
    def scenario():
        r = Rig()
        try:
            r.cycle(r.motor.enable)
            r.run(0.2, lambda: (r.motor.command_velocity(2.0), r.strut.lock(0.335)))
            r.run(0.1)
            return [(f.time_s, f.arbitration_id, f.data, f.direction) for f in r.network.drain_frame_log()]
        finally:
            r.close()

    first, second = scenario(), scenario()
    assert len(first) > 500
    assert first == second


def test_strut_drive_current_follows_the_lock_force_and_is_zero_when_released(rig):
    """StrutDrive: every 5 ms, the lock force over the actuator's force constant while the strut
    holds; nothing flows while released; stale after three periods of silence."""
    drive = rig.drive
    assert drive.status_timeout_s == pytest.approx(0.015)
    rig.run(0.02, rig.strut.release)
    assert drive.status.current_a == 0.0 and drive.status_count == 4
    rig.run(2.0, lambda: rig.strut.lock(0.33))
    force_n = rig.plant.strut_force_n
    assert force_n == pytest.approx(5000 * (0.34 - 0.33), abs=1.0)
    assert drive.status.current_a == pytest.approx(force_n / 150.0, abs=0.006)
    assert drive.counter_gap_count == 0
    rig.strut_ecu.drive_extra_load_n = 900.0  # an overload acting with the force: +6 A
    rig.run(0.01, rig.strut.resend)
    assert drive.status.current_a == pytest.approx((force_n + 900.0) / 150.0, abs=0.006)
    # a lock force towards smaller d: a negative current (s12 two's complement on the wire)
    sniffer = rig.bus()
    rig.strut_ecu.drive_extra_load_n = 0.0
    rig.run(2.0, lambda: rig.strut.lock(0.35))
    force_n = rig.plant.strut_force_n
    assert force_n == pytest.approx(-50.0, abs=1.0)
    rig.strut_ecu.drive_extra_load_n = 900.0  # the overload adds to the magnitude
    rig.run(0.01, rig.strut.resend)
    expected_a = (force_n - 900.0) / 150.0
    assert drive.status.current_a == pytest.approx(expected_a, abs=0.006)
    raw = [bytes(m.data) for m in iter(lambda: sniffer.recv(0.0), None) if m.arbitration_id == 0x2A2][-1]
    word = int.from_bytes(raw[:2], "little") & 0xFFF
    assert word - 4096 == round(expected_a / 0.01) and raw == with_crc(0x2A2, raw[:7])
    rig.strut_ecu.muted = True
    rig.run(0.016, rig.strut.resend)
    assert not drive.is_fresh(rig.now_s)


# ------------------------------------------------------------------------------ independent peers
def _independent_db():
    from pathlib import Path

    return cantools.database.load_file(Path(__file__).resolve().parents[2] / "drivers" / "rig.dbc")


def _signals_with_crc(db, name, signals):
    """``signals`` plus the Crc this test computes over cantools' own encoding of them."""
    message = db.get_message_by_name(name)
    data = message.encode({**signals, "Crc": 0})
    return {**signals, "Crc": crc8_autosar(bytes([message.frame_id & 0xFF]) + bytes(data[:7]))}


def _crc_is_right(db, name, decoded):
    """Whether the Crc a peer decoded is the one this test computes for the other signals."""
    return decoded["Crc"] == _signals_with_crc(db, name, {k: v for k, v in decoded.items() if k != "Crc"})["Crc"]


def test_drivers_against_a_cantools_tester_playing_the_devices():
    channel = f"test-tester-pc-{uuid.uuid4()}"
    pc_bus = open_bus("virtual", channel, None)
    peer_bus = can.Bus(interface="virtual", channel=channel)
    db = _independent_db()
    tester = cantools.tester.Tester("RIG_PC", db, peer_bus)
    tester._notifier.timeout = 0.01  # only to make stop() quick
    try:
        t = [0.5]
        net = CanNetwork(pc_bus, lambda: t[0])
        motor = RoadMotorDriver(net)
        strut = ControlStrutDriver(net)
        motor_status = {"CrankAngle": 1.0, "CrankSpeed": -2.0, "MotorCurrent": 3.5,
                        "DriveState": "enabled_torque", "Counter": 4, "FaultCode": 0}
        tester.send("MotorStatus", _signals_with_crc(db, "MotorStatus", motor_status))
        tester.send("StrutStatus", _signals_with_crc(db, "StrutStatus", {
            "Position": 0.3, "Velocity": 0.01, "Force": -12.0, "StrutState": "locked", "Counter": 2,
            "FaultCode": 0}))
        assert net.poll() == 2
        assert net.malformed_count == 0
        assert motor.status.crank_angle_rad == pytest.approx(1.0, abs=1e-4)
        assert motor.status.crank_speed_rad_s == pytest.approx(-2.0)
        assert motor.status.current_a == pytest.approx(3.5)
        assert motor.status.state == "enabled_torque" and motor.status.counter == 4
        assert motor.status.received_s == 0.5
        assert strut.status.position_m == pytest.approx(0.3)
        assert strut.status.velocity_mps == pytest.approx(0.01)
        assert strut.status.force_n == pytest.approx(-12.0)
        assert strut.status.state == "locked"
        # the same status with a wrong Crc is counted and ignored
        wrong = _signals_with_crc(db, "MotorStatus", dict(motor_status, Counter=5, CrankSpeed=9.0))
        tester.send("MotorStatus", dict(wrong, Crc=wrong["Crc"] ^ 0x01))
        assert net.poll() == 1
        assert net.malformed_count == net.crc_error_count == 1
        assert motor.status.counter == 4 and motor.status.crank_speed_rad_s == pytest.approx(-2.0)
        motor.enable()
        motor.command_torque(1.5)
        strut.lock(0.2)
        got = tester.expect("MotorCommand", {"DriveMode": "torque", "TorqueCommand": 0.0, "Counter": 0}, timeout=2.0)
        assert got and _crc_is_right(db, "MotorCommand", got)
        got = tester.expect("MotorCommand", {"Counter": 1}, timeout=2.0)
        assert got["DriveMode"] == "torque" and got["TorqueCommand"] == pytest.approx(1.5)
        assert _crc_is_right(db, "MotorCommand", got)
        got = tester.expect("StrutCommand", None, timeout=2.0)
        assert got["StrutMode"] == "lock" and got["LockPosition"] == pytest.approx(0.2)
        assert _crc_is_right(db, "StrutCommand", got)
    finally:
        tester._notifier.stop()
        peer_bus.shutdown()
        pc_bus.shutdown()


def test_motor_ecu_against_a_cantools_tester_playing_the_pc():
    channel = f"test-tester-ecu-{uuid.uuid4()}"
    ecu_bus = open_bus("virtual", channel, None)
    peer_bus = can.Bus(interface="virtual", channel=channel)
    db = _independent_db()
    tester = cantools.tester.Tester("ROAD_MOTOR", db, peer_bus)
    tester._notifier.timeout = 0.01  # only to make stop() quick
    plant = PlantDouble()
    ecu = SimMotorEcu(ecu_bus, plant)
    try:
        # a command whose Crc is off by one bit is not obeyed
        bad = _signals_with_crc(db, "MotorCommand", {"DriveMode": "torque", "Counter": 0,
                                                     "TorqueCommand": 2.0, "VelocityCommand": 0.0})
        tester.send("MotorCommand", dict(bad, Crc=bad["Crc"] ^ 0x80))
        ecu.process(0.0)
        assert ecu.state == "disabled" and plant.motor_torque_nm == 0.0
        assert ecu.crc_error_count == ecu.malformed_count == 1
        tester.send("MotorCommand", _signals_with_crc(db, "MotorCommand", {
            "DriveMode": "torque", "Counter": 1, "TorqueCommand": 0.75, "VelocityCommand": 0.0}))
        ecu.process(0.002)  # virtual sends are synchronous: the frame is already queued
        assert ecu.state == "enabled_torque"
        assert plant.motor_torque_nm == pytest.approx(0.75)
        got = tester.expect("MotorStatus", {"DriveState": "enabled_torque"}, timeout=2.0)
        assert got is not None and got["FaultCode"] == "none"
        assert _crc_is_right(db, "MotorStatus", {**got, "FaultCode": 0, "DriveState": "enabled_torque"})
    finally:
        tester._notifier.stop()
        peer_bus.shutdown()
        ecu_bus.shutdown()


def test_ecus_against_hand_built_frames():
    """The PC side is raw bytes packed by hand from docs/can-protocol.md; so is the check."""
    channel = f"test-raw-{uuid.uuid4()}"
    pc = open_bus("virtual", channel, None)
    plant = PlantDouble()
    motor_ecu = SimMotorEcu(open_bus("virtual", channel, None), plant)
    strut_ecu = SimStrutEcu(open_bus("virtual", channel, None), plant)
    try:
        def send(fid, data):
            pc.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))

        # MotorCommand 0x201: mode torque (1), counter 0; torque 0.25 N m = 250; velocity 0
        send(0x201, with_crc(0x201, bytes([0x01]) + struct.pack("<hh", 250, 0) + bytes(2)))
        # StrutCommand 0x202: mode lock (1), counter 0; position 0.33 m = 33000 x 1e-5 m
        send(0x202, with_crc(0x202, bytes([0x01]) + struct.pack("<H", 33000) + bytes(4)))
        # PcHeartbeat 0x700: state running (2), counter 0
        send(0x700, with_crc(0x700, bytes([0x02]) + bytes(6)))
        plant.crank_speed_rad_s = 1.234
        plant.crank_angle = 3 * math.pi  # wraps to pi
        motor_ecu.process(0.0)
        strut_ecu.process(0.0)
        assert plant.motor_torque_nm == pytest.approx(0.25)
        assert plant.lock_target_m == pytest.approx(0.33)
        assert motor_ecu.pc_state == "running"
        frames = {}
        while (msg := pc.recv(0.0)) is not None:
            frames[msg.arbitration_id] = (bytes(msg.data), msg.timestamp)
        assert set(frames) == {0x181, 0x182, 0x2A2}
        for fid, (data, _) in frames.items():
            assert data == with_crc(fid, data[:7])
        # StrutDrive 0x2A2: current s12 in 0.01 A steps; the lock carries 100 N at 150 N/A
        word = int.from_bytes(frames[0x2A2][0][:7], "little")
        assert word & 0xFFF == round(100.0 / 150.0 / 0.01) and (word >> 52) & 0xF == 0
        angle_raw, speed_raw, tail = struct.unpack("<Hh3s", frames[0x181][0][:7])
        tail = int.from_bytes(tail, "little")  # bits 32..55: current s12, state u2, fault u6, counter u4
        assert angle_raw == 32768  # pi is half a turn of 65536 counts
        assert speed_raw == 1234
        assert tail & 0xFFF == round(0.25 / 0.15 / 0.05)  # 0.05 A steps
        assert (tail >> 12) & 0x3 == 1 and (tail >> 14) & 0x3F == 0 and tail >> 20 == 0  # enabled_torque
        word = int.from_bytes(frames[0x182][0][:7], "little")
        assert word & 0xFFFF == 32000  # the double starts at 0.32 m
        assert (word >> 16) & 0x7FFF == 0  # velocity
        assert (word >> 31) & 0x1FFF == round(5000 * 0.02)  # force, 1 N steps
        assert (word >> 44) & 0x3 == 1 and (word >> 46) & 0x3F == 0  # moving, no fault
        assert frames[0x181][1] == 0.0  # stamped with the virtual time
        # a second status two periods later carries counter 1
        motor_ecu.process(0.001)
        assert pc.recv(0.0) is None  # not due yet (2 ms period)
        send(0x201, with_crc(0x201, bytes([0x11]) + struct.pack("<hh", 250, 0) + bytes(2)))
        motor_ecu.process(0.002)
        msg = pc.recv(0.0)
        assert msg.arbitration_id == 0x181 and msg.data[6] >> 4 == 1 and msg.timestamp == 0.002
        assert bytes(msg.data) == with_crc(0x181, bytes(msg.data[:7]))
        # the same command with one bit of its torque flipped (and its old CRC) is not obeyed
        data = bytearray(with_crc(0x201, bytes([0x21]) + struct.pack("<hh", 250, 0) + bytes(2)))
        data[2] ^= 0x40  # 250 -> 16634: 16.6 N m
        send(0x201, bytes(data))
        motor_ecu.process(0.003)
        assert plant.motor_torque_nm == pytest.approx(0.25) and motor_ecu.crc_error_count == 1
        assert motor_ecu.command_counter.previous == 1
    finally:
        pc.shutdown()
        motor_ecu.bus.shutdown()
        strut_ecu.bus.shutdown()
