"""Driver of the road motor over CANopen: the stock SmartMotor SM3440D (49:1 gearhead) as a CiA 402
servo drive in profile torque mode, the rig PC its CANopen master (docs/can-protocol.md,
"CANopen road motor").

The master is the ``canopen`` library's :class:`canopen.RemoteNode` on a :class:`canopen.Network`
that is never ``connect()``-ed: no ``can.Notifier`` thread, no periodic-send threads. The rig's
:class:`~drivers.network.CanNetwork` owns the bus; it hands this node's EMCY, SDO responses and
heartbeats to ``Network.notify`` from its own :meth:`poll`, and the library's sends go out
through :meth:`CanNetwork.send_raw` (so they are logged in ``/can/frames``). The library is the
CiA 301 stack of the start-up (NMT, SDO, the PDO mapping written by its ``PdoMap.save``); the
per-tick frames take a fast path of ours: the mapping it configured is compiled to one
:class:`PdoLayout` per PDO, the TPDOs come straight from :class:`CanNetwork` to
:meth:`CanopenMotorDriver._on_tpdo1` / ``_on_tpdo2``, and SYNC, the RPDO and the master's
heartbeat are sent from the engine's per-tick motor command
(:meth:`CanopenMotorDriver.command_torque` / :meth:`disable` / :meth:`enable`): the whole
exchange happens at the ticks, deterministic on the simulated backend.

The library's SDO client blocks waiting for a response; here it waits by *pumping*: the
``service`` callable the backend gives (on the simulated backend: the simulated drive handles
its received frames at the current virtual time; on hardware: a short sleep), then a poll of the
bus, until the response is there or the SDO timeout has passed.

Same interface as :class:`drivers.motor.RoadMotorDriver` (``status``, ``measure_into``,
``status_record``, ``enable``, ``disable``, ``command_torque``, ``resend``, freshness and fault
checks), so the engine and the supervisor do not care which protocol the motor speaks. Vendor
errors are translated here: ``canopen.SdoCommunicationError`` (no answer) ->
:class:`~drivers.errors.DeviceStaleError`, ``canopen.SdoAbortedError`` (the drive refused) ->
:class:`~drivers.errors.ProtocolError`, ``can.CanError`` -> :class:`~drivers.errors.CanBusError`,
an EDS that does not parse -> :class:`~drivers.errors.ProtocolError`.
"""

from __future__ import annotations

import functools
import importlib.resources
import math
import struct
import time
from operator import itemgetter
from pathlib import Path
from typing import Callable

import can

from drivers.errors import CanBusError, DeviceFaultError, DeviceStaleError, ProtocolError
from drivers.motor import NEWS_ANGLE_RAD, MotorStatus, RoadMotorDriver
from drivers.network import CanNetwork, RawFrame, StatusDevice, frozen_status
from drivers.protocol import FaultCode, fault_name

#: The EDS shipped in this package (``drivers/smartmotor_cia402.eds``).
DEFAULT_EDS = "smartmotor_cia402.eds"
#: Node id of the rig PC as CANopen master (its heartbeat goes out on 0x700 + this id; 0 is the
#: rig DBC's PC heartbeat 0x700, which the control strut listens to).
MASTER_NODE_ID = 0x7F

# -- CiA 301 -------------------------------------------------------------------------------
COB_NMT, COB_SYNC = 0x000, 0x080
COB_EMCY, COB_TPDO1, COB_TPDO2, COB_RPDO1 = 0x080, 0x180, 0x280, 0x200
COB_SDO_TX, COB_SDO_RX, COB_HEARTBEAT = 0x580, 0x600, 0x700
NMT_START, NMT_RESET_COMMUNICATION = 0x01, 0x82
#: 0x1000 device type, low 16 bits: the device profile (402: drives and motion control).
CIA402_PROFILE = 402

# -- CiA 402 -------------------------------------------------------------------------------
CW_DISABLE_VOLTAGE, CW_QUICK_STOP, CW_SHUTDOWN = 0x0000, 0x0002, 0x0006
CW_SWITCH_ON, CW_ENABLE_OPERATION, CW_FAULT_RESET = 0x0007, 0x000F, 0x0080
MODE_PROFILE_TORQUE = 4
#: 0x605A = 2: slow down on the quick-stop ramp, then switch on disabled.
QUICK_STOP_OPTION = 2
#: The PDO mapping written at start-up (docs/can-protocol.md, *COB-IDs*): RPDO1 controlword and
#: target torque (4 bytes, acted on at every SYNC, sent on change and every ``rpdo_refresh_s``); TPDO1 statusword, position actual and current actual
#: (8 bytes, every SYNC: what the supervisor and the freshness need each tick); TPDO2 velocity
#: actual, torque actual and mode display (7 bytes, every ``tpdo2_every_n_sync``-th SYNC).
RPDO1_OBJECTS = (0x6040, 0x6071)
TPDO1_OBJECTS = (0x6041, 0x6064, 0x6078)
TPDO2_OBJECTS = (0x606C, 0x6077, 0x6061)
#: Default transmission type of TPDO2 (CiA 301: synchronous, every Nth SYNC): 10 ms at 1 kHz.
TPDO2_EVERY_N_SYNC = 10
#: A changed RPDO goes out on this many ticks in a row (one lost frame does not hold the old
#: command until the next refresh); an unchanged one only every ``rpdo_refresh_s``.
RPDO_SENDS_PER_CHANGE = 3
#: Default RPDO refresh, in command timeouts (the drive's RPDO deadline 0x1400 sub 5): 5 a deadline.
RPDO_REFRESH_PER_TIMEOUT = 0.2

