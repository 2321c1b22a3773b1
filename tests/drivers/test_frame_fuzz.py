"""Property-based tests (hypothesis) of the CAN frame decoder: drivers.protocol and CanNetwork.

Whatever a peer puts on the bus (any id, any length, any bytes, remote and error frames), the
rig PC's CanNetwork counts it as received and then either hands it decoded to the registered
handler or counts it as malformed or unknown, and never raises. Random bytes are malformed but
for the 1 in 256 whose byte 7 happens to be their CRC; frames whose CRC the test fixes up (with
its own bitwise CRC-8/AUTOSAR) exercise the decoder behind the check. Valid signal values
round-trip through protocol.encode / protocol.decode.
"""

from __future__ import annotations

import itertools
import math
import os

import can
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from drivers import protocol
from drivers.errors import ProtocolError
from drivers.network import CanNetwork
from independent_crc import crc8_autosar, crc_right  # noqa: E402

_CHANNELS = itertools.count()
STATUS_NODES = {protocol.MOTOR_STATUS: 1, protocol.STRUT_STATUS: 2, protocol.STRUT_TRAVEL: 2,
                protocol.STRUT_DRIVE: 2}
RIG_IDS = sorted({protocol.frame_id(n) for n in protocol.message_names()})
#: Enumerated fields as (start bit, bits, number of labels): an independent oracle from
#: docs/can-protocol.md. The status states are 2 bits with 4 labels: every raw value is valid.
ENUM_FIELDS = {
    protocol.MOTOR_STATUS: (44, 2, 4), protocol.STRUT_STATUS: (44, 2, 4),
    protocol.MOTOR_COMMAND: (0, 4, 3), protocol.STRUT_COMMAND: (0, 4, 4), protocol.PC_HEARTBEAT: (0, 4, 5),
    protocol.STRUT_SETPOINT: (0, 4, 4),   # the multiplexer SetpointKind: none, valve, damper, modulation
}
#: Messages without an enumerated field (every raw value of every signal decodes).
PLAIN_MESSAGES = (protocol.STRUT_TRAVEL, protocol.STRUT_DRIVE)


def carried_signals(name: str, data: bytes) -> set[str]:
    """The signals a frame carries (a multiplexed frame: those of its multiplexer value), Crc excluded."""
    message = protocol.database().get_message_by_name(name)
    mux = None
    if name in ENUM_FIELDS and message.is_multiplexed():
        start, bits, _ = ENUM_FIELDS[name]
        mux = (int.from_bytes(data, "little") >> start) & ((1 << bits) - 1)
    return {s.name for s in message.signals
            if s.name != "Crc" and (s.multiplexer_ids is None or mux in s.multiplexer_ids)}






def enum_valid(name: str, data: bytes) -> bool:
    if name in PLAIN_MESSAGES:
        return True
    start, bits, labels = ENUM_FIELDS[name]
    return (int.from_bytes(data, "little") >> start) & ((1 << bits) - 1) < labels

FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


class _Rig:
    """A CanNetwork on a fresh virtual bus channel, with a peer bus to inject frames from."""

    def __init__(self):
        channel = f"frame-fuzz-{os.getpid()}-{next(_CHANNELS)}"
        self.peer = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self.bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self.network = CanNetwork(self.bus, clock=lambda: 0.0)
        self.received: list[tuple[str, dict]] = []
        for name, node in STATUS_NODES.items():
            self.network.register(name, node, lambda signals, t, name=name: self.received.append((name, signals)))

    def close(self):
        self.peer.shutdown()
        self.bus.shutdown()


@pytest.fixture(scope="module")
def rig():
    r = _Rig()
    yield r
    r.close()


def _expected(arbitration_id: int, data: bytes, extended: bool, remote: bool, error: bool) -> str:
    """What the network must do with a frame: "handled", "malformed" or "unknown"."""
    if extended or remote or error:
        return "unknown"
    for name in STATUS_NODES:
        if arbitration_id == protocol.frame_id(name):
            if not crc_right(arbitration_id, data):
                return "malformed"
            return "handled" if enum_valid(name, data) else "malformed"
    return "unknown"


frames = st.tuples(
    st.one_of(st.sampled_from(RIG_IDS), st.sampled_from(RIG_IDS), st.integers(0, 0x7FF), st.integers(0, 0x1FFFFFFF)),
    st.one_of(st.binary(min_size=8, max_size=8), st.binary(max_size=8), st.binary(max_size=64)),
    st.sampled_from([False, False, False, True]),  # extended id
    st.sampled_from(["data", "data", "data", "remote", "error"]),
    st.booleans(),  # fix up the CRC of an 8-byte frame (else random: almost always wrong)
)


