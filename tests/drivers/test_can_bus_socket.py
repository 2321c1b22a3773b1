"""The socket bus (drivers.can_bus.SocketBus): frames cross a SOCK_SEQPACKET socket pair
intact (ids, data, dlc, timestamps, flags) and reach LocalBus peers as they were sent, a
packet's payload goes to its handler, a closed peer is an error."""

import socket
import uuid

import can
import pytest

from drivers.can_bus import (_MESSAGE_SLOTS, FRAMES_PACKET, LOCAL_INTERFACE, SocketBus, _message_by_constructor,
                             drain, open_bus, pack_packet, unpack_packet)


@pytest.fixture
def sockets():
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    yield a, b
    a.close()
    b.close()


FRAMES = [
    can.Message(timestamp=0.001, arbitration_id=0x181, is_extended_id=False, data=bytes(range(8))),
    can.Message(timestamp=12.345678901, arbitration_id=0x1ABCDEF0, is_extended_id=True, data=b"\x01\x02\x03"),
    can.Message(timestamp=0.0, arbitration_id=0x701, is_extended_id=False, data=b""),
    can.Message(timestamp=3.5, arbitration_id=0x205, is_extended_id=False, is_remote_frame=True, dlc=6),
    can.Message(timestamp=-1.25, arbitration_id=0x7FF, is_extended_id=False, data=b"\xff" * 8),
]


def _same(a: can.Message, b: can.Message) -> bool:
    return (a.timestamp == b.timestamp and a.arbitration_id == b.arbitration_id
            and a.is_extended_id == b.is_extended_id and a.is_remote_frame == b.is_remote_frame
            and a.is_error_frame == b.is_error_frame and a.dlc == b.dlc and bytes(a.data) == bytes(b.data))


def test_a_packet_unpacks_to_its_frames_and_payload():
    kind, frames, payload = unpack_packet(pack_packet(b"T", FRAMES, b"samples"))
    assert kind == b"T" and bytes(payload) == b"samples"
    assert len(frames) == len(FRAMES) and all(_same(x, y) for x, y in zip(frames, FRAMES))


def test_frames_round_trip_the_socket_bus_to_a_local_bus_peer_and_back(sockets):
    """The simulated rig's process relays between its socket and its ECUs' LocalBus channel."""
    parent = SocketBus(sockets[0], "parent", batch=True)
    child = SocketBus(sockets[1], "child")
    channel = f"test-socket-{uuid.uuid4().hex[:8]}"
    relay = open_bus(LOCAL_INTERFACE, channel, None)
    ecu = open_bus(LOCAL_INTERFACE, channel, None)
    try:
        for msg in FRAMES:
            parent.send(msg)
        assert child.poll(0.0) == 0  # batched: nothing crossed before the flush
        parent.flush_tx_buffer()
        assert child.poll(5.0) == 1  # one packet for the tick's frames
        for msg in child.take_received():
            relay.send(msg)
        got = list(drain(ecu, "ecu"))
        assert len(got) == len(FRAMES) and all(_same(x, y) for x, y in zip(got, FRAMES))
        for msg in got:
            ecu.send(msg)
        child.send_packet(FRAMES_PACKET, list(drain(relay, "relay")))
        back = [parent.recv(5.0) for _ in FRAMES]
        assert all(_same(x, y) for x, y in zip(back, FRAMES))
        assert parent.recv(0.0) is None
    finally:
        for bus in (parent, child, relay, ecu):
            bus.shutdown()


def test_an_unbatched_send_crosses_at_once_and_payloads_reach_the_handler(sockets):
    seen = []
    sender = SocketBus(sockets[0], "a")
    receiver = SocketBus(sockets[1], "b", on_packet=lambda kind, payload: seen.append((kind, bytes(payload))))
    try:
        sender.send(FRAMES[0])
        sender.send_packet(b"Q")
        sender.send_packet(b"T", FRAMES[1:2], b"\x00\x01")
        assert receiver.poll(5.0) == 3
        assert seen == [(b"Q", b""), (b"T", b"\x00\x01")]  # a frames-only packet has no call
        got = receiver.take_received()
        assert _same(got[0], FRAMES[0]) and _same(got[1], FRAMES[1])
    finally:
        sender.shutdown()
        receiver.shutdown()


def test_a_closed_peer_and_a_long_frame_are_errors(sockets):
    bus = SocketBus(sockets[0], "a")
    try:
        with pytest.raises(can.CanOperationError, match="at most 8"):
            bus.send(can.Message(arbitration_id=1, is_fd=True, data=bytes(12)))
        sockets[1].close()
        with pytest.raises(can.CanOperationError, match="closed the connection"):
            bus.recv(1.0)
    finally:
        bus.shutdown()


def test_received_frames_are_the_messages_the_constructor_makes():
    """A step's frames are built without can.Message.__init__ (drivers.can_bus._message): every
    attribute python-can's constructor sets is the same, frame by frame."""
    assert frozenset(can.Message.__slots__) == _MESSAGE_SLOTS  # else the constructor is used
    flags_of = {(False, False, False): 0, (True, False, False): 1, (False, True, False): 2,
                (False, False, True): 4}
    _, frames, _ = unpack_packet(pack_packet(b"F", FRAMES + [can.Message(arbitration_id=0, is_error_frame=True,
                                                                         is_extended_id=False, data=b"\x04")]))
    for got in frames:
        flags = flags_of[(got.is_extended_id, got.is_remote_frame, got.is_error_frame)]
        data = bytes(got.data)
        made = _message_by_constructor(got.timestamp, got.arbitration_id, flags, got.dlc, data)
        assert type(got) is can.Message
        for slot in _MESSAGE_SLOTS - {"__weakref__"}:
            assert getattr(got, slot) == getattr(made, slot), slot
            assert type(getattr(got, slot)) is type(getattr(made, slot)), slot
    assert len(frames) == len(FRAMES) + 1 and all(_same(x, y) for x, y in zip(frames, FRAMES))


def test_an_owner_polled_bus_reads_the_socket_only_when_polled_or_waiting(sockets):
    """owner_polls: drain and recv(0.0) take what the owner's poll received, no system call;
    poll(max_packets=1) reads one packet; a receive with a timeout still reads the socket; the
    payload handed over is a view of the receive buffer, whose bytes are the packet's."""
    seen = []
    bus = SocketBus(sockets[0], "owner", owner_polls=True,
                    on_packet=lambda kind, payload: seen.append((kind, bytes(payload))))
    peer = SocketBus(sockets[1], "peer")
    try:
        peer.send_packet(b"T", FRAMES[:2], b"one")
        peer.send_packet(b"T", FRAMES[2:3], b"two")
        assert list(drain(bus, "pc")) == [] and bus.recv(0.0) is None  # not polled yet
        assert bus.poll(5.0, max_packets=1) == 1 and seen == [(b"T", b"one")]
        got = list(drain(bus, "pc"))
        assert len(got) == 2 and all(_same(x, y) for x, y in zip(got, FRAMES[:2]))
        assert list(drain(bus, "pc")) == []  # the second packet waits in the socket
        assert _same(bus.recv(5.0), FRAMES[2]) and seen[-1] == (b"T", b"two")  # a wait polls
        plain = SocketBus(sockets[1], "plain")  # without owner_polls drain reads the socket
        bus.send(FRAMES[0])
        assert [_same(m, FRAMES[0]) for m in drain(plain, "x")] == [True]
        plain.shutdown()
    finally:
        bus.shutdown()
        peer.shutdown()
