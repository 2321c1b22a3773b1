"""The in-process bus (drivers.can_bus.LocalBus): python-can's virtual-bus semantics without its
copies, fault injection on top of it."""

import threading
import uuid

import can
import pytest

from drivers import protocol
from drivers.can_bus import LOCAL_INTERFACE, LocalBus, drain, open_bus
from drivers.errors import CanBusError
from sim_backend.daq import SimSensor
from sim_backend.faults import FaultSpec, install_faults
from sim_backend.simulated_rig import SimDeviceSettings, SimulatedRig


@pytest.fixture
def channel():
    return f"test-local-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def pair(channel):
    """Two local buses on one channel, shut down after the test."""
    a = open_bus(LOCAL_INTERFACE, channel, None)
    b = open_bus(LOCAL_INTERFACE, channel, None)
    yield a, b
    a.shutdown()
    b.shutdown()


def _frame(fid, stamp=0.0, byte=0):
    return can.Message(timestamp=stamp, arbitration_id=fid, is_extended_id=False, data=bytes([byte] * 8))


def test_open_bus_selects_the_local_bus_and_it_is_a_python_can_bus(channel):
    bus = open_bus(LOCAL_INTERFACE, channel, None)
    try:
        assert isinstance(bus, LocalBus) and isinstance(bus, can.BusABC)
    finally:
        bus.shutdown()


def test_every_other_bus_receives_the_same_frame_in_order_but_not_the_sender(channel):
    a, b, c = (open_bus(LOCAL_INTERFACE, channel, None) for _ in range(3))
    try:
        frames = [_frame(0x181 + i, stamp=0.001 * i, byte=i) for i in range(5)]
        for f in frames:
            a.send(f)
        got_b = list(drain(b, "b"))
        got_c = list(drain(c, "c"))
        assert got_b == frames and got_c == frames
        assert all(x is y for x, y in zip(got_b, frames))  # no copy
        assert [m.timestamp for m in got_b] == [0.0, 0.001, 0.002, 0.003, 0.004]  # sender's time
        assert a.recv(0.0) is None  # not its own frames
        assert b.recv(0.0) is None  # drained
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_channels_are_separate_and_a_shut_down_bus_leaves_its_channel(channel):
    a = open_bus(LOCAL_INTERFACE, channel, None)
    b = open_bus(LOCAL_INTERFACE, channel, None)
    other = open_bus(LOCAL_INTERFACE, channel + "-other", None)
    try:
        a.send(_frame(0x100))
        assert other.recv(0.0) is None
        b.shutdown()
        b.shutdown()  # idempotent
        a.send(_frame(0x101))  # nobody else on the channel: not an error
        with pytest.raises(can.CanOperationError):
            b.send(_frame(0x102))
        with pytest.raises(CanBusError):
            list(drain(b, "b"))
    finally:
        for bus in (a, other):
            bus.shutdown()
    assert channel not in LocalBus._channels


def test_filters_apply_as_on_any_python_can_bus(channel):
    a = open_bus(LOCAL_INTERFACE, channel, None)
    b = open_bus(LOCAL_INTERFACE, channel, None, can_filters=[{"can_id": 0x182, "can_mask": 0x7FF}])
    try:
        a.send(_frame(0x181))
        a.send(_frame(0x182))
        # python-can's recv skips the filtered frame and waits for the next (as on any bus)
        assert b.recv(5.0).arbitration_id == 0x182
        assert b.recv(0.0) is None
    finally:
        a.shutdown()
        b.shutdown()


def test_a_blocking_receive_wakes_on_a_frame_from_another_thread(pair):
    a, b = pair
    assert b.recv(0.01) is None  # times out
    sender = threading.Timer(0.05, a.send, args=(_frame(0x181),))
    sender.start()
    msg = b.recv(30.0)  # returns when the frame comes, long before the timeout
    sender.join()
    assert msg is not None and msg.arbitration_id == 0x181


def test_can_faults_are_injected_on_the_simulated_rig_s_local_bus(channel):
    """The simulated rig's ECUs sit on local buses; the fault injector wraps them: a corrupted
    status reaches the PC with a wrong CRC, a dropped one not at all."""
    rig = SimulatedRig(can_channel=channel, motor=SimDeviceSettings(1, 0.002, 0.05),
                       strut=SimDeviceSettings(2, 0.001, 0.05), daq_channel_names=["body"],
                       daq_sample_rate_hz=5000.0, sensors=[SimSensor(0.1, 0.0, 0.0)], daq_range_v=10.0,
                       seed=0)
    pc = open_bus(LOCAL_INTERFACE, channel, None)
    try:
        rig.daq.start()
        assert all(isinstance(b, LocalBus) for b in rig._buses)
        install_faults(rig, [FaultSpec("can_corrupt", 0.01, device="control_strut", direction="tx"),
                             FaultSpec("can_drop", 0.01, device="road_motor", direction="tx")], 0)
        strut_id = protocol.frame_id(protocol.STRUT_STATUS, 2)
        motor_id = protocol.frame_id(protocol.MOTOR_STATUS, 1)
        before, after = [], []
        for k in range(1, 21):
            rig.advance_to(k * 1e-3)
            (before if k * 1e-3 < 0.0095 else after).extend(drain(pc, "pc"))
        assert {strut_id, motor_id} <= {m.arbitration_id for m in before}
        assert all(protocol.crc_ok(m.arbitration_id, m.data) for m in before)
        strut_after = [m for m in after if m.arbitration_id == strut_id]
        assert strut_after and not any(protocol.crc_ok(m.arbitration_id, m.data) for m in strut_after)
        assert not [m for m in after if m.arbitration_id == motor_id]
    finally:
        pc.shutdown()
        rig.close()


def test_status_frames_from_an_ecu_decode_on_the_pc_side(pair):
    pc, ecu = pair
    ecu.send(protocol.make_frame(protocol.STRUT_STATUS, 2, {
        "Position": 0.1, "Velocity": 0.0, "Force": 10.0, "StrutState": "locked",
        "FaultCode": 0, "Counter": 7}))
    msg = pc.recv(0.0)
    decoded = protocol.decode(protocol.STRUT_STATUS, msg.data, msg.arbitration_id)
    assert decoded["StrutState"] == "locked" and decoded["Counter"] == 7