def _message(arbitration_id: int, data: bytes, extended: bool, kind: str, fix_crc: bool) -> tuple[can.Message, tuple]:
    extended = extended or arbitration_id > 0x7FF
    if fix_crc and len(data) == 8:
        data = data[:7] + bytes([crc8_autosar(bytes([arbitration_id & 0xFF]) + data[:7])])
    if kind == "error":
        return can.Message(is_error_frame=True, arbitration_id=arbitration_id, is_extended_id=extended), \
            (arbitration_id, b"", extended, False, True)
    if kind == "remote":
        return can.Message(arbitration_id=arbitration_id, is_extended_id=extended, is_remote_frame=True,
                           dlc=min(len(data), 8)), (arbitration_id, b"", extended, True, False)
    return can.Message(arbitration_id=arbitration_id, is_extended_id=extended, data=data, is_fd=len(data) > 8), \
        (arbitration_id, data, extended, False, False)


@FUZZ
@given(batch=st.lists(frames, min_size=1, max_size=12))
def test_any_frame_is_handled_or_counted_and_poll_never_raises(rig, batch):
    net = rig.network
    before = (net.rx_count, net.malformed_count, net.unknown_count, len(rig.received))
    expected = {"handled": 0, "malformed": 0, "unknown": 0}
    for spec in batch:
        msg, oracle = _message(*spec)
        rig.peer.send(msg)
        outcome = _expected(*oracle)
        expected[outcome] += 1
        event(outcome)
    assert net.poll() == len(batch)
    assert net.rx_count - before[0] == len(batch)
    assert net.malformed_count - before[1] == expected["malformed"]
    assert net.unknown_count - before[2] == expected["unknown"]
    handled = rig.received[before[3]:]
    assert len(handled) == expected["handled"]
    for name, signals in handled:  # what reaches a handler is a complete, typed decode
        assert set(signals) == carried_signals(name, bytes(8))
        assert isinstance(signals["Counter"], int) and 0 <= signals["Counter"] <= 15
        if name not in PLAIN_MESSAGES:  # the travel and drive frames carry no fault code
            assert isinstance(signals["FaultCode"], int) and 0 <= signals["FaultCode"] <= 63
        assert "Crc" not in signals
    assert net.poll() == 0  # everything was drained


@FUZZ
@given(name=st.sampled_from(sorted(STATUS_NODES)), data=st.binary(min_size=8, max_size=8))
def test_random_status_bytes_are_malformed_unless_the_crc_happens_to_match(rig, name, data):
    net = rig.network
    fid = protocol.frame_id(name)
    before = (net.malformed_count, net.crc_error_count, len(rig.received))
    rig.peer.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
    net.poll()
    if crc_right(fid, data):  # 1 in 256: the statuses' fields accept every raw value
        event("crc matched by chance")
        assert len(rig.received) == before[2] + 1
    else:
        assert (net.malformed_count, net.crc_error_count) == (before[0] + 1, before[1] + 1)
        assert len(rig.received) == before[2]


def test_random_frames_are_almost_always_rejected():
    """Seeded, not hypothesis: the acceptance rate of random 8-byte frames is the CRC's 1/256."""
    import random

    rnd = random.Random(20240517)
    n = 20_000
    accepted = sum(protocol.crc_ok(0x181, rnd.randbytes(8)) for _ in range(n))
    assert accepted / n == pytest.approx(1 / 256, abs=0.0015)


@FUZZ
@given(name=st.sampled_from(sorted(protocol.message_names())), data=st.binary(min_size=0, max_size=64))
def test_decode_of_any_bytes_returns_or_raises_protocol_error_only(name, data):
    try:
        values = protocol.decode(name, data)
    except ProtocolError:
        assert not crc_right(protocol.frame_id(name), data) or _has_value_outside_table(name, data)
        return
    assert crc_right(protocol.frame_id(name), data) and enum_valid(name, data)
    assert all(isinstance(v, (int, float, str)) for v in values.values())


@FUZZ
@given(name=st.sampled_from(sorted(protocol.message_names())), payload=st.binary(min_size=7, max_size=7))
def test_decode_of_any_payload_with_its_crc_checks_only_the_value_tables(name, payload):
    fid = protocol.frame_id(name)
    data = payload + bytes([crc8_autosar(bytes([fid & 0xFF]) + payload)])
    if enum_valid(name, data):
        values = protocol.decode(name, data)
        assert set(values) == carried_signals(name, data)
    else:
        with pytest.raises(ProtocolError, match="raw value|multiplexer id"):
            protocol.decode(name, data)