#: Statusword -> CiA 402 state: (mask, value, state), first match wins.
_STATUSWORD_STATES = (
    (0x4F, 0x00, "NOT READY TO SWITCH ON"),
    (0x4F, 0x40, "SWITCH ON DISABLED"),
    (0x6F, 0x21, "READY TO SWITCH ON"),
    (0x6F, 0x23, "SWITCHED ON"),
    (0x6F, 0x27, "OPERATION ENABLED"),
    (0x6F, 0x07, "QUICK STOP ACTIVE"),
    (0x4F, 0x0F, "FAULT REACTION ACTIVE"),
    (0x4F, 0x08, "FAULT"),
)
FAULT_STATES = ("FAULT REACTION ACTIVE", "FAULT")

#: EMCY error codes (CiA 301 / CiA 402) -> the rig's fault codes; 0xFF00..0xFFFF (device
#: specific) carry a rig fault code in the low byte; any other code is ``drive_fault``.
EMCY_FAULT_CODES = {
    0x8130: FaultCode.HEARTBEAT_LOST,   # life guard / heartbeat error
    0x8250: FaultCode.COMMAND_TIMEOUT,  # RPDO timeout
    0x2310: FaultCode.DRIVE_FAULT,      # continuous over-current
}


def cia402_state(statusword: int) -> str:
    """The CiA 402 state a statusword (0x6041) reports, e.g. ``"OPERATION ENABLED"``."""
    for mask, value, state in _STATUSWORD_STATES:
        if statusword & mask == value:
            return state
    return "UNKNOWN"


#: :func:`cia402_state` of the statuswords seen (a statusword takes few values: one lookup a TPDO)
_cached_cia402_state = functools.lru_cache(maxsize=256)(cia402_state)


def emcy_fault_code(error_code: int) -> int:
    """The rig fault code (:class:`~drivers.protocol.FaultCode`) of an EMCY error code (0: an
    error reset)."""
    if error_code == 0:
        return 0
    if error_code & 0xFF00 == 0xFF00:
        return error_code & 0xFF or int(FaultCode.DRIVE_FAULT)
    return int(EMCY_FAULT_CODES.get(error_code, FaultCode.DRIVE_FAULT))


def default_eds_path() -> Path:
    """Path of the EDS shipped in ``drivers/``."""
    return Path(str(importlib.resources.files("drivers").joinpath(DEFAULT_EDS)))


def load_object_dictionary(eds_path: str | Path | None, node_id: int):
    """The drive's object dictionary from an EDS (the shipped one by default).

    Raises
    ------
    ProtocolError
        The file is missing or does not parse as an EDS.
    """
    path = Path(eds_path) if eds_path is not None else default_eds_path()
    try:
        return _canopen().import_od(str(path), node_id)
    except Exception as e:  # noqa: BLE001 - the library raises anything from configparser to KeyError
        raise ProtocolError(f"cannot load the EDS {path}: {type(e).__name__}: {e}") from e


class PdoLayout:
    """A PDO mapping compiled to one :class:`struct.Struct`: the per-tick fast path.

    Built once, from the :class:`canopen.pdo.PdoMap` the master configured over SDO at start-up
    (its variables, offsets and lengths: the mapping the drive holds), so that each tick packs an
    RPDO or unpacks a TPDO with one ``struct`` call instead of the library's per-variable
    ``PdoVariable`` machinery. Gives the same bytes and values as the library's own encoding and
    decoding of the map (tests/drivers/test_canopen_pdo_layout.py).

    Parameters
    ----------
    pdo_map : canopen.pdo.PdoMap
        A configured map: byte-aligned entries of whole integer objects (8, 16, 32 or 64 bits).

    Attributes
    ----------
    keys : tuple of (int, int)
        ``(index, subindex)`` of each mapped object, in frame order.
    size : int
        Bytes of the PDO's data.

    Raises
    ------
    ProtocolError
        An entry that is not byte-aligned, not a whole object, or of a type without a fixed
        ``struct`` layout (the rig's mapping never has one).
    """

    def __init__(self, pdo_map):
        formats, keys, offset_bits = [], [], 0
        for var in pdo_map.map:
            od_var = var.od
            layout = od_var.STRUCT_TYPES.get(od_var.data_type)
            fmt = getattr(layout, "format", "")
            if (var.offset != offset_bits or var.length % 8 or not isinstance(layout, struct.Struct)
                    or layout.size * 8 != var.length or fmt.lstrip("<") in ("?", "f", "d")):
                raise ProtocolError(
                    f"PDO {pdo_map.name}: 0x{var.index:04X} sub {var.subindex} ({var.length} bits at bit "
                    f"{var.offset}) is not a byte-aligned whole integer object")
            formats.append(fmt.lstrip("<"))
            keys.append((var.index, var.subindex))
            offset_bits += var.length
        self.struct = struct.Struct("<" + "".join(formats))
        self.keys = tuple(keys)
        self.size = self.struct.size
        self.cob_id = int(pdo_map.cob_id)

    def getter(self, *keys: tuple[int, int]) -> Callable[[tuple], tuple]:
        """A callable taking :meth:`unpack`'s tuple to the values of ``keys`` (in that order).

        Raises
        ------
        ProtocolError
            A key that is not mapped.
        """
        missing = [k for k in keys if k not in self.keys]
        if missing:
            raise ProtocolError(f"PDO 0x{self.cob_id:03X} does not map {', '.join(f'0x{i:04X}' for i, _ in missing)}")
        positions = [self.keys.index(k) for k in keys]
        if len(positions) == 1:
            position = positions[0]
            return lambda values: (values[position],)
        return itemgetter(*positions)

    def pack(self, *values: int) -> bytes:
        """The PDO data of ``values`` (one per mapped object, in :attr:`keys` order)."""
        return self.struct.pack(*values)

    def unpack(self, data: bytes) -> tuple | None:
        """The values of a received PDO (``None`` for one shorter than the mapping: CiA 301 says
        such a PDO is not processed; extra bytes are ignored, as the library does)."""
        if len(data) < self.size:
            return None
        return self.struct.unpack_from(data)


