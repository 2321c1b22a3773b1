"""The rig's CAN protocol: the DBC, frame ids by node id, encoding, decoding, counters, the bus.

Known answers are written out byte by byte from the layout documented in docs/can-protocol.md
(little-endian, bit 0 = least significant bit of byte 0), not produced by the project's encoder;
the CRC in byte 7 is computed by the bitwise CRC-8/AUTOSAR written out in this file (and checked
against the published check value and against crccheck's implementation).
"""

from __future__ import annotations

import math
import struct
import uuid
from pathlib import Path

import can
import cantools
import pytest
import itertools

from hypothesis import given, settings
from hypothesis import strategies as st

from drivers import protocol
from drivers.can_bus import open_bus
from drivers.errors import CanBusError, ProtocolError
from independent_crc import crc8_autosar as crc8_autosar_bitwise, with_crc  # noqa: E402

DBC_PATH = Path(__file__).resolve().parents[2] / "drivers" / "rig.dbc"






def test_crc8_known_answers():
    # the published check value of CRC-8/AUTOSAR (reveng catalogue): "123456789" -> 0xDF
    assert crc8_autosar_bitwise(b"123456789") == 0xDF
    assert protocol.crc8(b"123456789") == 0xDF == protocol.CRC8_CHECK
    assert protocol.crc8(b"") == 0x00  # init 0xFF, xorout 0xFF
    crc_module = pytest.importorskip("crccheck.crc")
    assert crc_module.Crc8Autosar.calc(b"123456789") == 0xDF
    for data in (b"\x00" * 8, b"\xff" * 8, bytes(range(8)), b"\x01\x51\xd2\x04\x3c\xf6\x00\x00"):
        assert protocol.crc8(data) == crc8_autosar_bitwise(data) == crc_module.Crc8Autosar.calc(data)


@settings(max_examples=300, deadline=None)
@given(fid=st.integers(0, 0x7FF), data=st.binary(min_size=8, max_size=8))
def test_frame_crc_is_crc8_of_the_id_low_byte_and_bytes_0_to_6(fid, data):
    expected = crc8_autosar_bitwise(bytes([fid & 0xFF]) + data[:7])
    assert protocol.frame_crc(fid, data) == expected
    assert protocol.crc_ok(fid, data) == (data[7] == expected)


def test_dbc_defines_the_frames_nodes_and_senders():
    db = protocol.database()
    assert {n.name for n in db.nodes} == {"RIG_PC", "ROAD_MOTOR", "CONTROL_STRUT"}
    expected = {
        "MotorStatus": (0x181, "ROAD_MOTOR", 0.002, 1),
        "StrutStatus": (0x182, "CONTROL_STRUT", 0.001, 2),
        "MotorCommand": (0x201, "RIG_PC", 0.001, 1),
        "StrutCommand": (0x202, "RIG_PC", 0.001, 2),
        "StrutTravel": (0x282, "CONTROL_STRUT", 0.001, 2),
        "StrutDrive": (0x2A2, "CONTROL_STRUT", 0.005, 2),
        "StrutSetpoint": (0x302, "RIG_PC", 0.001, 2),
        "PcHeartbeat": (0x700, "RIG_PC", 0.1, 0),
    }
    assert set(protocol.message_names()) == set(expected)
    for name, (fid, sender, period_s, node) in expected.items():
        message = db.get_message_by_name(name)
        assert message.frame_id == fid
        assert not message.is_extended_frame
        assert message.length == 8
        assert message.senders == [sender]
        crc = message.get_signal_by_name("Crc")  # the end-to-end check, byte 7 of every frame
        assert (crc.start, crc.length, crc.byte_order, crc.is_signed) == (56, 8, "little_endian", False)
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
    # bytes 3-4: -2500 = 0xF63C LE; bytes 5-6 reserved zero; byte 7 CRC over 01 51 D2 04 3C F6 00 00.
    assert data == bytes([0x51, 0xD2, 0x04, 0x3C, 0xF6, 0x00, 0x00, 0x98])
    assert data == with_crc(0x201, bytes([0x51, 0xD2, 0x04, 0x3C, 0xF6, 0x00, 0x00]))
    # at node 5 (id 0x205) the same signals carry another CRC: the check binds the frame to its id
    at_node_5 = protocol.encode("MotorCommand", {"DriveMode": "torque", "Counter": 5, "TorqueCommand": 1.234,
                                                 "VelocityCommand": -2.5}, protocol.frame_id("MotorCommand", 5))
    assert at_node_5 == with_crc(0x205, data[:7]) and at_node_5[7] != data[7]
    with pytest.raises(ProtocolError, match="CRC"):
        protocol.decode("MotorCommand", data, 0x205)
    assert protocol.decode("MotorCommand", at_node_5, 0x205)["TorqueCommand"] == pytest.approx(1.234)


def test_strut_command_and_heartbeat_bytes_match_the_documented_layout():
    data = protocol.encode("StrutCommand", {"StrutMode": "lock", "Counter": 15, "LockPosition": 0.34})
    assert data == with_crc(0x202, bytes([0xF1]) + struct.pack("<H", 34000) + bytes(4))
    data = protocol.encode("PcHeartbeat", {"PcState": "fault", "Counter": 2})
    assert data == with_crc(0x700, bytes([0x24]) + bytes(6))


