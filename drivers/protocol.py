"""The rig's CAN protocol: the DBC shipped in this package, frame ids by node id, encoding and
decoding, and the rolling counters (docs/can-protocol.md).

The DBC (``drivers/rig.dbc``) is loaded once, from package data, with cantools. It defines the
frames for the default node ids (road motor 1, control strut 2, rig PC 0); a device at another
node id uses the CANopen rule

    frame id = function code + node id,   function code = DBC frame id - DefaultNodeId

so the payload layout of a message never depends on the node id.

Every frame carries an end-to-end check in byte 7 (signal ``Crc``): CRC-8/AUTOSAR (polynomial
0x2F, initial value 0xFF, no reflection, final XOR 0xFF, check value 0xDF) over the low byte of
the frame id followed by data bytes 0..6 (:func:`frame_crc`). :func:`encode` fills it in,
:func:`decode` verifies it; receivers count a frame with a wrong CRC as malformed and ignore it.

Decoded values are plain Python types: scaled signals are ``float``, counters and ``FaultCode``
are ``int`` (0 = no fault), every other enumerated signal (states, modes) is the ``str`` label
of the DBC's value table; the ``Crc`` is checked, not returned. Everything that goes wrong while
encoding or decoding raises :class:`~drivers.errors.ProtocolError`.
"""

from __future__ import annotations

import enum
import functools
import importlib.resources
import math
import numbers
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import can
import cantools

from drivers.codec import CodecError, FrameCodec, compile_codec
from drivers.errors import ProtocolError

DBC_RESOURCE = "rig.dbc"

MOTOR_STATUS = "MotorStatus"
STRUT_STATUS = "StrutStatus"
MOTOR_COMMAND = "MotorCommand"
STRUT_COMMAND = "StrutCommand"
STRUT_TRAVEL = "StrutTravel"
STRUT_DRIVE = "StrutDrive"
STRUT_SETPOINT = "StrutSetpoint"
PC_HEARTBEAT = "PcHeartbeat"

COUNTER_SIGNAL = "Counter"
FAULT_SIGNAL = "FaultCode"
CRC_SIGNAL = "Crc"
COUNTER_BITS = 4
COUNTER_MODULUS = 1 << COUNTER_BITS

#: Every frame of the rig: 8 data bytes, the CRC in the last one.
FRAME_LENGTH = 8
CRC_BYTE = 7

#: CRC-8/AUTOSAR (AUTOSAR "CRC8H2F", E2E profile 2): polynomial x^8+x^5+x^3+x^2+x+1 (0x2F),
#: MSB first (no reflection), initial value 0xFF, final XOR 0xFF. Check value: 0xDF for b"123456789".
#: Over the 64 bits a frame protects (id low byte + 7 data bytes) it detects every error of up
#: to 3 bits and every burst of up to 8 bits (Hamming distance 4; SAE J1850's 0x1D has 3 there).
CRC8_POLY = 0x2F
CRC8_INIT = 0xFF
CRC8_XOROUT = 0xFF
CRC8_CHECK = 0xDF

PC_NODE_ID = 0
MAX_NODE_ID = 127
MAX_STANDARD_ID = 0x7FF

#: Function code reserved for a later control-strut set-point frame (force N, current A).
RESERVED_STRUT_SETPOINT_FUNCTION_CODE = 0x300

#: Signals whose value table documents codes but which decode to ``int``.
_CODE_SIGNALS = frozenset({FAULT_SIGNAL})


class FaultCode(enum.IntEnum):
    """Fault codes shared by every device (``FaultCode`` signals, 6 bits); 16..63 are device
    specific."""

    NONE = 0
    COMMAND_TIMEOUT = 1
    HEARTBEAT_LOST = 2
    PC_FAULT = 3
    UNSUPPORTED_MODE = 4
    DRIVE_FAULT = 5


def fault_name(code: int) -> str:
    """Name of a fault code (``"none"``, ``"command_timeout"``, ... or ``"device_<n>"``)."""
    try:
        return FaultCode(int(code)).name.lower()
    except ValueError:
        return f"device_{int(code)}"


def _crc8_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE = _crc8_table(CRC8_POLY)


def crc8(data: bytes | bytearray) -> int:
    """CRC-8/AUTOSAR of ``data`` (polynomial 0x2F, init 0xFF, final XOR 0xFF, not reflected).

    Parameters
    ----------
    data : bytes
        Any number of bytes.

    Returns
    -------
    int
        The CRC, 0..255 (0xDF for ``b"123456789"``).
    """
    table = _CRC8_TABLE
    crc = CRC8_INIT
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ CRC8_XOROUT


