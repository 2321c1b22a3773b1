"""The rig PC's side of the CAN bus: one object that owns the bus, sends commands and the PC
heartbeat, drains and dispatches received frames, and logs every raw frame.

No threads and no ``can.Notifier``: the engine calls :meth:`CanNetwork.poll`,
:meth:`CanNetwork.send` and :meth:`CanNetwork.tick` from its loop, so on the simulated backend
the whole exchange is deterministic. Time comes from the injected clock only.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, Mapping, NamedTuple

import can

from drivers import protocol
from drivers.can_bus import drain
from drivers.errors import CanBusError, DeviceFaultError, DeviceStaleError, ProtocolError

#: Handler of a decoded frame: ``handler(signals, received_s)``.
FrameHandler = Callable[[dict, float], None]

PC_STATES = ("init", "idle", "running", "stopping", "fault")

#: Tolerance of time comparisons, s (float sums of periods are not exact).
_TIME_EPS_S = 1e-9
#: Signals of a status frame that change with every frame and carry no news of the device.
_FRAME_BOOKKEEPING = frozenset({protocol.COUNTER_SIGNAL, protocol.CRC_SIGNAL})
_new_object = object.__new__
_tuple_new = tuple.__new__  # a named tuple built from all its fields without its Python-level __new__
_FRAME_LENGTH, _CRC_BYTE, _frame_crc = protocol.FRAME_LENGTH, protocol.CRC_BYTE, protocol.frame_crc


def frozen_status(cls, fields: dict):
    """``cls(**fields)`` for a frozen dataclass without ``__post_init__`` or slots (the
    drivers' status classes), every field given (defaults included), the same object (equal,
    same repr and hash) built without the generated ``__init__``'s ``object.__setattr__`` per
    field: a status is made per status frame received, and that ``__init__`` cost 2.4 us of the
    loop's tick against 0.6 us.

    Parameters
    ----------
    cls : type
        The frozen dataclass.
    fields : dict
        Every field of ``cls`` by name, those with defaults too (taken over as the instance's
        attributes).
    """
    status = _new_object(cls)
    status.__dict__.update(fields)
    return status


#: Most frames :meth:`CanNetwork.send` keeps encoded for a later send of the same values.
ENCODED_CACHE_FRAMES = 1024


class RawFrame(NamedTuple):
    """One frame as it crossed the rig PC's bus interface.

    Attributes
    ----------
    time_s : float
        Time of the send or of the poll that received it, s, on the network's clock.
    arbitration_id : int
        CAN id (11-bit unless ``is_extended_id``).
    data : bytes
        Frame data.
    direction : str
        ``"rx"`` (received) or ``"tx"`` (sent by the rig PC).
    is_extended_id : bool
        29-bit id (never sent by the rig; received ones are counted as unknown).
    """

    time_s: float
    arbitration_id: int
    data: bytes
    direction: str
    is_extended_id: bool = False


@dataclass(frozen=True)
class _Route:
    message_name: str
    node_id: int
    handler: FrameHandler
    #: ``protocol.decoder(message_name)``: the decode without its CRC check, looked up once
    decode: Callable[[bytes], dict]


class CanNetwork:
    """The rig PC's CAN node.

    Parameters
    ----------
    bus : can.BusABC
        The open bus (see :func:`drivers.can_bus.open_bus`); the network uses it, the caller
        still owns it (:meth:`shutdown` shuts it down on request).
    clock : callable returning float
        Time source, s: the virtual clock on the simulated backend, a monotonic clock on
        hardware. Stamps sent frames and received statuses.
    heartbeat_period_s : float
        Period of the PC heartbeat, s (the DBC's ``GenMsgCycleTime`` by default, 0.1 s).
    frame_log_limit : int
        Most raw frames kept between two :meth:`drain_frame_log` calls; older ones are dropped
        and counted in :attr:`frame_log_dropped`. 0 disables the log.

    Attributes
    ----------
    rx_count, tx_count : int
        Frames received / sent.
    unknown_count : int
        Received frames with no registered handler (other ids, extended ids, remote frames,
        error frames).
    malformed_count : int
        Received frames of a registered id that could not be decoded (wrong length, wrong CRC,
        value out of the value table).
    crc_error_count : int
        Those of them that were 8 bytes long but failed the CRC (a corrupted payload).
    pc_state : str
        State sent in the PC heartbeat (one of :data:`PC_STATES`).
    """

    def __init__(
        self,
        bus: can.BusABC,
        clock: Callable[[], float],
        heartbeat_period_s: float | None = None,
        frame_log_limit: int = 200_000,
    ):
        self.bus = bus
        self.clock = clock
        if heartbeat_period_s is None:
            heartbeat_period_s = protocol.cycle_time_s(protocol.PC_HEARTBEAT)
        if not heartbeat_period_s > 0:
            raise ValueError(f"heartbeat_period_s must be > 0, got {heartbeat_period_s!r}")
        self.heartbeat_period_s = float(heartbeat_period_s)
        self.pc_state = "init"
        self._routes: dict[int, _Route] = {}
        self._raw_routes: dict[int, Callable[[int, bytes, float], None]] = {}
        self._counters: dict[int, protocol.RollingCounter] = {}
        self._frame_ids: dict[tuple[str, int], tuple] = {}  # (message, node) -> (frame id, its counter)
        self._encoded: dict[tuple, bytes] = {}  # frames encoded before, by message, id and values
        self._next_heartbeat_s: float | None = None
        self._log: deque[RawFrame] = deque(maxlen=frame_log_limit or None)
        self._log_enabled = frame_log_limit > 0
        self.frame_log_dropped = 0
        self.rx_count = 0
        self.tx_count = 0
        self.unknown_count = 0
        self.malformed_count = 0
        self.crc_error_count = 0
        self.last_error: str | None = None

    # -- registration -----------------------------------------------------------------------
    def register(self, message_name: str, node_id: int, handler: FrameHandler) -> int:
        """Route received ``message_name`` frames of ``node_id`` to ``handler``.

        Parameters
        ----------
        message_name : str
            A message of the DBC (e.g. ``"MotorStatus"``).
        node_id : int
            Node id of the sending device.
        handler : callable
            Called as ``handler(signals, received_s)`` with the decoded signals and the time of
            the poll that received the frame, s. Must not raise.

        Returns
        -------
        int
            The frame id routed.

        Raises
        ------
        ProtocolError
            Unknown message or node id, or the frame id is already routed.
        """
        fid = protocol.frame_id(message_name, node_id)
        if fid in self._routes:
            other = self._routes[fid]
            raise ProtocolError(
                f"frame id 0x{fid:03X} already routed to {other.message_name} of node {other.node_id}"
            )
        self._routes[fid] = _Route(message_name, node_id, handler, protocol.decoder(message_name))
        return fid

    def register_raw(self, arbitration_id: int, handler: Callable[[int, bytes, float], None]) -> None:
        """Route received frames of ``arbitration_id`` undecoded to ``handler(id, data,
        received_s)``: for devices that do not speak the rig's DBC (the CANopen road motor,
        :mod:`drivers.canopen_motor`). Such frames carry no CRC and are never counted as unknown.

        Raises
        ------
        ProtocolError
            The id is already routed.
        """
        if arbitration_id in self._routes or arbitration_id in self._raw_routes:
            raise ProtocolError(f"frame id 0x{arbitration_id:03X} is already routed")
        self._raw_routes[arbitration_id] = handler

    # -- receive ----------------------------------------------------------------------------
    def poll(self) -> int:
        """Drain every frame received so far, without blocking, and dispatch it.

        Unknown and malformed frames (a wrong CRC included) are counted and ignored; nothing a
        peer sends makes this raise.

        Returns
        -------
        int
            Number of frames drained.

        Raises
        ------
        CanBusError
            The bus itself fails (closed, adapter gone).
        """
        now_s = self.clock()
        n = 0
        for msg in drain(self.bus, "rig PC"):
            n += 1
            self._receive(msg, now_s)
        return n

    def _receive(self, msg: can.Message, now_s: float) -> None:
        self.rx_count += 1
        data = bytes(msg.data)
        fid = msg.arbitration_id
        extended = msg.is_extended_id
        if self._log_enabled:  # _append written out: one call less per frame
            log = self._log
            if len(log) == log.maxlen:
                self.frame_log_dropped += 1
            log.append(_tuple_new(RawFrame, (now_s, fid, data, "rx", bool(extended))))  # RawFrame(...)
        if extended or msg.is_error_frame or msg.is_remote_frame:
            self.unknown_count += 1
            return
        route = self._routes.get(fid)
        if route is None:
            raw = self._raw_routes.get(fid)
            if raw is not None:
                raw(fid, data, now_s)
                return
            self.unknown_count += 1
            return
        if not (len(data) == _FRAME_LENGTH and data[_CRC_BYTE] == _frame_crc(fid, data)):  # protocol.crc_ok
            self.malformed_count += 1
            if len(data) == protocol.FRAME_LENGTH:
                self.crc_error_count += 1
                self.last_error = f"{route.message_name} (0x{fid:03X}) {data.hex()}: wrong CRC"
            else:
                self.last_error = f"{route.message_name} (0x{fid:03X}): {len(data)} data bytes"
            return
        try:
            signals = route.decode(data)  # protocol.decode(route.message_name, data, fid, verify_crc=False)
        except ProtocolError as e:
            self.malformed_count += 1
            self.last_error = str(e)
            return
        route.handler(signals, now_s)

    # -- send -------------------------------------------------------------------------------
    def send(self, message_name: str, node_id: int, signals: Mapping[str, Any]) -> RawFrame:
        """Encode and send one frame.

        The ``Counter`` signal is filled from the network's rolling counter of that frame id
        unless ``signals`` gives it; the ``Crc`` is computed for the frame id.

        Parameters
        ----------
        message_name : str
            A message of the DBC.
        node_id : int
            Node id of the addressed device (0 for the PC heartbeat).
        signals : mapping
            The message's signals in physical units (``Counter`` optional, ``Crc`` computed).

        Returns
        -------
        RawFrame
            The frame as sent.

        Raises
        ------
        ProtocolError
            The signals cannot be encoded (out of range, missing, unknown label).
        CanBusError
            The bus refused the frame.
        """
        sender = self._frame_ids.get((message_name, node_id))
        if sender is None:  # checked once per message and node, then looked up with its counter
            fid = protocol.frame_id(message_name, node_id)
            counter = self._counters.get(fid)
            if counter is None:
                counter = self._counters[fid] = protocol.RollingCounter()
            sender = self._frame_ids[(message_name, node_id)] = (fid, counter)
        fid, counter = sender
        explicit = protocol.COUNTER_SIGNAL in signals
        # A command repeated tick after tick (the strut's release, a lock held, the heartbeat)
        # differs only in its counter: its bytes are encoded once per counter value. The key has
        # each value's type (True and 1 hash alike but only 1 encodes) and, unless the signals
        # give it, the counter's value; encode is a pure function of message, id and values (the
        # counter among them), and only what encoded without error is kept.
        key = (message_name, fid, tuple(signals.items()), tuple(map(type, signals.values())))
        if not explicit:
            key += (counter.value,)
        encoded = self._encoded
        try:
            data = encoded.get(key)
        except TypeError:  # an unhashable value: encode says what is wrong with it
            data, key = None, None
        if data is None:
            values = dict(signals)
            if not explicit:
                values[protocol.COUNTER_SIGNAL] = counter.value
            data = protocol.encode(message_name, values, fid)
            if key is not None and len(encoded) < ENCODED_CACHE_FRAMES:  # varying setpoints fill it once, then miss
                encoded[key] = data
        frame = self._transmit(fid, data, message_name)
        if not explicit:
            counter.next()
        return frame

    def send_raw(self, arbitration_id: int, data: bytes) -> RawFrame:
        """Send one frame as given (no DBC, no CRC, no counter), logged and counted like the
        others: the CANopen road motor's frames (:mod:`drivers.canopen_motor`).

        Raises
        ------
        CanBusError
            The bus refused the frame.
        """
        return self._transmit(arbitration_id, bytes(data))

    def _transmit(self, fid: int, data: bytes, message_name: str | None = None) -> RawFrame:
        now_s = self.clock()
        msg = can.Message(timestamp=now_s, arbitration_id=fid, is_extended_id=False, data=data)
        try:
            self.bus.send(msg)
        except can.CanError as e:
            what = f"0x{fid:03X}" if message_name is None else f"{message_name} (0x{fid:03X})"
            raise CanBusError(f"sending {what} failed: {e}") from e
        self.tx_count += 1
        frame = _tuple_new(RawFrame, (now_s, fid, data, "tx", False))  # RawFrame(...) without its __new__ frame
        if self._log_enabled:  # _append written out: one call less per frame
            log = self._log
            if len(log) == log.maxlen:
                self.frame_log_dropped += 1
            log.append(frame)
        return frame

    def set_pc_state(self, state: str) -> None:
        """Set the state the PC heartbeat reports (``"fault"`` makes every device stop)."""
        if state not in PC_STATES:
            raise ValueError(f"unknown PC state {state!r}; expected one of {PC_STATES}")
        self.pc_state = state

    def tick(self, now_s: float | None = None, force: bool = False) -> bool:
        """Send the PC heartbeat if it is due.

        The first call sends at once; then one heartbeat per period on a fixed grid (a late
        call sends one heartbeat, never a burst).

        Parameters
        ----------
        now_s : float, optional
            Current time, s (the clock's by default).
        force : bool
            Send now whether or not it is due (a new state that must not wait, e.g. ``fault``).

        Returns
        -------
        bool
            Whether a heartbeat was sent.
        """
        if now_s is None:
            now_s = self.clock()
        due = self._next_heartbeat_s
        if due is not None and now_s < due - 1e-9 and not force:
            return False
        self.send(protocol.PC_HEARTBEAT, protocol.PC_NODE_ID, {"PcState": self.pc_state})
        due = now_s if due is None else due
        due += self.heartbeat_period_s
        if due <= now_s:
            due = now_s + self.heartbeat_period_s
        self._next_heartbeat_s = due
        return True

    # -- the log ----------------------------------------------------------------------------
    def drain_frame_log(self) -> list[RawFrame]:
        """Return and forget every raw frame logged since the last call, oldest first."""
        frames = list(self._log)
        self._log.clear()
        return frames

    def counters(self) -> dict[str, int]:
        """Frame counts for the recorder: rx, tx, unknown, malformed (CRC errors among them), log
        dropped."""
        return {
            "rx_count": self.rx_count,
            "tx_count": self.tx_count,
            "unknown_count": self.unknown_count,
            "malformed_count": self.malformed_count,
            "crc_error_count": self.crc_error_count,
            "frame_log_dropped": self.frame_log_dropped,
        }

    def shutdown(self) -> None:
        """Shut the bus down (idempotent)."""
        self.bus.shutdown()


class StatusDevice:
    """Base of the device drivers: the latest decoded status of one device, its freshness and
    its rolling-counter check.

    Parameters
    ----------
    network : CanNetwork
        The rig PC's network; the driver registers its status frame there.
    node_id : int
        Node id of the device.
    status_timeout_s : float, optional
        Age beyond which the status is stale, s (default: three status periods of the DBC).

    Attributes
    ----------
    status : dataclass or None
        Latest decoded status (``None`` until the first one).
    status_count : int
        Status frames received.
    counter : CounterMonitor
        Rolling-counter check of the status frames.
    uninformative_count : int
        Status frames that carried no new information (see :meth:`_on_status`).

    Freshness means new information: the status age (:meth:`status_age_s`) runs from the last
    status frame that carried some (its poll time is every later status's ``received_s``). A frame whose rolling counter repeats the previous one (the
    identical frame again), or whose values repeat the previous frame's while the device's own
    report says they must have changed (:meth:`_must_have_changed`: a crank that turns, a strut
    that moves), is received and counted but does not refresh it: the device goes stale after
    its timeout exactly as a silent one does.
    """

    status_message: str = ""

    def __init__(self, network: CanNetwork, node_id: int, status_timeout_s: float | None = None):
        if status_timeout_s is None:
            status_timeout_s = 3.0 * protocol.cycle_time_s(self.status_message)
        if not status_timeout_s > 0:
            raise ValueError(f"status_timeout_s must be > 0, got {status_timeout_s!r}")
        self.network = network
        self.node_id = node_id
        self.status_timeout_s = float(status_timeout_s)
        self.status = None
        self.status_count = 0
        self.uninformative_count = 0
        self.counter = protocol.CounterMonitor()
        self._informed_s: float | None = None  # poll time of the last informative status, s
        self._values: dict | None = None  # the previous frame's signals, counter and CRC aside
        self._changed_s = 0.0  # poll time of the frame that brought them, s
        network.register(self.status_message, node_id, self._on_status)

    def _make_status(self, signals: dict, received_s: float):
        raise NotImplementedError

    def _must_have_changed(self, signals: Mapping, elapsed_s: float) -> bool:
        """Whether a status frame's own ``signals`` say they cannot still be what they were
        ``elapsed_s`` (s) ago, when a frame first brought them (a turning crank's angle);
        ``False`` for devices without such a value."""
        return False

    def _on_status(self, signals: dict, received_s: float) -> None:
        advanced = self.counter.check(signals[protocol.COUNTER_SIGNAL])
        values = signals.copy()  # without the bookkeeping (a copy and two pops: no dict built key by key)
        for key in _FRAME_BOOKKEEPING:
            values.pop(key, None)
        if values != self._values:
            self._values, self._changed_s = values, received_s
        informative = self._informed_s is None or (
            advanced and not self._must_have_changed(signals, received_s - self._changed_s))
        if informative:
            self._informed_s = received_s
        else:
            self.uninformative_count += 1
        # an uninformative status keeps the time of the last informative one: its age goes on
        self.status = self._make_status(signals, self._informed_s)
        self.status_count += 1

    @property
    def counter_gap_count(self) -> int:
        """Status frames whose counter did not follow the previous one."""
        return self.counter.gap_count

    def status_age_s(self, now_s: float) -> float:
        """Age of the latest status at ``now_s``, s (``inf`` before the first one): from the
        last status that carried new information."""
        if self.status is None:
            return float("inf")
        return now_s - self.status.received_s

    def is_fresh(self, now_s: float) -> bool:
        """Whether a status younger than the timeout exists at ``now_s``."""
        return self.status_age_s(now_s) <= self.status_timeout_s + _TIME_EPS_S

    def require_fresh(self, now_s: float):
        """Return the latest status, or raise :class:`DeviceStaleError` if it is stale."""
        if not self.is_fresh(now_s):
            age = self.status_age_s(now_s)
            raise DeviceStaleError(
                f"{type(self).__name__} node {self.node_id}: status age {age:.4f} s exceeds "
                f"{self.status_timeout_s:.4f} s"
            )
        return self.status

    def check_fault(self) -> None:
        """Raise :class:`DeviceFaultError` if the latest status reports a fault."""
        status = self.status
        if status is not None and (status.fault_code != 0 or status.state == "fault"):
            raise DeviceFaultError(
                f"{type(self).__name__} node {self.node_id}: state {status.state}, fault "
                f"{status.fault_code} ({protocol.fault_name(status.fault_code)})"
            )