def motor_status_bytes(angle_raw, speed_raw, current_raw, state, fault, counter, frame_id=0x181):
    """MotorStatus packed by hand: u16 angle, s16 speed, then bits 32-43 s12 current, 44-45 state,
    46-51 fault code, 52-55 counter; byte 7 the CRC."""
    tail = (current_raw & 0xFFF) | (state << 12) | (fault << 14) | (counter << 20)
    return with_crc(frame_id, struct.pack("<Hh", angle_raw, speed_raw) + tail.to_bytes(3, "little"))


def strut_status_bytes(pos_raw, vel_raw, force_raw, state, fault, counter, frame_id=0x182):
    """StrutStatus packed by hand: u16 position, bits 16-30 s15 velocity (2e-4 m/s), 31-43 s13
    force (1 N), 44-45 state, 46-51 fault code, 52-55 counter; byte 7 the CRC."""
    word = (pos_raw | (vel_raw & 0x7FFF) << 16 | (force_raw & 0x1FFF) << 31 | state << 44
            | fault << 46 | counter << 52)
    return with_crc(frame_id, word.to_bytes(7, "little"))


def test_status_frames_decode_from_hand_built_bytes():
    angle_raw = 16384  # a quarter turn
    data = motor_status_bytes(angle_raw, -1500, -247, state=3, fault=1, counter=7)
    values = protocol.decode("MotorStatus", data)
    assert set(values) == {"CrankAngle", "CrankSpeed", "MotorCurrent", "DriveState", "Counter", "FaultCode"}
    assert values["CrankAngle"] == pytest.approx(math.pi / 2, abs=1e-12)
    assert values["CrankSpeed"] == pytest.approx(-1.5)
    assert values["MotorCurrent"] == pytest.approx(-12.35)  # 0.05 A steps
    assert values["DriveState"] == "fault" and type(values["DriveState"]) is str
    assert values["Counter"] == 7
    assert values["FaultCode"] == 1 and type(values["FaultCode"]) is int

    data = strut_status_bytes(34012, -25, -457, state=2, fault=0, counter=9)
    values = protocol.decode("StrutStatus", data)
    assert values["Position"] == pytest.approx(0.34012)
    assert values["Velocity"] == pytest.approx(-0.005)  # 2e-4 m/s steps
    assert values["Force"] == -457.0 and type(values["Force"]) is float  # 1 N steps
    assert values["StrutState"] == "locked"
    assert values["Counter"] == 9
    assert values["FaultCode"] == 0
    # the extremes of the ranges survive the narrower fields
    values = protocol.decode("StrutStatus", strut_status_bytes(65000, -15000, 3000, 1, 63, 15))
    assert values["Position"] == pytest.approx(0.65) and values["Velocity"] == pytest.approx(-3.0)
    assert values["Force"] == pytest.approx(3000.0) and values["FaultCode"] == 63
    values = protocol.decode("MotorStatus", motor_status_bytes(65535, 30000, 2000, 2, 0, 0))
    assert values["CrankSpeed"] == pytest.approx(30.0) and values["MotorCurrent"] == pytest.approx(100.0)
    assert values["DriveState"] == "enabled_velocity"


def _every_message_encoded():
    cases = {
        "MotorStatus": _status_signals(),
        "StrutStatus": {"Position": 0.33, "Velocity": -0.012, "Force": 250.5,
                        "StrutState": "moving", "Counter": 0, "FaultCode": 4},
        "MotorCommand": {"DriveMode": "velocity", "Counter": 3, "TorqueCommand": -4.999,
                         "VelocityCommand": 19.5},
        "StrutCommand": {"StrutMode": "lock", "Counter": 8, "LockPosition": 0.34},
        "PcHeartbeat": {"PcState": "running", "Counter": 14},
    }
    return {name: protocol.encode(name, signals) for name, signals in cases.items()}