def frame_crc(arbitration_id: int, data: bytes | bytearray) -> int:
    """The end-to-end check of a rig frame: :func:`crc8` of the frame id's low byte followed by
    data bytes 0..6 (byte 7 is where the result goes and is not covered).

    Parameters
    ----------
    arbitration_id : int
        The frame's 11-bit id (node-shifted: the id on the bus).
    data : bytes
        The frame's data, at least 7 bytes (only bytes 0..6 are read).

    Returns
    -------
    int
        The CRC, 0..255.
    """
    t = _CRC8_TABLE
    d = data
    # unrolled: this runs for every frame sent and received (see docs/can-protocol.md, Costs)
    c = t[CRC8_INIT ^ (arbitration_id & 0xFF)]
    c = t[c ^ d[0]]
    c = t[c ^ d[1]]
    c = t[c ^ d[2]]
    c = t[c ^ d[3]]
    c = t[c ^ d[4]]
    c = t[c ^ d[5]]
    c = t[c ^ d[6]]
    return c ^ CRC8_XOROUT


def crc_ok(arbitration_id: int, data: bytes | bytearray) -> bool:
    """Whether ``data`` is a full rig frame (8 bytes) whose byte 7 is its :func:`frame_crc`."""
    return len(data) == FRAME_LENGTH and data[CRC_BYTE] == frame_crc(arbitration_id, data)


@dataclass(frozen=True)
class _MessageInfo:
    message: Any  # cantools.database.can.Message
    function_code: int
    default_node_id: int
    cycle_time_s: float | None
    enum_signals: tuple[tuple[str, Mapping[int, str]], ...]
    ranges: Mapping[str, tuple[float, float]]
    #: Physical signals with scale 1 and no offset: cantools decodes them as int.
    unit_scale_signals: tuple[str, ...]
    #: The compiled codec (drivers/codec.py); ``None``: cantools encodes and decodes.
    codec: FrameCodec | None = None
    #: ``ranges`` widened by the slack :func:`encode` allows (float rounding of decoded values).
    padded_ranges: Mapping[str, tuple[float, float]] | None = None


@functools.lru_cache(maxsize=1)
def database():
    """The rig's DBC as a ``cantools.database.can.Database`` (loaded once, from package data).

    Returns
    -------
    cantools.database.can.Database
    """
    text = importlib.resources.files("drivers").joinpath(DBC_RESOURCE).read_text(encoding="utf-8")
    return cantools.database.load_string(text, database_format="dbc")


def _slack(low: float, high: float) -> float:
    """How far beyond its DBC range :func:`encode` takes a value (decoded values re-encode
    despite float rounding)."""
    return 1e-9 * max(1.0, abs(low), abs(high))


@functools.lru_cache(maxsize=1)
def _infos() -> dict[str, _MessageInfo]:
    infos = {}
    for message in database().messages:
        attributes = message.dbc.attributes if message.dbc is not None else {}
        node = int(attributes["DefaultNodeId"].value) if "DefaultNodeId" in attributes else 0
        crc = next((s for s in message.signals if s.name == CRC_SIGNAL), None)
        if (message.length != FRAME_LENGTH or crc is None or crc.start != 8 * CRC_BYTE
                or crc.length != 8 or crc.byte_order != "little_endian" or crc.is_signed):
            raise ProtocolError(
                f"the DBC's {message.name} must be {FRAME_LENGTH} bytes with an unsigned 8-bit "
                f"{CRC_SIGNAL} signal in byte {CRC_BYTE}")
        enums = tuple(
            (s.name, {int(k): str(v) for k, v in s.choices.items()})
            for s in message.signals
            if s.choices and s.name not in _CODE_SIGNALS
        )
        ranges = {
            s.name: (
                -math.inf if s.minimum is None else float(s.minimum),
                math.inf if s.maximum is None else float(s.maximum),
            )
            for s in message.signals
        }
        infos[message.name] = _MessageInfo(
            message=message,
            function_code=message.frame_id - node,
            default_node_id=node,
            cycle_time_s=None if not message.cycle_time else message.cycle_time / 1000.0,
            enum_signals=enums,
            ranges=ranges,
            unit_scale_signals=tuple(
                s.name for s in message.signals
                if not s.choices and s.name not in (COUNTER_SIGNAL, CRC_SIGNAL, FAULT_SIGNAL)
                and s.scale == 1 and s.offset == 0
            ),
            codec=compile_codec(message),
            padded_ranges={name: (low - _slack(low, high), high + _slack(low, high))
                           for name, (low, high) in ranges.items() if name != CRC_SIGNAL},
        )
    return infos