def _has_value_outside_table(name: str, data: bytes) -> bool:
    if len(data) != 8:
        return False
    if not enum_valid(name, data):
        return True
    message = protocol.database().get_message_by_name(name)
    raw = message.decode(data, decode_choices=False, scaling=False)
    return any(s.choices and s.name != protocol.FAULT_SIGNAL and raw[s.name] not in s.choices for s in message.signals)


def _raw_range(signal) -> tuple[int, int]:
    """Raw integers of a signal whose physical value lies in the DBC's [minimum, maximum]."""
    bits_lo = -(1 << (signal.length - 1)) if signal.is_signed else 0
    bits_hi = (1 << (signal.length - 1)) - 1 if signal.is_signed else (1 << signal.length) - 1
    lo = math.ceil((signal.minimum - signal.offset) / signal.scale - 1e-9) if signal.minimum is not None else bits_lo
    hi = math.floor((signal.maximum - signal.offset) / signal.scale + 1e-9) if signal.maximum is not None else bits_hi
    return max(lo, bits_lo), min(hi, bits_hi)


@st.composite
def valid_signals(draw):
    name = draw(st.sampled_from(sorted(protocol.message_names())))
    message = protocol.database().get_message_by_name(name)
    values, expected = {}, {}
    mux = None
    if message.is_multiplexed():
        mux = draw(st.sampled_from(sorted(int(k) for k in message.get_signal_by_name("SetpointKind").choices)))
    for s in message.signals:
        if s.name == "Crc":  # computed by encode
            continue
        if s.multiplexer_ids is not None and mux not in s.multiplexer_ids:
            continue  # not carried under this multiplexer value
        if s.is_multiplexer:
            label = str(s.choices[mux])
            values[s.name] = draw(st.sampled_from([label, mux]))
            expected[s.name] = label
            continue
        if s.choices and s.name != protocol.FAULT_SIGNAL:
            raw = draw(st.sampled_from(sorted(int(k) for k in s.choices)))
            label = str(s.choices[raw])
            values[s.name] = draw(st.sampled_from([label, raw]))  # a label or its raw value
            expected[s.name] = label
        else:
            lo, hi = _raw_range(s)
            raw = draw(st.integers(lo, hi))
            physical = raw * s.scale + s.offset
            if s.scale == 1 and s.offset == 0:
                physical = int(physical)
            else:  # any value inside the quantisation step of this raw value
                nudge = draw(st.floats(-0.49, 0.49)) * s.scale
                physical = min(max(physical + nudge, s.minimum), s.maximum)
            values[s.name] = physical
            expected[s.name] = raw * s.scale + s.offset
    return name, values, expected


@FUZZ
@given(case=valid_signals())
def test_valid_signals_round_trip_through_encode_and_decode(case):
    name, values, expected = case
    data = protocol.encode(name, values)
    assert len(data) == 8
    assert crc_right(protocol.frame_id(name), data)
    decoded = protocol.decode(name, data)
    assert set(decoded) == set(expected)
    message = protocol.database().get_message_by_name(name)
    for s in message.signals:
        if s.name not in expected:
            continue
        got, want = decoded[s.name], expected[s.name]
        if isinstance(want, str):
            assert got == want
        else:
            assert got == pytest.approx(want, rel=0, abs=s.scale * 1e-6), s.name
    assert protocol.encode(name, decoded) == data  # and the decoded values encode to the same bytes


@FUZZ
@given(case=valid_signals(), node=st.integers(1, 127))
def test_a_valid_status_frame_from_its_node_reaches_the_handler_unchanged(case, node):
    name, values, expected = case
    if name not in STATUS_NODES:
        return
    r = _Rig.__new__(_Rig)
    channel = f"frame-fuzz-{os.getpid()}-{next(_CHANNELS)}"
    r.peer = can.Bus(interface="virtual", channel=channel)
    r.bus = can.Bus(interface="virtual", channel=channel)
    try:
        got = []
        net = CanNetwork(r.bus, clock=lambda: 1.5)
        net.register(name, node, lambda signals, t: got.append((signals, t)))
        r.peer.send(protocol.make_frame(name, node, values))
        r.peer.send(protocol.make_frame(name, 0 if node != 0 else 3, values))  # another node: unknown
        assert net.poll() == 2
        assert net.malformed_count == 0 and net.unknown_count == 1
        assert len(got) == 1 and got[0][1] == 1.5
        assert got[0][0] == protocol.decode(name, protocol.encode(name, values))
    finally:
        r.close()
