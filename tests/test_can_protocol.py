"""The rig's CAN protocol: the DBC, frame ids by node id, encoding, decoding, counters, the bus.

Known answers are written out byte by byte from the layout documented in docs/can-protocol.md
(little-endian, bit 0 = least significant bit of byte 0), not produced by the project's encoder.
"""

from __future__ import annotations

import math
import struct
import uuid
from pathlib import Path

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import protocol
from drivers.can_bus import open_bus
from drivers.errors import CanBusError, ProtocolError

DBC_PATH = Path(__file__).resolve().parents[1] / "drivers" / "rig.dbc"


def test_dbc_defines_the_frames_nodes_and_senders():
    db = protocol.database()
    assert {n.name for n in db.nodes} == {"RIG_PC", "ROAD_MOTOR", "CONTROL_STRUT"}
    expected = {
        "MotorStatus": (0x181, "ROAD_MOTOR", 0.002, 1),
        "StrutStatus": (0x182, "CONTROL_STRUT", 0.001, 2),
        "MotorCommand": (0x201, "RIG_PC", 0.001, 1),
        "StrutCommand": (0x202, "RIG_PC", 0.001, 2),
        "PcHeartbeat": (0x700, "RIG_PC", 0.1, 0),
    }
    assert set(protocol.message_names()) == set(expected)
    for name, (fid, sender, period_s, node) in expected.items():
        message = db.get_message_by_name(name)
        assert message.frame_id == fid
        assert not message.is_extended_frame
        assert message.length == 8
        assert message.senders == [sender]
        assert protocol.cycle_time_s(name) == pytest.approx(period_s)
        assert protocol.default_node_id(name) == node
        assert protocol.frame_id(name) == fid


def test_packaged_dbc_is_the_repository_file():
    assert protocol.database() is protocol.database()  # loaded once
    on_disk = cantools.database.load_file(DBC_PATH)
    assert [m.frame_id for m in on_disk.messages] == [m.frame_id for m in protocol.database().messages]


def test_node_id_shifts_frame_ids_canopen_style():
    assert protocol.function_code("MotorStatus") == 0x180
    assert protocol.function_code("StrutStatus") == 0x180
    assert protocol.function_code("MotorCommand") == 0x200
    assert protocol.function_code("StrutCommand") == 0x200
    assert protocol.function_code("PcHeartbeat") == 0x700
    assert protocol.frame_id("MotorStatus", 1) == 0x181
    assert protocol.frame_id("MotorStatus", 5) == 0x185
    assert protocol.frame_id("MotorCommand", 5) == 0x205
    assert protocol.frame_id("StrutStatus", 127) == 0x1FF
    assert protocol.frame_id("PcHeartbeat", 0) == 0x700
    for bad in (-1, 128, 1.0, True, "1"):
        with pytest.raises(ProtocolError):
            protocol.frame_id("MotorStatus", bad)
    with pytest.raises(ProtocolError):
        protocol.frame_id("PcHeartbeat", 127 + 1)
    with pytest.raises(ProtocolError):
        protocol.frame_id("NoSuchMessage", 1)


def test_motor_command_bytes_match_the_documented_layout():
    data = protocol.encode(
        "MotorCommand",
        {"DriveMode": "torque", "Counter": 5, "TorqueCommand": 1.234, "VelocityCommand": -2.5},
    )
    # byte 0: DriveMode (bits 0-3) = 1, Counter (bits 4-7) = 5; bytes 1-2: 1234 = 0x04D2 LE;
    # bytes 3-4: -2500 = 0xF63C LE; bytes 5-7 reserved zero.
    assert data == bytes([0x51, 0xD2, 0x04, 0x3C, 0xF6, 0x00, 0x00, 0x00])


def test_strut_command_and_heartbeat_bytes_match_the_documented_layout():
    data = protocol.encode("StrutCommand", {"StrutMode": "lock", "Counter": 15, "LockPosition": 0.34})
    assert data == bytes([0xF1]) + struct.pack("<H", 34000) + bytes(5)
    data = protocol.encode("PcHeartbeat", {"PcState": "fault", "Counter": 2})
    assert data == bytes([0x24]) + bytes(7)