def _info(message_name: str) -> _MessageInfo:
    try:
        return _infos()[message_name]
    except KeyError:
        raise ProtocolError(
            f"unknown message {message_name!r}; the rig's DBC defines {sorted(_infos())}"
        ) from None


def message_names() -> tuple[str, ...]:
    """Names of every message of the DBC."""
    return tuple(_infos())


def default_node_id(message_name: str) -> int:
    """Node id the DBC's frame id of ``message_name`` is written for."""
    return _info(message_name).default_node_id


def function_code(message_name: str) -> int:
    """CANopen-style function code of ``message_name`` (frame id minus default node id)."""
    return _info(message_name).function_code


#: Frames of one node whose ids share the low byte by design (version 2.1; docs/can-protocol.md,
#: "End-to-end check"): the CRC-8 does not tell these pairs apart, the CAN CRC-15 does.
SHARED_LOW_BYTE_PAIRS = frozenset({frozenset({STRUT_STATUS, STRUT_TRAVEL}),
                                   frozenset({STRUT_COMMAND, STRUT_SETPOINT})})


def low_byte_clashes(node_ids: Mapping[int, int]) -> list[tuple[str, int, str, int]]:
    """Frames whose ids share the low byte the CRC-8 covers, for devices at other node ids.

    Parameters
    ----------
    node_ids : mapping of int to int
        The configured node id of the device of each DBC default node id (e.g. ``{0: 0, 1: 5,
        2: 9}``: the road motor at 5, the control strut at 9); missing defaults stay as they are.

    Returns
    -------
    list of (str, int, str, int)
        ``(message, frame id, other message, its frame id)`` for every clashing pair, besides
        :data:`SHARED_LOW_BYTE_PAIRS` on one node; empty when the CRC tells every frame apart.
    """
    seen: dict[int, tuple[str, int]] = {}
    clashes = []
    for name in message_names():
        default = default_node_id(name)
        fid = frame_id(name, node_ids.get(default, default) if name != PC_HEARTBEAT else None)
        other = seen.get(fid & 0xFF)
        if other is not None and frozenset({name, other[0]}) not in SHARED_LOW_BYTE_PAIRS:
            clashes.append((other[0], other[1], name, fid))
        seen.setdefault(fid & 0xFF, (name, fid))
    return clashes


def frame_id(message_name: str, node_id: int | None = None) -> int:
    """11-bit frame id of ``message_name`` for a device at ``node_id``.

    Parameters
    ----------
    message_name : str
        A message of the DBC, e.g. ``"MotorStatus"``.
    node_id : int, optional
        Node id of the device (0..127); ``None`` for the DBC's default.

    Returns
    -------
    int
        ``function_code(message_name) + node_id``.

    Raises
    ------
    ProtocolError
        Unknown message, node id out of 0..127, or a frame id beyond 11 bits.
    """
    info = _info(message_name)
    if node_id is None:
        return info.message.frame_id
    if isinstance(node_id, bool) or not isinstance(node_id, int) or not 0 <= node_id <= MAX_NODE_ID:
        raise ProtocolError(f"node id must be an int in 0..{MAX_NODE_ID}, got {node_id!r}")
    fid = info.function_code + node_id
    if fid > MAX_STANDARD_ID:
        raise ProtocolError(f"frame id 0x{fid:X} of {message_name} at node {node_id} exceeds 11 bits")
    return fid


def cycle_time_s(message_name: str) -> float | None:
    """Nominal period of ``message_name`` from the DBC's ``GenMsgCycleTime``, s."""
    return _info(message_name).cycle_time_s


def signal_range(message_name: str, signal_name: str) -> tuple[float, float]:
    """Physical range ``(minimum, maximum)`` of a signal as the DBC gives it (signal units)."""
    ranges = _info(message_name).ranges
    if signal_name not in ranges:
        raise ProtocolError(f"message {message_name} has no signal {signal_name!r}")
    return ranges[signal_name]


def saturate(message_name: str, signal_name: str, value: float) -> float:
    """Clip ``value`` into the signal's DBC range (for senders of measured values).

    Infinite values become the nearer end of the range; NaN becomes 0 clipped into the range.
    """
    return clip_into(value, signal_range(message_name, signal_name))


