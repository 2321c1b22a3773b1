"""Opening the CAN bus: any python-can interface by configuration alone.

>>> bus = open_bus("local", "rig-test-1", None)            # the simulated backend, in-process
>>> bus = open_bus("virtual", "rig-test-2", None)          # python-can's virtual bus
>>> bus = open_bus("socketcan", "can0", 1_000_000)          # the lab, Linux SocketCAN  # doctest: +SKIP
>>> bus = open_bus("pcan", "PCAN_USBBUS1", 1_000_000)       # the lab, PEAK adapter      # doctest: +SKIP
"""

from __future__ import annotations

import select
import socket
import struct
import threading
import time
from collections import deque
from typing import Any, Callable, Iterable

import can

from drivers.errors import CanBusError

#: Bit rate of the rig's bus, bit/s.
RIG_BITRATE = 1_000_000

#: Interface name of :class:`LocalBus` for :func:`open_bus`.
LOCAL_INTERFACE = "local"

#: One frame on a :class:`SocketBus` packet: timestamp (s, float64), arbitration id (uint32),
#: flags (:data:`_EXTENDED`, :data:`_REMOTE`, :data:`_ERROR`), dlc, data length, 8 data bytes.
FRAME_STRUCT = struct.Struct("<dIBBB8s")
#: A :class:`SocketBus` packet's header: its kind (one byte) and the number of frames after it.
PACKET_HEADER = struct.Struct("<cH")
#: The kind of a packet that carries frames only.
FRAMES_PACKET = b"F"
_EXTENDED, _REMOTE, _ERROR = 1, 2, 4
#: Largest packet a :class:`SocketBus` receives, bytes.
MAX_PACKET_BYTES = 1 << 20