def test_status_frames_decode_from_hand_built_bytes():
    angle_raw = 16384  # a quarter turn
    data = struct.pack("<Hhh", angle_raw, -1500, 1234) + bytes([(7 << 4) | 3, 1])
    values = protocol.decode("MotorStatus", data)
    assert values["CrankAngle"] == pytest.approx(math.pi / 2, abs=1e-12)
    assert values["CrankSpeed"] == pytest.approx(-1.5)
    assert values["MotorCurrent"] == pytest.approx(12.34)
    assert values["DriveState"] == "fault" and type(values["DriveState"]) is str
    assert values["Counter"] == 7
    assert values["FaultCode"] == 1 and type(values["FaultCode"]) is int

    data = struct.pack("<Hhh", 34012, -25, -4567) + bytes([(9 << 4) | 2, 0])
    values = protocol.decode("StrutStatus", data)
    assert values["Position"] == pytest.approx(0.34012)
    assert values["Velocity"] == pytest.approx(-0.0025)
    assert values["Force"] == pytest.approx(-456.7)
    assert values["StrutState"] == "locked"
    assert values["Counter"] == 9
    assert values["FaultCode"] == 0


def _status_signals():
    return {
        "CrankAngle": 6.0,
        "CrankSpeed": 3.25,
        "MotorCurrent": -2.5,
        "DriveState": "enabled_velocity",
        "Counter": 11,
        "FaultCode": 0,
    }


def test_round_trip_of_every_message():
    cases = {
        "MotorStatus": _status_signals(),
        "StrutStatus": {"Position": 0.33, "Velocity": -0.012, "Force": 250.5,
                        "StrutState": "moving", "Counter": 0, "FaultCode": 4},
        "MotorCommand": {"DriveMode": "velocity", "Counter": 3, "TorqueCommand": -4.999,
                         "VelocityCommand": 19.5},
        "StrutCommand": {"StrutMode": "release", "Counter": 8, "LockPosition": 0.0},
        "PcHeartbeat": {"PcState": "running", "Counter": 14},
    }
    db = protocol.database()
    for name, signals in cases.items():
        decoded = protocol.decode(name, protocol.encode(name, signals))
        assert set(decoded) == set(signals)
        for key, value in signals.items():
            if isinstance(value, str):
                assert decoded[key] == value
            else:
                scale = db.get_message_by_name(name).get_signal_by_name(key).scale
                assert decoded[key] == pytest.approx(value, abs=scale / 2 + 1e-12)


@settings(max_examples=200, deadline=None)
@given(
    torque=st.floats(-5.0, 5.0),
    speed=st.floats(-20.0, 20.0),
    counter=st.integers(0, 15),
    mode=st.sampled_from(["disabled", "torque", "velocity"]),
)
def test_motor_command_round_trip_within_half_a_step(torque, speed, counter, mode):
    signals = {"DriveMode": mode, "Counter": counter, "TorqueCommand": torque, "VelocityCommand": speed}
    decoded = protocol.decode("MotorCommand", protocol.encode("MotorCommand", signals))
    assert decoded["DriveMode"] == mode
    assert decoded["Counter"] == counter
    assert abs(decoded["TorqueCommand"] - torque) <= 0.0005 + 1e-12
    assert abs(decoded["VelocityCommand"] - speed) <= 0.0005 + 1e-12


@pytest.mark.parametrize(
    "name, signals",
    [
        ("MotorCommand", {"DriveMode": "torque", "Counter": 0, "TorqueCommand": 5.001, "VelocityCommand": 0}),
        ("MotorCommand", {"DriveMode": "torque", "Counter": 0, "TorqueCommand": 0, "VelocityCommand": -20.01}),
        ("MotorCommand", {"DriveMode": "torque", "Counter": 16, "TorqueCommand": 0, "VelocityCommand": 0}),
        ("MotorCommand", {"DriveMode": "brake", "Counter": 0, "TorqueCommand": 0, "VelocityCommand": 0}),
        ("MotorCommand", {"DriveMode": "torque", "Counter": 0, "TorqueCommand": 0}),
        ("MotorCommand", {"DriveMode": "torque", "Counter": 0, "TorqueCommand": float("nan"), "VelocityCommand": 0}),
        ("StrutCommand", {"StrutMode": "lock", "Counter": 0, "LockPosition": -0.001}),
        ("StrutCommand", {"StrutMode": "lock", "Counter": 0, "LockPosition": 0.6001}),
        ("MotorStatus", dict(_status_signals(), CrankAngle=2 * math.pi)),
        ("PcHeartbeat", {"PcState": "dancing", "Counter": 0}),
        ("NoSuchMessage", {}),
    ],
)
def test_out_of_range_or_incomplete_values_are_rejected(name, signals):
    with pytest.raises(ProtocolError):
        protocol.encode(name, signals)