def clip_into(value: float, bounds: tuple[float, float]) -> float:
    """:func:`saturate` with the signal's range ``bounds = (low, high)`` looked up beforehand
    (:func:`signal_range`, once at a sender's start-up): infinite values become the nearer end,
    NaN becomes 0 clipped into the range."""
    low, high = bounds
    if value != value:  # NaN
        return min(max(0.0, low), high)
    return min(max(float(value), low), high)


def encode(message_name: str, signals: Mapping[str, Any], arbitration_id: int | None = None) -> bytes:
    """Encode the signals of one frame, with its CRC.

    Parameters
    ----------
    message_name : str
        A message of the DBC.
    signals : mapping
        Every signal of the message, in physical units (enums as their ``str`` label or raw
        ``int``), except ``Crc``: it is computed (a ``Crc`` given is ignored).
    arbitration_id : int, optional
        Id the frame goes out with (the CRC covers its low byte); the DBC's frame id (default
        node id) by default.

    Returns
    -------
    bytes
        The frame's data (8 bytes, the CRC in byte 7).

    Raises
    ------
    ProtocolError
        Unknown message, a missing signal, an unknown label, or a value outside the DBC range.
    """
    info = _info(message_name)
    ranges = info.ranges
    values = {}
    padded = info.padded_ranges
    for name, value in signals.items():
        kind = type(value)
        if (kind is float or kind is int) and name in padded:  # the common case, checked cheaply
            low, high = padded[name]
            if low <= value <= high:  # also catches NaN
                values[name] = value
                continue
        if isinstance(value, str) or name == CRC_SIGNAL:
            values[name] = value
            continue
        bounds = ranges.get(name)
        if bounds is None:
            raise ProtocolError(f"cannot encode {message_name}: it has no signal {name!r}")
        low, high = bounds
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ProtocolError(f"cannot encode {message_name}: {name} = {value!r} is not a number")
        slack = _slack(low, high)
        if not low - slack <= value <= high + slack:  # also catches NaN
            raise ProtocolError(
                f"cannot encode {message_name}: {name} = {value!r} is outside [{bounds[0]:g}, {bounds[1]:g}]")
        # numpy scalars as Python numbers (cantools handles only those)
        values[name] = int(value) if isinstance(value, numbers.Integral) else float(value)
    values[CRC_SIGNAL] = 0
    try:
        # Ranges are checked above (cantools' strict check costs more than the encoding); the
        # compiled codec encodes as cantools' strict=False does (tests/drivers/test_codec.py)
        if info.codec is not None:
            data = bytearray(info.codec.encode(values))
        else:
            data = bytearray(info.message.encode(values, scaling=True, padding=False, strict=False))
    except (CodecError, cantools.database.EncodeError, KeyError, ValueError, TypeError, OverflowError) as e:
        raise ProtocolError(f"cannot encode {message_name} from {dict(signals)!r}: {e}") from e
    data[CRC_BYTE] = frame_crc(info.message.frame_id if arbitration_id is None else arbitration_id, data)
    return bytes(data)


def decode(
    message_name: str,
    data: bytes | bytearray,
    arbitration_id: int | None = None,
    verify_crc: bool = True,
) -> dict[str, float | int | str]:
    """Decode the data of one frame after checking its CRC.

    Parameters
    ----------
    message_name : str
        The message the frame carries (chosen by frame id and node id by the caller).
    data : bytes
        The frame's data; its length must be the DBC's.
    arbitration_id : int, optional
        Id the frame came with (the CRC covers its low byte); the DBC's frame id by default.
    verify_crc : bool
        ``False`` only for a caller that checked :func:`crc_ok` itself.

    Returns
    -------
    dict
        Signal name to value (``Crc`` excluded): ``float`` for scaled signals, ``int`` for
        ``Counter`` and ``FaultCode``, ``str`` label for other enumerated signals.

    Raises
    ------
    ProtocolError
        Wrong length, a CRC that does not match, or an enumerated signal whose raw value is not
        in the DBC's value table.
    """
    info = _info(message_name)
    message = info.message
    if len(data) != message.length:
        raise ProtocolError(f"{message_name} needs {message.length} data bytes, got {len(data)}")
    if verify_crc:
        fid = message.frame_id if arbitration_id is None else arbitration_id
        expected = frame_crc(fid, data)
        if data[CRC_BYTE] != expected:
            raise ProtocolError(f"{message_name} (0x{fid:03X}) {bytes(data).hex()}: CRC "
                                f"0x{data[CRC_BYTE]:02X}, expected 0x{expected:02X}")
    return decoder(message_name)(data)


