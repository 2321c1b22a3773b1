"""The loop's frame path cut for issue 12, goal 1: CanNetwork.send keeps the bytes of a command
it sent before (a repeated command goes out exactly as a fresh encode makes it, and a value
encode refuses is refused however often an equal-hashing value was sent), and the drivers'
statuses are the objects their dataclasses make."""

import dataclasses
import uuid

import pytest

from drivers import protocol
from drivers.can_bus import LocalBus, drain
from drivers.errors import ProtocolError
from drivers.motor import RoadMotorDriver
from drivers.network import ENCODED_CACHE_FRAMES, CanNetwork
from drivers.strut import ControlStrutDriver, StrutDriveMonitor


@pytest.fixture
def wire():
    channel = f"test-encode-cache-{uuid.uuid4()}"
    pc, peer = LocalBus(channel), LocalBus(channel)
    yield CanNetwork(pc, lambda: 0.0), peer
    pc.shutdown()
    peer.shutdown()


def test_repeated_commands_go_out_as_a_fresh_encode_with_each_counter(wire):
    network, peer = wire
    commands = [{"StrutMode": "release", "LockPosition": 0.0}, {"StrutMode": "lock", "LockPosition": 0.31},
                {"StrutMode": "lock", "LockPosition": 0.31}, {"StrutMode": "lock", "LockPosition": 0.25}]
    sent = []
    for i in range(3 * protocol.COUNTER_MODULUS):  # every counter value, each command again
        signals = commands[i % len(commands)]
        frame = network.send(protocol.STRUT_COMMAND, 2, signals)
        sent.append((signals, frame))
    received = [bytes(m.data) for m in drain(peer, "peer")]
    assert received == [frame.data for _, frame in sent]
    for i, (signals, frame) in enumerate(sent):
        counter = i % protocol.COUNTER_MODULUS
        assert frame.data == protocol.encode(protocol.STRUT_COMMAND, {**signals, "Counter": counter},
                                             frame.arbitration_id)
    assert len(network._encoded) <= ENCODED_CACHE_FRAMES


def test_a_value_encode_refuses_is_refused_after_an_equal_hashing_one_was_sent(wire):
    network, _ = wire
    for _ in range(protocol.COUNTER_MODULUS):
        network.send(protocol.STRUT_COMMAND, 2, {"StrutMode": "lock", "LockPosition": 0, "Counter": 1})
    with pytest.raises(ProtocolError, match="not a number"):  # False == 0 and hashes alike
        network.send(protocol.STRUT_COMMAND, 2, {"StrutMode": "lock", "LockPosition": False, "Counter": 1})
    with pytest.raises(ProtocolError):  # an unhashable value: encode's own error, not a TypeError
        network.send(protocol.STRUT_COMMAND, 2, {"StrutMode": "lock", "LockPosition": [0.0]})
    with pytest.raises(ProtocolError):
        network.send(protocol.STRUT_COMMAND, 2, {"StrutMode": "lock", "LockPosition": 9.0})


def test_the_cache_stays_bounded_when_every_value_differs(wire):
    network, peer = wire
    for i in range(ENCODED_CACHE_FRAMES + 50):
        frame = network.send(protocol.STRUT_COMMAND, 2, {"StrutMode": "lock", "LockPosition": i * 1e-5})
        assert frame.data == protocol.encode(
            protocol.STRUT_COMMAND, {"StrutMode": "lock", "LockPosition": i * 1e-5,
                                     "Counter": i % protocol.COUNTER_MODULUS}, frame.arbitration_id)
    assert len(network._encoded) == ENCODED_CACHE_FRAMES
    assert len(list(drain(peer, "peer"))) == ENCODED_CACHE_FRAMES + 50


def test_each_drivers_status_is_the_object_its_dataclass_makes():
    """The statuses built by frozen_status (no generated __init__ per frame) are the objects
    the dataclass's own constructor makes: every field set, nothing more, equal, same hash,
    still frozen."""
    signals = {"CrankAngle": 1.25, "CrankSpeed": -3.5, "MotorCurrent": 0.75, "DriveState": "enabled_torque",
               "Position": 0.33, "Velocity": 0.01, "Force": -12.5, "StrutState": "locked",
               "SuspensionTravel": 0.012, "VerticalForce": -250.5, "HorizontalForce": 3465.0,
               "DriveCurrent": 1.5, "FaultCode": 3, "Counter": 7}
    for cls in (RoadMotorDriver, ControlStrutDriver, StrutDriveMonitor):  # the statuses of the frames of a tick
        status = cls._make_status(None, signals, 0.125)
        names = {f.name for f in dataclasses.fields(status)}
        assert set(vars(status)) == names and status.received_s == 0.125
        rebuilt = dataclasses.replace(status)  # the dataclass's own __init__, every field again
        assert rebuilt == status and hash(rebuilt) == hash(status) and repr(rebuilt) == repr(status)
        with pytest.raises(dataclasses.FrozenInstanceError):
            status.counter = 8


def test_the_receive_path_decodes_and_refuses_as_decode_does(wire):
    """A route's decoder (looked up once) gives what ``protocol.decode`` gives, and a bad frame
    is counted as malformed as before (a wrong CRC, a wrong length); the decoder refuses as
    ``decode`` does."""
    network, peer = wire
    seen = []
    network.register(protocol.STRUT_STATUS, 2, lambda signals, received_s: seen.append(signals))
    good = protocol.make_frame(protocol.STRUT_STATUS, 2, {"Position": 0.25, "Velocity": -0.01, "Force": 12.5,
                                                          "StrutState": "locked", "FaultCode": 0, "Counter": 3})
    bad_crc = bytearray(good.data)
    bad_crc[0] ^= 0x01
    for data in (good.data, bytes(bad_crc), bytes(good.data[:7])):
        peer.send(type(good)(arbitration_id=good.arbitration_id, is_extended_id=False, data=data))
    network.poll()
    assert seen == [protocol.decode(protocol.STRUT_STATUS, good.data, good.arbitration_id)]
    assert seen[0]["StrutState"] == "locked" and seen[0]["Position"] == pytest.approx(0.25) and "Crc" not in seen[0]
    assert network.malformed_count == 2 and network.crc_error_count == 1
    assert protocol.decoder(protocol.STRUT_STATUS) is protocol.decoder(protocol.STRUT_STATUS)
    with pytest.raises(ProtocolError, match="needs 8 data bytes"):
        protocol.decoder(protocol.STRUT_STATUS)(good.data[:7])
    with pytest.raises(ProtocolError, match="unknown message"):
        protocol.decoder("NoSuchMessage")