class LocalBus(can.BusABC):
    """An in-process CAN bus: every bus opened on the same channel receives the frames the
    others send, as python-can's ``virtual`` bus does, without its copies.

    A sent ``can.Message`` is handed to every other bus of the channel as the same object (the
    virtual bus deep-copies it once per receiving bus and passes it through a locked queue):
    senders and receivers must treat frames as immutable, which the rig's drivers and
    simulated ECUs do (they build a new ``can.Message`` per frame). Frames keep the sender's
    timestamp (the virtual bus's ``preserve_timestamps=True``); a bus does not receive its own
    frames; frames arrive in the order they were sent; the queue is unbounded.

    Parameters
    ----------
    channel : str
        Name of the shared channel (unique per simulated rig).
    can_filters : list of dict, optional
        python-can receive filters.
    **kwargs
        Accepted and ignored (``bitrate``, ``preserve_timestamps``, ...), so the bus opens with
        the options of the virtual bus.
    """

    _channels: dict[str, list["LocalBus"]] = {}
    _channels_lock = threading.Lock()

    def __init__(self, channel: str, can_filters=None, **kwargs: Any):
        self.channel_info = f"local channel {channel!r}"
        self.channel_id = str(channel)
        self._queue: deque = deque()
        self._wakeup = threading.Event()
        self._waiting = False
        super().__init__(channel=channel, can_filters=can_filters)
        with self._channels_lock:
            peers = self._channels.setdefault(self.channel_id, [])
            peers.append(self)
            self._peers = peers  # the channel's list, shared: later buses join it

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Deliver ``msg`` to every other bus of the channel (never blocks).

        Raises
        ------
        can.CanOperationError
            This bus is shut down.
        """
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        for peer in self._peers:
            if peer is not self:
                peer._queue.append(msg)
                if peer._waiting:
                    peer._wakeup.set()

    def _recv_internal(self, timeout: float | None):
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        queue = self._queue
        if queue:
            return queue.popleft(), False
        if timeout is not None and timeout <= 0:
            return None, False
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            self._wakeup.clear()
            self._waiting = True  # set before the check: a sender after it sets the event
            try:
                if queue:
                    return queue.popleft(), False
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None, False
                self._wakeup.wait(remaining)
            finally:
                self._waiting = False
            if self._is_shutdown:
                raise can.CanOperationError(f"{self.channel_info} is shut down")

    def shutdown(self) -> None:
        """Leave the channel (idempotent); frames still queued here are dropped."""
        if self._is_shutdown:
            return
        with self._channels_lock:
            peers = self._channels.get(self.channel_id)
            if peers is not None and self in peers:
                peers.remove(self)
                if not peers:
                    del self._channels[self.channel_id]
        super().shutdown()
        self._wakeup.set()


def pack_packet(kind: bytes, frames: Iterable[can.Message] = (), payload: bytes = b"") -> bytes:
    """One :class:`SocketBus` packet: the header, the frames struct-packed, then ``payload``.

    Parameters
    ----------
    kind : bytes
        One byte naming what the payload is (:data:`FRAMES_PACKET`: none).
    frames : iterable of can.Message
        Classic CAN frames (at most 8 data bytes each).
    payload : bytes
        Whatever the two ends agree on for ``kind`` (passed on by :meth:`SocketBus.poll`).

    Raises
    ------
    can.CanOperationError
        A frame has more than 8 data bytes (CAN FD does not cross this bus).
    """
    parts = []
    pack = FRAME_STRUCT.pack
    for msg in frames:
        data = msg.data
        if type(data) is not bytearray and type(data) is not bytes:
            data = bytes(data or b"")  # None, a list of ints, a memoryview
        if len(data) > 8:
            raise can.CanOperationError(f"a frame of {len(data)} data bytes cannot cross a socket bus "
                                        "(classic CAN: at most 8)")
        flags = ((_EXTENDED if msg.is_extended_id else 0) | (_REMOTE if msg.is_remote_frame else 0)
                 | (_ERROR if msg.is_error_frame else 0))
        parts.append(pack(msg.timestamp, msg.arbitration_id, flags, msg.dlc, len(data), data))
    return PACKET_HEADER.pack(kind, len(parts)) + b"".join(parts) + payload


def unpack_packet(packet: bytes | memoryview) -> tuple[bytes, list[can.Message], memoryview]:
    """The kind, the frames and the payload of a packet made by :func:`pack_packet`.

    ``packet`` may be a memoryview (:class:`SocketBus` unpacks in its receive buffer): the
    payload returned is a view of it then, valid as long as that memory is.

    Raises
    ------
    can.CanOperationError
        The packet is shorter than its header says.
    """
    if len(packet) < PACKET_HEADER.size:
        raise can.CanOperationError(f"a socket-bus packet of {len(packet)} bytes has no header")
    kind, count = PACKET_HEADER.unpack_from(packet)
    end = PACKET_HEADER.size + count * FRAME_STRUCT.size
    if len(packet) < end:
        raise can.CanOperationError(f"a socket-bus packet of {len(packet)} bytes is short of its "
                                    f"{count} frames")
    view = memoryview(packet)
    frames = [
        _message(ts, fid, flags, dlc, data[:length])
        for ts, fid, flags, dlc, length, data in FRAME_STRUCT.iter_unpack(view[PACKET_HEADER.size:end])
    ] if count else []
    return kind, frames, view[end:]


#: The attributes ``can.Message.__init__`` sets (python-can 4.x): :func:`_message` sets them all
#: itself when the class has exactly these slots, else it calls the constructor.
_MESSAGE_SLOTS = frozenset({"__weakref__", "arbitration_id", "bitrate_switch", "channel", "data", "dlc",
                            "error_state_indicator", "is_error_frame", "is_extended_id", "is_fd",
                            "is_remote_frame", "is_rx", "timestamp"})
_new_object = object.__new__


def _message(timestamp_s: float, arbitration_id: int, flags: int, dlc: int, data: bytes) -> can.Message:
    """One received frame as a real ``can.Message``, equal attribute by attribute to
    ``can.Message(timestamp=..., arbitration_id=..., is_extended_id=..., is_remote_frame=...,
    is_error_frame=..., dlc=dlc, data=data)`` (a classic frame: ``channel`` None, ``is_rx``
    True, no FD flags), built without the constructor's keyword handling (about 1.3 against
    3.5 us per frame on the loaded VM): a step's frames are decoded in bulk, one
    ``iter_unpack`` and this per frame."""
    msg = _new_object(can.Message)
    msg.timestamp = timestamp_s
    msg.arbitration_id = arbitration_id
    msg.is_extended_id = bool(flags & _EXTENDED)
    remote = msg.is_remote_frame = bool(flags & _REMOTE)
    msg.is_error_frame = bool(flags & _ERROR)
    msg.channel = None
    msg.is_fd = False
    msg.is_rx = True
    msg.bitrate_switch = False
    msg.error_state_indicator = False
    msg.data = bytearray() if remote else bytearray(data)
    msg.dlc = dlc
    return msg


def _message_by_constructor(timestamp_s: float, arbitration_id: int, flags: int, dlc: int,
                            data: bytes) -> can.Message:
    """:func:`_message` through ``can.Message.__init__`` (a python-can whose message has other
    attributes)."""
    return can.Message(timestamp=timestamp_s, arbitration_id=arbitration_id,
                       is_extended_id=bool(flags & _EXTENDED), is_remote_frame=bool(flags & _REMOTE),
                       is_error_frame=bool(flags & _ERROR), dlc=dlc, data=data, check=False)


if frozenset(getattr(can.Message, "__slots__", ())) != _MESSAGE_SLOTS:
    _message = _message_by_constructor  # noqa: F811 - the constructor keeps every attribute right


class SocketBus(can.BusABC):
    """A CAN bus over a packet socket to another process (``socket.socketpair(AF_UNIX,
    SOCK_SEQPACKET)``): the simulated rig in its own process (``sim_backend/rig_process.py``).

    Each packet (:func:`pack_packet`) carries a kind, any number of frames and a payload the
    two ends agree on; frames keep their timestamps, ids, flags, dlc and data. Received frames
    queue here in order; a packet's payload goes to ``on_packet(kind, payload)`` when it has
    or a kind other than :data:`FRAMES_PACKET` (the simulated rig's DAQ samples travel in the
    same packet as the step's frames).

    With ``batch=True``, :meth:`send` only queues a frame and :meth:`flush_tx_buffer` sends
    every queued frame in one packet (one system call per control tick).

    Packets are received into one buffer of :data:`MAX_PACKET_BYTES` allocated with the bus
    (``recv_into``: a ``recv`` of that size allocated, filled and shrank a new 1 MiB object per
    packet, about 25 us each); the payload passed to ``on_packet`` is a view of that buffer,
    valid until the callback returns (copy what you keep).

    Parameters
    ----------
    sock : socket.socket
        The connected packet socket; the bus does not close it (its owner does).
    channel : str
        A name for messages.
    on_packet : callable(bytes, memoryview), optional
        Called with the kind and payload of every received packet that has a payload or a kind
        other than :data:`FRAMES_PACKET`, after its frames were queued (the payload is a view of
        the receive buffer, overwritten by the next packet).
    batch : bool
        Queue sent frames until :meth:`flush_tx_buffer`.
    owner_polls : bool
        The bus's owner calls :meth:`poll` whenever packets are due (the simulated rig's
        backend: once per control tick, before the engine reads): a receive that does not wait
        (``recv(0.0)``, :func:`drain`) then takes only the frames already received, without a
        system call of its own (which would also release the interpreter lock to the
        recorder's writer thread); a receive with a timeout still polls the socket.
    """

    def __init__(self, sock: socket.socket, channel: str = "socket", *,
                 on_packet: Callable[[bytes, memoryview], None] | None = None, batch: bool = False,
                 owner_polls: bool = False, can_filters=None, **kwargs: Any):
        self.channel_info = f"socket bus {channel!r}"
        self._sock = sock
        self._rx: deque = deque()
        self._tx: list[can.Message] = []
        self._on_packet = on_packet
        self._batch = batch
        self.owner_polls = owner_polls
        self._rx_buffer = bytearray(MAX_PACKET_BYTES)
        self._rx_view = memoryview(self._rx_buffer)
        super().__init__(channel=channel, can_filters=can_filters)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` to the other end (``batch``: at the next :meth:`flush_tx_buffer`).

        Raises
        ------
        can.CanOperationError
            The bus is shut down or the other end is gone.
        """
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        if self._batch:
            self._tx.append(msg)
        else:
            self.send_packet(FRAMES_PACKET, (msg,))

    def flush_tx_buffer(self, kind: bytes = FRAMES_PACKET, payload: bytes = b"") -> None:
        """Send the frames :meth:`send` queued, in one packet (nothing when none and ``kind`` is
        :data:`FRAMES_PACKET`); another ``kind`` and its ``payload`` travel in the same packet."""
        if self._tx or kind != FRAMES_PACKET:
            frames, self._tx = self._tx, []
            try:
                self._sock.send(pack_packet(kind, frames, payload))
            except OSError as e:
                raise can.CanOperationError(f"{self.channel_info}: send failed: {e}") from e

    def send_packet(self, kind: bytes, frames: Iterable[can.Message] = (), payload: bytes = b"") -> None:
        """Send one packet (:func:`pack_packet`) now, after any frames :meth:`send` queued.

        Raises
        ------
        can.CanOperationError
            The other end is gone (or the packet does not fit the socket).
        """
        if self._tx and kind != FRAMES_PACKET:
            self.flush_tx_buffer()
        try:
            self._sock.send(pack_packet(kind, frames, payload))
        except OSError as e:
            raise can.CanOperationError(f"{self.channel_info}: send failed: {e}") from e

    def poll(self, timeout: float | None = 0.0, max_packets: int | None = None) -> int:
        """Receive every packet waiting (waiting up to ``timeout`` s for the first; ``None``:
        without limit), or at most ``max_packets`` of them; return how many arrived.

        Each packet is one system call, and so is the empty receive that finds no more (none
        when ``max_packets`` arrived).

        Raises
        ------
        can.CanOperationError
            The other end closed the socket (or it failed).
        """
        sock = self._sock
        buffer, view = self._rx_buffer, self._rx_view
        count = 0
        wait = timeout
        while True:
            if wait is None or wait > 0:
                try:
                    ready, _, _ = select.select((sock,), (), (), wait)
                except (OSError, ValueError) as e:
                    raise can.CanOperationError(f"{self.channel_info}: receive failed: {e}") from e
                if not ready:
                    return count
            try:
                size = sock.recv_into(buffer, MAX_PACKET_BYTES, socket.MSG_DONTWAIT)
            except BlockingIOError:
                return count
            except OSError as e:
                raise can.CanOperationError(f"{self.channel_info}: receive failed: {e}") from e
            if not size:  # every packet has a header: an empty read is the other end's close
                raise can.CanOperationError(f"{self.channel_info}: the other end closed the connection")
            kind, frames, payload = unpack_packet(view[:size])
            self._rx.extend(frames)
            if self._on_packet is not None and (kind != FRAMES_PACKET or len(payload)):
                self._on_packet(kind, payload)
            count += 1
            if count == max_packets:
                return count
            wait = 0.0

    def take_received(self) -> list[can.Message]:
        """Every frame received and not yet read, in order, without polling the socket (what
        :meth:`recv` would return one by one after a :meth:`poll`)."""
        frames = list(self._rx)
        self._rx.clear()
        return frames

    def _recv_internal(self, timeout: float | None):
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        rx = self._rx
        if not rx and not (self.owner_polls and timeout is not None and timeout <= 0):
            deadline = None if timeout is None else time.monotonic() + timeout
            while not rx:
                remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
                self.poll(remaining)
                if remaining is not None and remaining <= 0:
                    break
        if rx:
            return rx.popleft(), False
        return None, False

    def shutdown(self) -> None:
        """Stop using the socket (idempotent): frames :meth:`send` queued still go out (when the
        other end is there), received ones are dropped; the socket stays open for its owner."""
        if self._is_shutdown:
            return
        try:
            # the last frames (a final stop's) still go out: the simulated rig's process hands
            # the frames that reach it before its quit to its ECUs (sim_backend/rig_process.py)
            self.flush_tx_buffer()
        except can.CanError:
            pass  # the other end is gone: nothing to deliver them to
        self._tx.clear()
        super().shutdown()


def open_bus(interface: str, channel: str, bitrate: int | None = RIG_BITRATE, **kwargs: Any) -> can.BusABC:
    """Open a python-can bus.

    Parameters
    ----------
    interface : str
        ``"local"`` (:class:`LocalBus`, the simulated backend's in-process bus) or a
        python-can interface name (``"virtual"``, ``"socketcan"``, ``"pcan"``, ``"kvaser"``,
        ``"vector"``, ``"slcan"``, ...).
    channel : str
        Channel of that interface (``"can0"``, ``"PCAN_USBBUS1"``, a unique name for
        ``virtual``).
    bitrate : int or None
        Bit rate, bit/s; ``None`` leaves it to the interface (needed for ``virtual``, and for
        ``socketcan``, whose bit rate is set with ``ip link``).
    **kwargs
        Passed to ``can.Bus``. For ``virtual``, ``preserve_timestamps`` defaults to ``True``
        (frames keep the sender's timestamp, e.g. the virtual clock) and ``rx_queue_size`` must
        stay 0: a full virtual queue blocks the *sender* (python-can 4.6).

    Returns
    -------
    can.BusABC
        The open bus; the caller owns it and must ``shutdown()`` it.

    Raises
    ------
    CanBusError
        The interface is unknown or not installed, or the bus cannot be opened.
    """
    options = dict(kwargs)
    if interface == LOCAL_INTERFACE:
        return LocalBus(channel, **options)
    if interface == "virtual":
        options.setdefault("preserve_timestamps", True)
    if bitrate is not None:
        options["bitrate"] = int(bitrate)
    try:
        return can.Bus(interface=interface, channel=channel, **options)
    except (can.CanError, ImportError, OSError, ValueError, TypeError, NotImplementedError) as e:
        raise CanBusError(
            f"cannot open CAN bus interface={interface!r} channel={channel!r} bitrate={bitrate!r}: {e}"
        ) from e


def drain(bus: can.BusABC, who: str):
    """Yield every frame waiting on ``bus`` without blocking.

    Parameters
    ----------
    bus : can.BusABC
    who : str
        Who is reading, for the error message.

    Raises
    ------
    CanBusError
        The bus itself fails (closed, adapter gone).
    """
    if type(bus) is LocalBus and not bus._filters:
        # the local bus without filters: its queue directly (what recv(0.0) returns, without
        # python-can's per-call timing and filter bookkeeping)
        if bus._is_shutdown:
            raise CanBusError(f"{who}: CAN receive failed: {bus.channel_info} is shut down")
        queue = bus._queue
        while queue:
            yield queue.popleft()
        return
    if type(bus) is SocketBus and not bus._filters:
        # the socket bus without filters: one poll of the socket (every packet waiting; none
        # when its owner polls), then its queue directly (what recv(0.0) returns frame by
        # frame, without python-can's per-call timing and filter bookkeeping)
        if bus._is_shutdown:
            raise CanBusError(f"{who}: CAN receive failed: {bus.channel_info} is shut down")
        if not bus.owner_polls:
            try:
                bus.poll(0.0)
            except can.CanError as e:
                raise CanBusError(f"{who}: CAN receive failed: {e}") from e
        rx = bus._rx
        while rx:
            yield rx.popleft()
        return
    recv = bus.recv
    while True:
        try:
            msg = recv(0.0)
        except can.CanError as e:
            raise CanBusError(f"{who}: CAN receive failed: {e}") from e
        if msg is None:
            return
        yield msg