@functools.lru_cache(maxsize=None)
def decoder(message_name: str) -> Callable[[bytes | bytearray], dict]:
    """:func:`decode` of one message without the CRC check (for a caller that checked
    :func:`crc_ok` itself), its message looked up once: ``decoder(name)(data)`` is
    ``decode(name, data, verify_crc=False)`` (the receive path of :class:`drivers.network.CanNetwork`).

    Raises
    ------
    ProtocolError
        Unknown message; the function raises as :func:`decode` does.
    """
    info = _info(message_name)
    message, codec = info.message, info.codec
    length = message.length
    unit_scale_signals, enum_signals = info.unit_scale_signals, info.enum_signals

    def decode_frame(data: bytes | bytearray) -> dict:
        if len(data) != length:
            raise ProtocolError(f"{message_name} needs {length} data bytes, got {len(data)}")
        try:
            if codec is not None:
                values = codec.decode(data)
            else:
                values = message.decode(bytes(data), decode_choices=False, scaling=True)
        except (CodecError, cantools.database.DecodeError, ValueError) as e:
            raise ProtocolError(f"cannot decode {message_name} from {bytes(data).hex()}: {e}") from e
        del values[CRC_SIGNAL]
        for name in unit_scale_signals:
            if name in values:  # multiplexed frames carry only the selected signals
                values[name] = float(values[name])
        for name, choices in enum_signals:
            raw = values[name]
            try:
                values[name] = choices[raw]
            except KeyError:
                raise ProtocolError(
                    f"{message_name}.{name} has raw value {raw}, not in {sorted(choices)}"
                ) from None
        return values

    return decode_frame


def make_frame(
    message_name: str, node_id: int | None, signals: Mapping[str, Any], timestamp_s: float = 0.0
) -> can.Message:
    """Encode ``signals`` into a python-can frame (11-bit id) for the device at ``node_id``.

    Parameters
    ----------
    message_name : str
        A message of the DBC.
    node_id : int or None
        Node id of the device; ``None`` for the DBC default.
    signals : mapping
        Every signal of the message, physical units (the ``Crc`` is computed for the id).
    timestamp_s : float
        Timestamp of the frame, s (kept by buses opened with ``preserve_timestamps=True``).

    Returns
    -------
    can.Message
    """
    fid = frame_id(message_name, node_id)
    return can.Message(
        timestamp=timestamp_s,
        arbitration_id=fid,
        is_extended_id=False,
        data=encode(message_name, signals, fid),
    )


class RollingCounter:
    """The 4-bit rolling counter a sender puts into successive frames (0, 1, ..., 15, 0, ...).

    Parameters
    ----------
    start : int
        Value of the first frame.
    """

    modulus = COUNTER_MODULUS

    def __init__(self, start: int = 0):
        self._value = int(start) % self.modulus

    @property
    def value(self) -> int:
        """The value the next frame will carry."""
        return self._value

    def next(self) -> int:
        """Return the value for the next frame and advance."""
        value = self._value
        self._value = (value + 1) % self.modulus
        return value

    @classmethod
    def missed(cls, previous: int, current: int) -> int:
        """Frames missing between two received counters (0 for a successor, 15 for a repeat)."""
        return (int(current) - int(previous) - 1) % cls.modulus


class CounterMonitor:
    """The receiver's check of a rolling counter.

    Attributes
    ----------
    gap_count : int
        Frames whose counter was not the successor of the previous one (repeats included).
    repeat_count : int
        Frames repeating the previous counter.
    missed_count : int
        Frames presumed lost (sum of the gaps, repeats excluded).
    """

    def __init__(self):
        self.previous: int | None = None
        self.gap_count = 0
        self.repeat_count = 0
        self.missed_count = 0

    def check(self, counter: int) -> bool:
        """Record a received counter; return whether it is new (not a repeat of the previous)."""
        previous = self.previous
        self.previous = counter
        if previous is None:
            return True
        if counter == previous:
            self.gap_count += 1
            self.repeat_count += 1
            return False
        missed = RollingCounter.missed(previous, counter)
        if missed:
            self.gap_count += 1
            self.missed_count += missed
        return True