def test_malformed_data_is_rejected():
    with pytest.raises(ProtocolError):
        protocol.decode("MotorStatus", bytes(4))  # short frame
    with pytest.raises(ProtocolError):
        protocol.decode("MotorStatus", bytes(9))
    bad_state = struct.pack("<Hhh", 0, 0, 0) + bytes([0x07, 0])  # DriveState raw 7: no label
    with pytest.raises(ProtocolError):
        protocol.decode("MotorStatus", bad_state)
    with pytest.raises(ProtocolError):
        protocol.decode("StrutCommand", bytes([0x0E]) + bytes(7))  # StrutMode raw 14


def test_unknown_fault_codes_decode_as_ints():
    data = struct.pack("<Hhh", 0, 0, 0) + bytes([0x03, 200])
    assert protocol.decode("MotorStatus", data)["FaultCode"] == 200
    assert protocol.fault_name(200) == "device_200"
    assert protocol.fault_name(1) == "command_timeout"
    assert protocol.FaultCode.COMMAND_TIMEOUT == 1


def test_saturate_clips_into_the_dbc_range():
    assert protocol.signal_range("StrutStatus", "Position") == (0.0, 0.65)
    assert protocol.saturate("StrutStatus", "Position", 0.7) == 0.65
    assert protocol.saturate("StrutStatus", "Position", -1.0) == 0.0
    assert protocol.saturate("MotorStatus", "CrankSpeed", float("-inf")) == -30.0
    assert protocol.saturate("MotorStatus", "CrankSpeed", float("nan")) == 0.0
    assert protocol.saturate("MotorStatus", "CrankSpeed", 1.5) == 1.5
    with pytest.raises(ProtocolError):
        protocol.signal_range("MotorStatus", "Nope")


def test_rolling_counter_wraps():
    counter = protocol.RollingCounter()
    assert [counter.next() for _ in range(18)] == list(range(16)) + [0, 1]
    assert protocol.RollingCounter(start=17).value == 1
    assert protocol.RollingCounter.missed(15, 0) == 0
    assert protocol.RollingCounter.missed(14, 1) == 2
    assert protocol.RollingCounter.missed(3, 3) == 15


def test_counter_monitor_counts_gaps_and_repeats():
    monitor = protocol.CounterMonitor()
    received = [14, 15, 0, 1, 1, 4, 5]
    new = [monitor.check(c) for c in received]
    assert new == [True, True, True, True, False, True, True]
    assert monitor.repeat_count == 1
    assert monitor.gap_count == 2  # the repeat of 1 and the jump 1 -> 4
    assert monitor.missed_count == 2  # 2 and 3


def test_make_frame_is_an_11_bit_frame_at_the_node_id():
    msg = protocol.make_frame("StrutCommand", 6, {"StrutMode": "lock", "Counter": 1, "LockPosition": 0.1}, 1.5)
    assert msg.arbitration_id == 0x206
    assert msg.is_extended_id is False
    assert msg.dlc == 8
    assert msg.timestamp == 1.5


def test_open_bus_virtual_keeps_timestamps_and_translates_errors():
    channel = f"test-open-bus-{uuid.uuid4()}"
    a = open_bus("virtual", channel, None)
    b = open_bus("virtual", channel, None)
    try:
        a.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False, timestamp=42.0))
        msg = b.recv(1.0)
        assert msg is not None and msg.timestamp == 42.0 and msg.arbitration_id == 0x123
    finally:
        a.shutdown()
        b.shutdown()
    with pytest.raises(CanBusError):
        open_bus("no-such-interface", "x", None)
    with pytest.raises(CanBusError):
        open_bus("socketcan", "can-does-not-exist-0", None)


def test_bus_load_at_1_khz_stays_under_60_percent_with_worst_case_stuffing():
    # 11-bit data frame, 8 bytes: 98 bits exposed to stuffing (SOF..CRC), 13 fixed bits after;
    # worst case one stuff bit per 4 after the first: floor((98 - 1) / 4) = 24.
    bits_per_frame = 98 + (98 - 1) // 4 + 13
    assert bits_per_frame == 135
    frames_per_s = sum(1.0 / protocol.cycle_time_s(name) for name in protocol.message_names())
    assert frames_per_s == pytest.approx(1000 + 1000 + 500 + 1000 + 10)
    load = frames_per_s * bits_per_frame / 1_000_000
    assert load == pytest.approx(0.474, abs=1e-3)
    assert load < 0.60