def test_a_frame_with_any_single_flipped_bit_is_rejected():
    for name, data in _every_message_encoded().items():
        fid = protocol.frame_id(name)
        protocol.decode(name, data)  # intact: fine
        for bit in range(64):
            bad = bytearray(data)
            bad[bit // 8] ^= 1 << (bit % 8)
            assert not protocol.crc_ok(fid, bad), (name, bit)
            with pytest.raises(ProtocolError, match="CRC"):
                protocol.decode(name, bytes(bad))


def test_every_error_of_up_to_three_bits_is_detected():
    """Hamming distance 4 over the 64 protected bits plus the CRC (the reason for 0x2F)."""
    data = _every_message_encoded()["MotorCommand"]
    word = int.from_bytes(data, "little")
    for k in (1, 2, 3):
        for bits in itertools.combinations(range(64), k):
            flipped = word
            for b in bits:
                flipped ^= 1 << b
            assert not protocol.crc_ok(0x201, flipped.to_bytes(8, "little")), bits


def _status_signals():
    return {
        "CrankAngle": 6.0,
        "CrankSpeed": 3.25,
        "MotorCurrent": -2.5,
        "DriveState": "enabled_velocity",
        "Counter": 11,
        "FaultCode": 0,
    }


def test_round_trip_of_every_message():  # the CRC is computed, never returned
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
        ("StrutCommand", {"StrutMode": "lock", "Counter": 0, "LockPosition": 0.6501}),
        ("MotorStatus", dict(_status_signals(), CrankAngle=2 * math.pi)),
        ("MotorStatus", dict(_status_signals(), FaultCode=64)),  # 6 bits
        ("MotorStatus", dict(_status_signals(), MotorCurrent=100.05)),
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
    with pytest.raises(ProtocolError, match="CRC"):
        protocol.decode("MotorStatus", bytes(8))  # all zero: the CRC of zeros is not zero
    bad_mode = with_crc(0x201, bytes([0x07]) + bytes(6))  # DriveMode raw 7: no label, CRC right
    with pytest.raises(ProtocolError, match="raw value 7"):
        protocol.decode("MotorCommand", bad_mode)
    with pytest.raises(ProtocolError, match="raw value 14"):
        protocol.decode("StrutCommand", with_crc(0x202, bytes([0x0E]) + bytes(6)))  # StrutMode raw 14


def test_unknown_fault_codes_decode_as_ints():
    data = motor_status_bytes(0, 0, 0, state=3, fault=60, counter=0)
    assert protocol.decode("MotorStatus", data)["FaultCode"] == 60
    assert protocol.fault_name(60) == "device_60"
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
    assert bytes(msg.data) == with_crc(0x206, bytes([0x11]) + struct.pack("<H", 10000) + bytes(4))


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
    # the 1:10 rig: motor and strut; the vehicle models: the strut with travel and setpoints, no motor
    rig = ("MotorStatus", "StrutStatus", "StrutDrive", "MotorCommand", "StrutCommand", "PcHeartbeat")
    vehicle = ("StrutStatus", "StrutTravel", "StrutCommand", "StrutSetpoint", "PcHeartbeat")
    assert set(rig) | set(vehicle) == set(protocol.message_names())
    for names, expected_fps, expected_load in ((rig, 3710, 0.501), (vehicle, 4010, 0.541)):
        frames_per_s = sum(1.0 / protocol.cycle_time_s(name) for name in names)
        assert frames_per_s == pytest.approx(expected_fps)
        load = frames_per_s * bits_per_frame / 1_000_000
        assert load == pytest.approx(expected_load, abs=1e-3)
        assert load < 0.60


@pytest.mark.parametrize("kind, signals", [
    ("valve", {"ValveCurrentVertical": 0.0125, "ValveCurrentHorizontal": -7.5}),
    ("damper", {"DamperCurrentVertical": 1.25, "DamperCurrentHorizontal": 0.0}),
    ("modulation", {"Damping": 1670.0, "Stiffness": 17000.0}),
])
def test_multiplexed_setpoint_round_trips_against_cantools(kind, signals):
    """StrutSetpoint is multiplexed by SetpointKind: each kind carries only its own two signals,
    bit-exact with cantools' own encoder (the independent peer) apart from the CRC byte."""
    data = protocol.encode("StrutSetpoint", {"SetpointKind": kind, "Counter": 5, **signals})
    decoded = protocol.decode("StrutSetpoint", data)
    assert decoded.pop("SetpointKind") == kind and decoded.pop("Counter") == 5
    assert decoded.keys() == signals.keys()
    for name, value in signals.items():
        assert decoded[name] == pytest.approx(value, abs=1e-4)
    message = protocol.database().get_message_by_name("StrutSetpoint")
    raw = {"none": 0, "valve": 1, "damper": 2, "modulation": 3}[kind]
    peer = message.encode({"SetpointKind": raw, "Counter": 5, "Crc": 0, **signals}, strict=True)
    assert peer[:7] == data[:7]
    assert protocol.crc_ok(0x302, data)


def test_setpoint_values_outside_the_dbc_range_are_refused():
    with pytest.raises(ProtocolError, match="Damping"):
        protocol.encode("StrutSetpoint", {"SetpointKind": "modulation", "Counter": 0,
                                          "Damping": -1.0, "Stiffness": 1000.0})


def test_encode_takes_numpy_scalars_and_refuses_what_is_not_a_number():
    import numpy as np

    plain = protocol.encode("MotorCommand", {"DriveMode": "torque", "TorqueCommand": 0.5,
                                             "VelocityCommand": 0, "Counter": 1})
    numpy = protocol.encode("MotorCommand", {"DriveMode": "torque", "TorqueCommand": np.float32(0.5),
                                             "VelocityCommand": np.int64(0), "Counter": np.int64(1)})
    assert numpy == plain
    for bad in (None, [0.5], True, "0.5"):
        with pytest.raises(ProtocolError):
            protocol.encode("MotorCommand", {"DriveMode": "torque", "TorqueCommand": bad,
                                             "VelocityCommand": 0.0, "Counter": 1})