class _RawBus:
    """The :class:`canopen.Network`'s bus: sends go through :meth:`CanNetwork.send_raw`."""

    def __init__(self, network: CanNetwork):
        self._network = network
        self.channel_info = "rig CanNetwork"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._network.send_raw(msg.arbitration_id, bytes(msg.data))


def _canopen():
    """The ``canopen`` library, imported on first use (lazily: it costs about 0.2 s to import,
    and ``rig --help``, ``rig-dbc`` runs and the analysis never need it)."""
    import canopen  # lazy: see the docstring

    return canopen


@functools.lru_cache(maxsize=1)
def _pumped_sdo_client():
    """The library's SDO client, waiting for a response by pumping the bus (no Notifier)."""
    canopen = _canopen()

    class PumpedSdoClient(canopen.sdo.SdoClient):
        pump: Callable[[], None]
        wait_clock: Callable[[], float] = staticmethod(time.monotonic)

        def read_response(self):
            end = self.wait_clock() + self.RESPONSE_TIMEOUT
            while self.responses.empty():
                self.pump()
                if self.wait_clock() > end and self.responses.empty():
                    raise canopen.SdoCommunicationError("No SDO response received")
            return super().read_response()

    return PumpedSdoClient


class CanopenMotorDriver:
    """The road motor as a CANopen CiA 402 drive, seen from the rig PC (the master).

    Parameters
    ----------
    network : CanNetwork
        The rig PC's network; the driver routes this node's COB-IDs there.
    node_id : int
        CANopen node id of the drive (1..127).
    eds_path : str or Path, optional
        The drive's EDS (default: ``drivers/smartmotor_cia402.eds``).
    gear_ratio : float
        Motor revolutions per crank revolution (49 for the 49:1 gearhead).
    encoder_counts_per_rev : int
        Position counts (0x6064) per motor revolution; velocity 0x606C is in counts/s.
    status_timeout_s : float
        TPDO age beyond which the motor is stale, s.
    command_timeout_s : float
        RPDO deadline the drive watches (0x1400 sub 5, ms), s.
    heartbeat_period_s : float
        The drive's heartbeat period (0x1017), s; the master's own heartbeat has the same period.
    heartbeat_timeout_s : float, optional
        Master's consumer time for the drive's heartbeat and the drive's for the master's (0x1016),
        s (default 3.5 periods).
    sync_period_s : float
        SYNC period (0x1006), s: the engine's control period (one SYNC per motor command).
    max_torque_nm : float, optional
        Written to the drive's max torque 0x6072 at start-up (per mille of 0x6076), so the
        drive itself never applies more, whatever command reaches it (the rig's
        ``devices.road_motor.max_torque_nm``); ``None`` leaves the drive's value.
    reset_faults : bool
        Send a CiA 402 fault reset at start-up if the drive is in FAULT (the operator's
        ``rig run --reset-faults``); otherwise :meth:`start` refuses a faulted drive.
    service : callable, optional
        Lets the peer on the bus act while the master waits (SDO, boot-up): the simulated drive's
        frame handling on the simulated backend; default a 0.2 ms sleep (hardware).
    sdo_timeout_s, boot_timeout_s : float
        How long the master waits for an SDO response / the boot-up message, s, on ``wait_clock``.
    wait_clock : callable, optional
        The clock (s) those waits are measured on: real time by default (``time.monotonic``, the
        hardware); the simulated backend gives a set-up clock that each ``service`` call advances,
        so a silent simulated drive costs a few thousand pumps, not 2 s of real time.
    rpdo_refresh_s : float, optional
        RPDO1 goes out when its data change (on :data:`RPDO_SENDS_PER_CHANGE` ticks in a row),
        else at least every this long (default a fifth of ``command_timeout_s``: 10 ms); the drive
        keeps a synchronous RPDO's last values and acts on them at each SYNC (CiA 301). Give the
        SYNC period to send it every tick.
    tpdo2_every_n_sync : int
        TPDO2's transmission type (velocity, torque actual, mode display): sent on every Nth
        SYNC (1..240); its status allowance is three of its periods (docs/can-protocol.md).

    Attributes
    ----------
    mode : str
        ``"torque"`` while enabled, else ``"disabled"``.
    torque_nm : float
        Last motor shaft torque set point, N m.
    cia402_state : str
        The drive's CiA 402 state from the latest statusword.
    identity : dict
        0x1018 read at start-up: ``vendor_id``, ``product_code``, ``revision``, ``serial``.
    emcy_count : int
        EMCY messages received (error resets included).
    rpdo_skipped : int
        Ticks whose RPDO1 was not sent (unchanged and refreshed less than ``rpdo_refresh_s`` ago).
    """

    measurement_names = RoadMotorDriver.measurement_names
    #: What a status is made of, as ``rig check`` names it (the DBC drivers name their message).
    status_message = "TPDO1+TPDO2"

    def __init__(self, network: CanNetwork, node_id: int = 1, *, eds_path: str | Path | None = None,
                 gear_ratio: float = 49.0, encoder_counts_per_rev: int = 4000,
                 status_timeout_s: float = 0.006, command_timeout_s: float = 0.05,
                 heartbeat_period_s: float = 0.1, heartbeat_timeout_s: float | None = None,
                 sync_period_s: float = 0.001, max_torque_nm: float | None = None, reset_faults: bool = False,
                 service: Callable[[], None] | None = None, sdo_timeout_s: float = 0.3,
                 boot_timeout_s: float = 2.0, wait_clock: Callable[[], float] | None = None,
                 tpdo2_every_n_sync: int = TPDO2_EVERY_N_SYNC, rpdo_refresh_s: float | None = None):
        if isinstance(node_id, bool) or not isinstance(node_id, int) or not 1 <= node_id <= 127:
            raise ProtocolError(f"CANopen node id must be an int in 1..127, got {node_id!r}")
        for name, value in (("gear_ratio", gear_ratio), ("encoder_counts_per_rev", encoder_counts_per_rev),
                            ("status_timeout_s", status_timeout_s), ("command_timeout_s", command_timeout_s),
                            ("heartbeat_period_s", heartbeat_period_s), ("sync_period_s", sync_period_s)):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        self.network = network
        self.node_id = node_id
        self.status_timeout_s = float(status_timeout_s)
        self.command_timeout_s = float(command_timeout_s)
        self.heartbeat_period_s = float(heartbeat_period_s)
        self.heartbeat_timeout_s = float(heartbeat_timeout_s if heartbeat_timeout_s is not None
                                         else 3.5 * heartbeat_period_s)
        self.sync_period_s = float(sync_period_s)
        if max_torque_nm is not None and not max_torque_nm > 0:
            raise ValueError(f"max_torque_nm must be > 0, got {max_torque_nm!r}")
        self.max_torque_nm = None if max_torque_nm is None else float(max_torque_nm)
        self.reset_faults = bool(reset_faults)
        if isinstance(tpdo2_every_n_sync, bool) or not isinstance(tpdo2_every_n_sync, int) \
                or not 1 <= tpdo2_every_n_sync <= 240:
            raise ValueError(f"tpdo2_every_n_sync must be an int in 1..240, got {tpdo2_every_n_sync!r}")
        self.tpdo2_every_n_sync = tpdo2_every_n_sync
        #: TPDO2 may be this much older than a TPDO1 and the status still fresh: three TPDO2
        #: periods in all (its own "three status periods"), less the status timeout, s
        self._tpdo2_allowance_s = max(0.0, 3 * tpdo2_every_n_sync * self.sync_period_s - self.status_timeout_s)
        self.wait_clock = wait_clock if wait_clock is not None else time.monotonic
        self.rpdo_refresh_s = float(rpdo_refresh_s if rpdo_refresh_s is not None
                                    else RPDO_REFRESH_PER_TIMEOUT * self.command_timeout_s)
        if not 0 < self.rpdo_refresh_s < self.command_timeout_s:
            raise ValueError(f"rpdo_refresh_s must be in (0, command_timeout_s), got {rpdo_refresh_s!r}")
        self.sdo_timeout_s = float(sdo_timeout_s)
        self.boot_timeout_s = float(boot_timeout_s)
        self._service = service if service is not None else (lambda: time.sleep(0.0002))
        self._counts_per_crank_rev = int(round(encoder_counts_per_rev * gear_ratio))
        self._rad_per_count = 2.0 * math.pi / self._counts_per_crank_rev
        self.od = load_object_dictionary(eds_path, node_id)
        canopen = _canopen()
        self.co_network = canopen.Network(_RawBus(network))
        self.node = canopen.RemoteNode(node_id, self.od)
        self.co_network.add_node(self.node)
        self.node.sdo.__class__ = _pumped_sdo_client()  # waits by pumping the bus (module docstring)
        self.node.sdo.pump = self._pump
        self.node.sdo.wait_clock = self.wait_clock
        self.node.sdo.RESPONSE_TIMEOUT = self.sdo_timeout_s
        self.node.emcy.add_callback(self._on_emcy)
        self.node.nmt.add_heartbeat_callback(self._on_heartbeat)
        for base in (COB_EMCY, COB_SDO_TX, COB_HEARTBEAT):  # rare: through the library
            network.register_raw(base + node_id, self._on_frame)
        network.register_raw(COB_TPDO1 + node_id, self._on_tpdo1)  # every tick: the fast path
        network.register_raw(COB_TPDO2 + node_id, self._on_tpdo2)
        self.enabled = False
        self.mode = "disabled"
        self.torque_nm = 0.0
        self.speed_rad_s = 0.0
        self.cia402_state = "NOT READY TO SWITCH ON"
        self.identity: dict[str, int] = {}
        self.rated_torque_nm = math.nan
        self.rated_current_a = math.nan
        self.emcy_count = 0
        self.last_emcy_code = 0
        self.status_count = 0
        self.counter_gap_count = 0  # CANopen PDOs carry no rolling counter
        self.uninformative_count = 0
        self.malformed_count = 0
        self._status: MotorStatus | None = None
        self._status_due = False  # a TPDO arrived since self._status was made
        self._rpdo1: PdoLayout | None = None
        self._tpdo1: PdoLayout | None = None
        self._tpdo2: PdoLayout | None = None
        self._tpdo1_values = self._tpdo2_values = None
        self._tpdo1_s: float | None = None  # poll time of the latest informative TPDO1, s
        self._first_tpdo1_s: float | None = None  # poll time of the first TPDO1, s
        self._tpdo2_s: float | None = None  # poll time of the latest TPDO2, s
        # since the TPDO1 whose position last changed: the latest TPDO2 velocity (counts/s) and
        # its poll time (s), the movement the earlier TPDO2s' velocities add up to (counts), and
        # whether that movement has exceeded NEWS_ANGLE_RAD (latched until the position changes)
        self._velocity_since_motion: int | None = None
        self._velocity_s = 0.0
        self._expected_counts = 0.0
        self._moved_unseen = False
        self._statusword = 0
        self._torque_permille = 0
        self._current_permille = 0
        self._position_counts: int | None = None
        self._crank_counts = 0
        self._velocity_counts_s = 0
        self._fault_code = 0
        self._boot_seen = False
        self._last_heartbeat_s: float | None = None
        self._heartbeat_lost = False
        self._next_master_heartbeat_s: float | None = None
        self._rpdo_data: bytes | None = None  # the latest RPDO1 data sent
        self._rpdo_sent_s: float | None = None  # when it was sent, s
        self._rpdo_sends_left = 0  # sends of a changed RPDO still to go
        self.rpdo_skipped = 0  # ticks whose RPDO was not due (unchanged, refreshed recently)
        self._started = False

    # -- receive ------------------------------------------------------------------------------
    def _on_frame(self, can_id: int, data: bytes, received_s: float) -> None:
        self.co_network.notify(can_id, data, received_s)

    def _pump(self) -> None:
        self._service()
        self.network.poll()

    def _on_heartbeat(self, state: int) -> None:
        self._last_heartbeat_s = self.node.nmt.timestamp
        if state == 0:
            self._boot_seen = True

    def _on_emcy(self, entry) -> None:
        self.emcy_count += 1
        self.last_emcy_code = int(entry.code)
        self._fault_code = emcy_fault_code(entry.code)

    def _on_tpdo1(self, can_id: int, data: bytes, received_s: float) -> None:
        """TPDO1 (statusword, position and current actual) by :attr:`_tpdo1`'s compiled layout:
        the crank angle followed across the int32 wrap; freshness as the DBC devices'
        (:class:`~drivers.network.StatusDevice`): a position that repeats once the velocities
        received *since it last changed* (TPDO2) say the crank has moved more than
        ``NEWS_ANGLE_RAD`` carries no news, until the position changes. The expected movement is
        the integral of the velocity over those reports, each held from its own receipt to the
        next (sum of v_i * dt_i, counts): the time before the first such report, when the
        velocity is unknown, counts for nothing (a crank that starts slowly after a long rest is
        not judged by its rest), and a velocity that jitters about zero at rest sums to about
        zero. (Only a velocity newer than the position's change counts: TPDO2 comes every Nth
        SYNC, so an older one may be from before a stop.)"""
        values = self._tpdo1.unpack(data) if self._tpdo1 is not None else None
        if values is None:
            self.malformed_count += 1
            return
        self._statusword, raw, self._current_permille = self._tpdo1_values(values)
        self.cia402_state = _cached_cia402_state(self._statusword)
        per_rev = self._counts_per_crank_rev
        if self._position_counts is None:
            self._crank_counts = raw % per_rev
            self._first_tpdo1_s = received_s
        else:  # int32 wraps: follow the difference
            delta = ((raw - self._position_counts + (1 << 31)) % (1 << 32)) - (1 << 31)
            self._crank_counts = (self._crank_counts + delta) % per_rev
        if raw != self._position_counts:
            self._forget_motion()
        self._position_counts = raw
        velocity = self._velocity_since_motion
        if velocity is not None and not self._moved_unseen:
            expected_counts = self._expected_counts + velocity * (received_s - self._velocity_s)
            self._moved_unseen = abs(expected_counts) * self._rad_per_count > NEWS_ANGLE_RAD
        if self._tpdo1_s is None or not self._moved_unseen:
            self._tpdo1_s = received_s
        else:
            self.uninformative_count += 1
        self.status_count += 1
        self._status_due = True

    def _forget_motion(self) -> None:
        """Start the expected movement afresh (the position changed, or the clock restarted)."""
        self._velocity_since_motion, self._expected_counts, self._moved_unseen = None, 0.0, False

    def _on_tpdo2(self, can_id: int, data: bytes, received_s: float) -> None:
        """TPDO2 (velocity and torque actual, mode display), every Nth SYNC."""
        values = self._tpdo2.unpack(data) if self._tpdo2 is not None else None
        if values is None:
            self.malformed_count += 1
            return
        self._velocity_counts_s, self._torque_permille = self._tpdo2_values(values)
        if self._velocity_since_motion is not None:  # the previous velocity held until now
            self._expected_counts += self._velocity_since_motion * (received_s - self._velocity_s)
        self._velocity_since_motion, self._velocity_s = self._velocity_counts_s, received_s
        self._tpdo2_s = received_s
        self._status_due = True

    def _make_status(self) -> MotorStatus:
        """The status of the latest TPDOs; its ``received_s`` is the latest informative TPDO1's,
        unless the latest TPDO2 (or, before the first, the first TPDO1) is older than three
        TPDO2 periods less the status timeout: then that time plus the allowance (TPDO1 or its
        news missing, or TPDO2 missing, and the status ages)."""
        state402 = self.cia402_state
        if (not self._heartbeat_lost and self._last_heartbeat_s is not None  # heartbeat_age_s written out
                and self.network.clock() - self._last_heartbeat_s > self.heartbeat_timeout_s + 1e-9):
            self._heartbeat_lost = True  # judged with each new status (no TPDO: stale anyway)
        if state402 in FAULT_STATES:
            state, code = "fault", self._fault_code or int(FaultCode.DRIVE_FAULT)
        elif self._heartbeat_lost:
            state, code = "fault", int(FaultCode.HEARTBEAT_LOST)
        else:
            state, code = ("enabled_torque" if state402 == "OPERATION ENABLED" else "disabled"), 0
        tpdo2_s = self._tpdo2_s if self._tpdo2_s is not None else self._first_tpdo1_s
        tpdo1_s = self._tpdo1_s
        if tpdo2_s is None:
            received_s = tpdo1_s
        else:
            received_s = tpdo2_s + self._tpdo2_allowance_s
            if tpdo1_s is not None and tpdo1_s <= received_s:  # min() of the two: the first of equals
                received_s = tpdo1_s
        # made as MotorStatus(...) makes it, without its __init__'s object.__setattr__ per field
        return frozen_status(MotorStatus, {
            "crank_angle_rad": self._crank_counts * self._rad_per_count,
            "crank_speed_rad_s": self._velocity_counts_s * self._rad_per_count,
            "current_a": self._current_permille * self.rated_current_a / 1000.0,
            "state": state, "fault_code": code, "counter": (self.status_count - 1) % 16, "received_s": received_s})

    # -- the status, as RoadMotorDriver's -----------------------------------------------------
    @property
    def status(self) -> MotorStatus | None:
        """Latest status (``None`` before the first TPDO), made once from the TPDOs received since
        the last; a heartbeat older than its timeout at a new TPDO shows as state ``fault``,
        fault ``heartbeat_lost``."""
        if self._status_due:
            self._status_due = False
            self._status = self._make_status()
        return self._status

    @status.setter
    def status(self, value) -> None:
        """``None`` forgets the status and the heartbeat times too (the hardware backend does
        this when the run's clock restarts at tick 0: the times of the set-up are of another
        time base)."""
        self._status = value
        self._status_due = False
        if value is None:
            self._tpdo1_s = self._first_tpdo1_s = self._tpdo2_s = None
            self._forget_motion()
            self._last_heartbeat_s = None
            self._next_master_heartbeat_s = None
            self._rpdo_sent_s = None  # the next command goes out whatever it is

    # freshness and fault checks as every device's (the status property above feeds them)
    status_age_s = StatusDevice.status_age_s
    is_fresh = StatusDevice.is_fresh
    require_fresh = StatusDevice.require_fresh
    check_fault = StatusDevice.check_fault
    measure_into = RoadMotorDriver.measure_into
    status_record = RoadMotorDriver.status_record

    # -- for rig check --------------------------------------------------------------------------
    def nmt_state(self) -> str:
        """The drive's NMT state from its latest heartbeat or boot-up (``"PRE-OPERATIONAL"``,
        ``"OPERATIONAL"``, ``"STOPPED"``, ...)."""
        return self.node.nmt.state

    def heartbeat_age_s(self, now_s: float) -> float:
        """Age of the drive's latest heartbeat at ``now_s`` (s on the network's clock), s;
        ``inf`` before the first."""
        return math.inf if self._last_heartbeat_s is None else now_s - self._last_heartbeat_s

    def read_identity(self) -> dict[str, int]:
        """Read the identity object 0x1018 by SDO: ``vendor_id``, ``product_code``, ``revision``,
        ``serial`` (also kept in :attr:`identity`).

        Raises
        ------
        DeviceStaleError
            The drive does not answer.
        ProtocolError
            The drive refuses the read.
        """
        keys = ("vendor_id", "product_code", "revision", "serial")
        self.identity = {k: int(self._sdo_read(0x1018, i)) for i, k in enumerate(keys, start=1)}
        return dict(self.identity)

    # -- SDO with translated errors ---------------------------------------------------------------
    def _sdo_call(self, what: str, call):
        canopen = _canopen()
        try:
            return call()
        except canopen.SdoAbortedError as e:
            raise ProtocolError(f"CANopen road motor node {self.node_id} refused {what}: {e}") from e
        except canopen.SdoCommunicationError as e:
            raise DeviceStaleError(f"CANopen road motor node {self.node_id} did not answer {what} "
                                   f"within {self.sdo_timeout_s:g} s: {e}") from e
        except can.CanError as e:
            raise CanBusError(f"CANopen road motor node {self.node_id}: {what}: {e}") from e

    def _sdo_read(self, index: int, subindex: int = 0):
        obj = self.node.sdo[index] if subindex == 0 and not self._has_subs(index) else self.node.sdo[index][subindex]
        return self._sdo_call(f"the SDO read of 0x{index:04X} sub {subindex}", lambda: obj.raw)

    def _sdo_write(self, index: int, value: int, subindex: int = 0) -> None:
        obj = self.node.sdo[index] if subindex == 0 and not self._has_subs(index) else self.node.sdo[index][subindex]

        def write():
            obj.raw = value
        self._sdo_call(f"the SDO write of 0x{index:04X} sub {subindex} = {value}", write)

    def _has_subs(self, index: int) -> bool:
        return not isinstance(self.od[index], _canopen().objectdictionary.ODVariable)

    # -- start-up -----------------------------------------------------------------------------------
    def start(self) -> None:
        """Boot-up, configuration and the CiA 402 state machine up to READY TO SWITCH ON.

        NMT reset communication and the boot-up; the device type (0x1000) must be a CiA 402
        drive; identity 0x1018 and the rated torque/current (0x6076, 0x6075) read; the PDO
        mapping written by SDO (RPDO1: controlword, target torque; TPDO1: statusword, position
        and current actual, every SYNC; TPDO2: velocity and torque actual, mode display, every
        ``tpdo2_every_n_sync``-th SYNC); the RPDO deadline, heartbeat producer 0x1017 and consumer 0x1016, SYNC period
        0x1006, quick stop option 0x605A = 2, max torque 0x6072 (``max_torque_nm``), modes of
        operation 0x6060 = 4 (profile torque);
        NMT start; a FAULT is reset only with ``reset_faults``; then shutdown (controlword 6).

        Raises
        ------
        DeviceStaleError
            No boot-up, or an SDO is not answered.
        ProtocolError
            Not a CiA 402 drive, an EDS/mapping the drive refuses.
        DeviceFaultError
            The drive is in FAULT and ``reset_faults`` was not given (or the reset did not
            clear it).
        """
        n = self.node_id
        self._boot_seen = False
        self.node.nmt.send_command(NMT_RESET_COMMUNICATION)
        self._send_master_heartbeat(self.network.clock())
        end = self.wait_clock() + self.boot_timeout_s
        while not self._boot_seen:
            self._pump()
            if self.wait_clock() > end and not self._boot_seen:
                raise DeviceStaleError(
                    f"CANopen road motor node {n} sent no boot-up within {self.boot_timeout_s:g} s of an "
                    "NMT reset (powered? node id and bit rate right? terminated bus?)")
        device_type = int(self._sdo_read(0x1000))
        if device_type & 0xFFFF != CIA402_PROFILE:
            raise ProtocolError(f"CANopen node {n} has device type 0x{device_type:08X}, not a CiA 402 drive")
        self.read_identity()
        self.rated_torque_nm = int(self._sdo_read(0x6076)) / 1000.0
        self.rated_current_a = int(self._sdo_read(0x6075)) / 1000.0
        if not self.rated_torque_nm > 0:
            raise ProtocolError(f"CANopen road motor node {n} reports motor rated torque 0x6076 = 0")
        self._configure_pdos()
        self._sdo_write(0x1006, int(round(self.sync_period_s * 1e6)))
        self._sdo_write(0x1017, int(round(self.heartbeat_period_s * 1000)))
        self._sdo_write(0x1016, (MASTER_NODE_ID << 16) | int(round(self.heartbeat_timeout_s * 1000)), 1)
        self._sdo_write(0x605A, QUICK_STOP_OPTION)
        if self.max_torque_nm is not None:  # the drive's own limit: a command beyond it is not applied
            self._sdo_write(0x6072, min(0xFFFF, int(self.max_torque_nm / self.rated_torque_nm * 1000.0)))
        self._sdo_write(0x6060, MODE_PROFILE_TORQUE)
        self.node.nmt.send_command(NMT_START)
        self._bring_to_ready()
        self._started = True

    def _configure_pdos(self) -> None:
        n = self.node_id
        rpdo, tpdo = self.node.rpdo, self.node.tpdo
        self._sdo_call("the PDO set-up", lambda: (rpdo.read(from_od=True), tpdo.read(from_od=True)))
        layout = ((rpdo[1], COB_RPDO1, RPDO1_OBJECTS, 1),
                  (tpdo[1], COB_TPDO1, TPDO1_OBJECTS, 1),
                  (tpdo[2], COB_TPDO2, TPDO2_OBJECTS, self.tpdo2_every_n_sync))
        for pdo_map, base, indices, trans_type in layout:
            pdo_map.clear()
            for index in indices:
                pdo_map.add_variable(index)
            pdo_map.cob_id = base + n
            pdo_map.trans_type = trans_type  # synchronous: on every (Nth) SYNC
            pdo_map.enabled = True
        rpdo[1].event_timer = int(round(self.command_timeout_s * 1000))  # RPDO deadline monitoring
        rpdo[2].enabled = False
        self._sdo_call("the PDO mapping", lambda: (rpdo.save(), tpdo.save()))
        # the per-tick fast path: the mapping just written, compiled once
        self._rpdo1 = PdoLayout(rpdo[1])
        self._tpdo1, self._tpdo2 = PdoLayout(tpdo[1]), PdoLayout(tpdo[2])
        self._rpdo1_order = [self._rpdo1.keys.index(k) for k in ((0x6040, 0), (0x6071, 0))]
        # RPDO1 maps exactly the controlword and the target torque (RPDO1_OBJECTS): packed in its order
        self._rpdo1_pack = self._rpdo1.struct.pack  # PdoLayout.pack without its Python frame
        self._rpdo1_controlword_first = self._rpdo1_order == [0, 1]
        self._tpdo1_values = self._tpdo1.getter((0x6041, 0), (0x6064, 0), (0x6078, 0))
        self._tpdo2_values = self._tpdo2.getter((0x606C, 0), (0x6077, 0))

    def _bring_to_ready(self) -> None:
        n = self.node_id
        state = cia402_state(int(self._sdo_read(0x6041)))
        if state in FAULT_STATES:
            if not self.reset_faults:
                raise DeviceFaultError(
                    f"CANopen road motor node {n} is in {state} (last EMCY 0x{self.last_emcy_code:04X}, "
                    f"{fault_name(self._fault_code)}); clear the cause, then run with --reset-faults")
            self._sdo_write(0x6040, CW_DISABLE_VOLTAGE)
            self._sdo_write(0x6040, CW_FAULT_RESET)  # the rising edge of bit 7
            state = cia402_state(int(self._sdo_read(0x6041)))
            if state in FAULT_STATES:
                raise DeviceFaultError(f"CANopen road motor node {n} stays in {state} after a fault reset "
                                       f"(last EMCY 0x{self.last_emcy_code:04X})")
            self._fault_code = 0
        self._sdo_write(0x6040, CW_SHUTDOWN)
        self._statusword = int(self._sdo_read(0x6041))
        self.cia402_state = cia402_state(self._statusword)

    # -- the per-tick write -----------------------------------------------------------------------
    def _controlword(self, enable: bool) -> int:
        state = self.cia402_state
        if enable:
            if state in ("READY TO SWITCH ON", "SWITCHED ON", "OPERATION ENABLED"):
                return CW_ENABLE_OPERATION  # transitions 3 + 4 at once from READY TO SWITCH ON
            return CW_SHUTDOWN
        if state in ("OPERATION ENABLED", "QUICK STOP ACTIVE"):
            return CW_QUICK_STOP  # the stop: 0x605A decides how the drive stops
        return CW_SHUTDOWN

    def _send_master_heartbeat(self, now_s: float) -> None:
        self.network.send_raw(COB_HEARTBEAT + MASTER_NODE_ID, b"\x05")  # OPERATIONAL
        due = self._next_master_heartbeat_s
        due = now_s if due is None else due
        due += self.heartbeat_period_s
        self._next_master_heartbeat_s = due if due > now_s else now_s + self.heartbeat_period_s

    def _cycle(self, enable: bool, torque_nm: float) -> RawFrame | None:
        """One control cycle: the RPDO (controlword, target torque) when due (changed, or the
        refresh), SYNC, the master heartbeat when due. Returns the RPDO as sent (``None``: not
        due this tick; the drive acts on its last one at the SYNC)."""
        if not self._started:
            raise ProtocolError(f"CANopen road motor node {self.node_id}: start() was not called")
        permille = int(round(torque_nm / self.rated_torque_nm * 1000.0))
        if not -32768 <= permille <= 32767:
            raise ProtocolError(f"torque {torque_nm!r} N m is outside the drive's target torque range")
        controlword = self._controlword(enable)
        data = self._rpdo1_pack(controlword, permille) if self._rpdo1_controlword_first else \
            self._rpdo1_pack(permille, controlword)
        now_s = self.network.clock()
        if data != self._rpdo_data:
            self._rpdo_data, self._rpdo_sends_left = data, RPDO_SENDS_PER_CHANGE
        if (self._rpdo_sends_left > 0 or self._rpdo_sent_s is None
                or now_s - self._rpdo_sent_s >= self.rpdo_refresh_s - 1e-9):
            frame = self.network.send_raw(self._rpdo1.cob_id, data)
            self._rpdo_sent_s = frame.time_s
            self._rpdo_sends_left = max(0, self._rpdo_sends_left - 1)
        else:
            frame = None
            self.rpdo_skipped += 1
        self._sync()
        self.enabled = enable
        self.mode = "torque" if enable else "disabled"
        self.torque_nm = float(torque_nm)
        return frame

    def sync(self) -> None:
        """Send one SYNC, and the master heartbeat when due, without a command (no RPDO): the drive
        answers with its synchronous TPDOs, so its status is read while nothing is commanded (how
        ``rig check`` listens to it)."""
        if not self._started:
            raise ProtocolError(f"CANopen road motor node {self.node_id}: start() was not called")
        self._sync()

    def _sync(self) -> None:
        """SYNC, then the master heartbeat when it is due."""
        frame = self.network.send_raw(COB_SYNC, b"")
        due = self._next_master_heartbeat_s
        if due is None or frame.time_s >= due - 1e-9:
            self._send_master_heartbeat(frame.time_s)

    def enable(self, torque_nm: float = 0.0) -> RawFrame | None:
        """Enable operation (controlword 0x0F) at ``torque_nm`` N m (default zero), in one control
        cycle (one RPDO and one SYNC).

        Raises
        ------
        ProtocolError
            ``torque_nm`` not finite or outside the int16 per mille range (nothing is sent).
        """
        if not math.isfinite(torque_nm):
            raise ProtocolError(f"torque must be finite, got {torque_nm!r}")
        return self._cycle(True, torque_nm)

    def disable(self) -> RawFrame | None:
        """Stop the drive: a quick stop (controlword 0x02, 0x605A = 2) from OPERATION ENABLED,
        then shutdown (0x06, READY TO SWITCH ON, crank held). Never resets a fault."""
        return self._cycle(False, 0.0)

    def command_torque(self, torque_nm: float) -> RawFrame | None:
        """Command a motor shaft torque, N m (target torque 0x6071 in per mille of 0x6076).

        Raises
        ------
        ProtocolError
            ``torque_nm`` outside the int16 per mille range (nothing is sent).
        """
        if not math.isfinite(torque_nm):
            raise ProtocolError(f"torque must be finite, got {torque_nm!r}")
        return self._cycle(self.enabled, torque_nm)

    def command_velocity(self, speed_rad_s: float) -> RawFrame:
        """Not offered: the CANopen drive runs profile torque only (raises ProtocolError)."""
        raise ProtocolError("the CANopen road motor runs in profile torque mode only; "
                            "velocity commands need protocol rig-dbc")

    def resend(self) -> RawFrame | None:
        """The last command again: a SYNC, and the RPDO when it is due (the refresh)."""
        return self._cycle(self.enabled, self.torque_nm)

