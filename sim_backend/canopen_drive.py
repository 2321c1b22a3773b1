"""The simulated road motor as a CANopen CiA 402 drive (the slave of ``protocol: canopen``).

Built on the ``canopen`` library's :class:`canopen.LocalNode` serving the same EDS as the
master's (``drivers/smartmotor_cia402.eds``): the library's SDO server answers the master's
SDO requests from the node's object dictionary and data store. The rest is implemented here,
at the frame level, independently of the master's use of the library:

- NMT (start, stop, pre-operational, reset node, reset communication: boot-up ``0x700 + id``
  ``[0]``) and the heartbeat producer (0x1017): the library's ``NmtSlave`` would run its
  heartbeat on a ``send_periodic`` thread, so it is not used;
- PDOs: the library's ``LocalNode`` does not copy received PDO values into its object
  dictionary, so the RPDO and TPDO mappings written by the master (0x1600.., 0x1A00..) are read
  from the data store and the frames packed and unpacked here (synchronous: the RPDO is acted
  on at each SYNC, a TPDO of transmission type N sent on every Nth SYNC);
- the CiA 402 state machine (statusword 0x6041 from controlword 0x6040, written by RPDO or
  SDO), profile torque (0x6060 = 4), quick stop (0x605A), fault and fault reset;
- the process image: the values of the objects in use are kept decoded (:meth:`_get`,
  :meth:`_set`), served to the SDO server by a read callback, and each PDO mapping is compiled
  to one :class:`struct.Struct` when first used after the master wrote it: one ``struct`` call
  per PDO a tick, not the object dictionary's per-object encoding;
- the cycle plan: what :meth:`process` and each SYNC read every tick (the RPDO's COB-ID and
  deadline, the heartbeat producer and consumer, each TPDO's COB-ID, transmission type and
  compiled mapping, the rated torque and current, the mode) is read into :class:`_CyclePlan`
  on first use and kept until an object it holds changes (an SDO write, an RPDO mapping one of
  them, NMT reset): no per-tick object-dictionary look-ups;
- EMCY ``0x080 + id``: 0x8250 RPDO timeout (0x1400 sub 5 deadline), 0x8130 the master's
  heartbeat lost (0x1016 consumer), 0xFF00 + the rig fault code for the others, 0x0000 on reset.

It drives the same plant members as the rig-dbc :class:`~sim_backend.ecus.SimMotorEcu`
(``set_motor_torque``, ``set_crank_hold``, ``crank_angle_rad``, ``crank_speed_rad_s``,
``motor_current_a``, ``motor_torque_nm``) and offers what the fault injector and the fault
campaign use (``bus``, ``process``, ``muted``, ``_trip``, ``_apply_command``, ``_supervise``,
``state`` in the rig-dbc drive's words). Advanced by :meth:`process` with the virtual time; no
threads, no wall clock.
"""

from __future__ import annotations

import math
import struct
from functools import cached_property
from typing import Any

import can
import canopen
from canopen import objectdictionary as od

from drivers.can_bus import drain
from drivers.canopen_motor import load_object_dictionary
from drivers.errors import CanBusError
from drivers.protocol import FaultCode
from sim_backend.ecus import SimMotorEcu

_EPS_S = 1e-9
#: Statusword of each CiA 402 state (bit 4 voltage enabled, bit 9 remote).
STATUSWORDS = {
    "switch_on_disabled": 0x0250,
    "ready_to_switch_on": 0x0231,
    "switched_on": 0x0233,
    "operation_enabled": 0x0237,
    "quick_stop_active": 0x0217,
    "fault": 0x0218,
}
#: EMCY error code of each rig fault code the drive trips with (others: 0xFF00 + code).
EMCY_CODES = {int(FaultCode.COMMAND_TIMEOUT): 0x8250, int(FaultCode.HEARTBEAT_LOST): 0x8130}
_NMT_STATES = {1: 0x05, 2: 0x04, 0x80: 0x7F}  # start, stop, enter pre-operational
_PACK = {(8, True): "<b", (16, True): "<h", (32, True): "<i",
         (8, False): "<B", (16, False): "<H", (32, False): "<I"}


#: The objects the cycle plan reads (index, subindex); a change of any drops the plan.
_PLAN_OBJECTS = frozenset({(0x1400, 1), (0x1400, 5), (0x1016, 1), (0x1017, 0), (0x1800, 1), (0x1800, 2),
                           (0x1801, 1), (0x1801, 2), (0x6060, 0), (0x6072, 0), (0x6075, 0), (0x6076, 0)})
_TPDOS = ((0x1800, 0x1A00), (0x1801, 0x1A01))  # communication and mapping parameter of each


class _ObjectValue:
    """One object's value in a :class:`_CyclePlan`: read from the drive's process image on
    first use, then kept in the plan's ``__dict__`` (which shadows this non-data descriptor).

    Parameters
    ----------
    index, subindex : int
        The object.
    """

    def __init__(self, index: int, subindex: int = 0):
        self.key = (index, subindex)
        self.name = ""

    def __set_name__(self, owner, name: str) -> None:
        self.name = name

    def __get__(self, plan, owner=None):
        if plan is None:
            return self
        value = plan.__dict__[self.name] = plan.drive._get(*self.key)
        return value


class _CyclePlan:
    """What the drive reads every tick, gathered from the process image (see the module
    docstring): each value read on its first use, where the drive read it before the plan
    (so an object is looked up no earlier than it was), then kept with the plan.

    Parameters
    ----------
    drive : SimCanopenDrive
        The drive whose process image is read.
    """

    rpdo_deadline_ms = _ObjectValue(0x1400, 5)  # RPDO 1's event timer: the command deadline, ms
    consumer = _ObjectValue(0x1016, 1)          # heartbeat consumer: node id << 16 | time, ms
    heartbeat_period_ms = _ObjectValue(0x1017)  # heartbeat producer, ms (0: none)
    mode = _ObjectValue(0x6060)                 # modes of operation
    rated_torque_mnm = _ObjectValue(0x6076)     # motor rated torque, mN m
    rated_current_ma = _ObjectValue(0x6075)     # motor rated current, mA
    max_torque_permille = _ObjectValue(0x6072)  # max torque, per mille of the rated torque

    def __init__(self, drive: "SimCanopenDrive"):
        self.drive = drive

    @cached_property
    def rpdo_cob(self) -> int | None:
        """RPDO 1's COB-ID (None: not valid)."""
        return self.drive._cob_id(0x1400)

    @cached_property
    def master_hb(self) -> int | None:
        """COB-ID of the consumed heartbeat (None: no consumer)."""
        consumer = self.consumer
        return 0x700 + ((consumer >> 16) & 0x7F) if consumer else None

    @cached_property
    def tpdos(self) -> tuple:
        """``(communication index, COB-ID, every Nth SYNC, struct, keys)`` of each synchronous
        TPDO with a valid COB-ID."""
        drive, tpdos = self.drive, []
        for comm, mapping in _TPDOS:
            cob = drive._cob_id(comm)
            every_n = drive._get(comm, 2)
            if cob is not None and 1 <= every_n <= 240:  # synchronous: on every Nth SYNC
                layout, keys = drive._mapping(mapping)
                tpdos.append((comm, cob, every_n, layout, keys))
        return tuple(tpdos)


class _DriveBus:
    """The LocalNode's bus: sends go to the drive's current :attr:`SimCanopenDrive.bus` (the
    fault injector may wrap it) unless the drive is muted."""

    def __init__(self, drive: "SimCanopenDrive"):
        self._drive = drive

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._drive._send(msg.arbitration_id, bytes(msg.data))


class SimCanopenDrive:
    """The road motor's CiA 402 drive on the simulated bus.

    Parameters
    ----------
    bus : can.BusABC
        The drive's own bus (a ``virtual`` bus opened with ``preserve_timestamps=True``).
    plant : object
        The rig plant (the members of the module docstring).
    node_id : int
        CANopen node id.
    eds_path : str or Path, optional
        The EDS served (default: the one shipped in ``drivers/``).
    gear_ratio : float
        Motor revolutions per crank revolution.
    encoder_counts_per_rev : int
        Position counts per motor revolution.
    peak_torque_nm : float
        Peak motor shaft torque of the drive, N m (also 0x6072 applies).

    Attributes
    ----------
    cia402_state : str
        CiA 402 state (a key of :data:`STATUSWORDS`).
    state : str
        The same in the words of the rig-dbc drive (:class:`~sim_backend.ecus.SimMotorEcu`):
        ``enabled_torque`` (operation enabled), ``fault``, else ``disabled``.
    nmt_state : int
        NMT state (0 initialising, 0x7F pre-operational, 5 operational, 4 stopped).
    fault_code : int
        Rig fault code of the latched fault (0: none).
    heartbeat_muted : bool
        Stop sending heartbeats (a test's lost heartbeat); ``muted`` silences everything.
    sync_count, rpdo_count, emcy_sent : int
        SYNCs acted on, RPDOs received, EMCY messages sent.
    """

    def __init__(self, bus: can.BusABC, plant: Any, node_id: int = 1, *, eds_path=None,
                 gear_ratio: float = 49.0, encoder_counts_per_rev: int = 4000, peak_torque_nm: float = 7.0):
        self.bus = bus
        self.plant = plant
        self.node_id = int(node_id)
        self._who = f"simulated CANopen drive node {self.node_id}"
        self._objects: dict = {}
        self._mappings: dict = {}
        self._tpdo_syncs: dict[int, int] = {}  # SYNCs counted towards each TPDO's next, by 0x18xx
        self._values: dict[tuple[int, int], Any] = {}  # decoded values in use (module docstring)
        self._plan: _CyclePlan | None = None  # (module docstring) None: gather it again
        self.peak_torque_nm = float(peak_torque_nm)
        self._counts_per_rad = encoder_counts_per_rev * gear_ratio / (2.0 * math.pi)
        self.node = canopen.LocalNode(self.node_id, load_object_dictionary(eds_path, self.node_id))
        self.node._write_callbacks.remove(self.node.nmt.on_write)  # its heartbeat is a thread
        self.node.add_write_callback(self._on_write)
        self.node.add_read_callback(self._on_read)
        self.network = canopen.Network(_DriveBus(self))
        self.network.add_node(self.node)
        self.network.unsubscribe(0, self.node.nmt.on_command)  # NMT is handled here
        self.muted = False
        self.heartbeat_muted = False
        self.cia402_state = "switch_on_disabled"
        self.nmt_state = 0
        self.fault_code = 0
        self.sync_count = 0
        self.rpdo_count = 0
        self.emcy_sent = 0
        self.applied_torque_nm = 0.0
        self._controlword = 0
        self._target_permille = 0
        self._last_rpdo_s: float | None = None
        self._last_master_heartbeat_s: float | None = None
        self._next_heartbeat_s: float | None = None
        self._hold: bool | None = None
        self._now_s = 0.0
        self._apply_torque(0.0, hold=True)
        self._set(0x6041, STATUSWORDS[self.cia402_state])
        self._boot()

    # -- object dictionary ------------------------------------------------------------------------
    def _object(self, index: int, subindex: int):
        key = (index, subindex)
        obj = self._objects.get(key)
        if obj is None:
            obj = self._objects[key] = self.node._find_object(index, subindex)
        return obj

    @property
    def state(self) -> str:
        """The CiA 402 state in the rig-dbc drive's words: ``enabled_torque``, ``fault`` or
        ``disabled`` (quick stop active included: the crank is held at zero torque)."""
        state = self.cia402_state
        if state == "operation_enabled":
            return "enabled_torque"
        return "fault" if state == "fault" else "disabled"

    def _get(self, index: int, subindex: int = 0):
        """The value of an object: the process image's, else the data store's or the EDS's
        (decoded once, then kept until written)."""
        key = (index, subindex)
        value = self._values.get(key)
        if value is None:
            try:
                data = self.node.data_store[index][subindex]
            except KeyError:  # not written yet: the EDS value
                data = self.node.get_data(index, subindex)
            value = self._values[key] = self._object(index, subindex).decode_raw(data)
        return value

    def _set(self, index: int, value: int, subindex: int = 0) -> None:
        """Set an object's value in the process image (served to SDO reads by :meth:`_on_read`)."""
        key = (index, subindex)
        self._values[key] = value
        if key in _PLAN_OBJECTS:
            self._plan = None

    def _cycle_plan(self) -> _CyclePlan:
        plan = self._plan
        if plan is None:
            plan = self._plan = _CyclePlan(self)
        return plan

    def _on_read(self, index, subindex, od, **kwargs):
        """The library's SDO server reads the process image first (``None``: not in it)."""
        return self._values.get((index, subindex))

    def _mapping(self, index: int) -> tuple[struct.Struct, tuple[tuple[int, int], ...]]:
        """A PDO mapping (0x1600.., 0x1A00..) compiled: one struct for the frame and the
        ``(index, subindex)`` of each mapped object (kept until the master writes a PDO
        parameter or the communication is reset)."""
        mapping = self._mappings.get(index)
        if mapping is None:
            entries = [((e >> 16) & 0xFFFF, (e >> 8) & 0xFF, e & 0xFF)
                       for e in (self._get(index, k) for k in range(1, self._get(index, 0) + 1))]
            fmt = "".join(_PACK[(bits, self._object(i, sub).data_type in od.SIGNED_TYPES)][1:]
                          for i, sub, bits in entries)
            mapping = self._mappings[index] = (struct.Struct("<" + fmt),
                                               tuple((i, sub) for i, sub, _ in entries))
        return mapping

    def _cob_id(self, index: int) -> int | None:
        cob = self._get(index, 1)
        return None if cob & 0x80000000 else cob & 0x7FF

    # -- sending ------------------------------------------------------------------------------------
    def _send(self, can_id: int, data: bytes) -> None:
        if self.muted:
            return
        msg = can.Message(timestamp=self._now_s, arbitration_id=can_id, is_extended_id=False, data=data)
        try:
            self.bus.send(msg)
        except can.CanError as e:
            raise CanBusError(f"simulated CANopen drive node {self.node_id}: send failed: {e}") from e

    def _emcy(self, code: int) -> None:
        self.emcy_sent += 1
        register = 0 if code == 0 else 0x01  # generic error
        self._send(0x80 + self.node_id, struct.pack("<HB5s", code, register, bytes([self.fault_code, 0, 0, 0, 0])))

    # -- NMT ----------------------------------------------------------------------------------------
    def _boot(self, reset_application: bool = False) -> None:
        store = self.node.data_store
        for index in [i for i in store if reset_application or 0x1000 <= i < 0x2000]:
            del store[index]
        for key in [k for k in self._values if reset_application or 0x1000 <= k[0] < 0x2000]:
            del self._values[key]
        self._mappings.clear()
        self._plan = None
        self._tpdo_syncs.clear()
        self._last_master_heartbeat_s = None
        self._last_rpdo_s = None
        self.nmt_state = 0
        self._send(0x700 + self.node_id, b"\x00")  # boot-up
        self.nmt_state = 0x7F
        self.node.nmt._state = 0x7F
        self._next_heartbeat_s = None

    def _on_nmt(self, data: bytes) -> None:
        if len(data) < 2 or data[1] not in (0, self.node_id):
            return
        command = data[0]
        if command in (0x81, 0x82):
            self._boot(reset_application=command == 0x81)
        elif command in _NMT_STATES:
            self.nmt_state = self.node.nmt._state = _NMT_STATES[command]

    # -- CiA 402 -------------------------------------------------------------------------------------
    def _on_write(self, index, subindex, od, data, **kwargs) -> None:
        self._values.pop((index, subindex), None)  # the data store gets the new value
        if (index, subindex) in _PLAN_OBJECTS:
            self._plan = None
        if 0x1400 <= index < 0x1C00:
            self._mappings.clear()
            self._plan = None
            self._tpdo_syncs.pop(index, None)
        if index == 0x6040:
            self._apply_controlword(od.decode_raw(data))

    def _apply_controlword(self, cw: int) -> None:
        previous, self._controlword = self._controlword, cw
        state = self.cia402_state
        if state == "fault":
            if cw & 0x80 and not previous & 0x80:
                self.cia402_state = "switch_on_disabled"
                self.fault_code = 0
                self._set(0x6041, STATUSWORDS[self.cia402_state])
                self._emcy(0x0000)  # error reset
            return
        if not cw & 0x02:                      # disable voltage (transitions 7, 9, 10, 12)
            self.cia402_state = "switch_on_disabled"
        elif not cw & 0x04:                    # quick stop (7, 10, 11)
            self.cia402_state = "quick_stop_active" if state == "operation_enabled" else "switch_on_disabled"
        elif cw & 0x0F == 0x06:                # shutdown (2, 6, 8)
            self.cia402_state = "ready_to_switch_on"
        elif cw & 0x0F == 0x07 and state in ("ready_to_switch_on", "operation_enabled"):
            self.cia402_state = "switched_on"         # switch on (3), disable operation (5)
        elif cw & 0x0F == 0x0F and state in ("ready_to_switch_on", "switched_on"):
            if self._get(0x6060) != 4:
                self._trip(FaultCode.UNSUPPORTED_MODE)
                return
            self.cia402_state = "operation_enabled"   # enable operation (4; 3 + 4 at once)
        self._set(0x6041, STATUSWORDS[self.cia402_state])

    def _trip(self, code) -> None:
        """Latch a fault: zero torque, crank held, state FAULT, an EMCY with the fault."""
        self.cia402_state = "fault"
        self.fault_code = int(code)
        self._apply_torque(0.0, hold=True)
        self._set(0x6041, STATUSWORDS["fault"])
        self._emcy(EMCY_CODES.get(self.fault_code, 0xFF00 | (self.fault_code & 0xFF)))

    #: the plant's torque and crank hold, as the rig-dbc drive applies them
    _apply_torque = SimMotorEcu._apply_torque

    # -- PDOs ----------------------------------------------------------------------------------------
    def _on_rpdo(self, data: bytes, now_s: float) -> None:
        self.rpdo_count += 1
        self._last_rpdo_s = now_s
        layout, keys = self._mapping(0x1600)
        if len(data) < layout.size:  # CiA 301: a PDO shorter than its mapping is not processed
            return
        self._values.update(zip(keys, layout.unpack_from(data)))  # the copy LocalNode leaves out
        if not _PLAN_OBJECTS.isdisjoint(keys):  # a mapping of the plan's own objects (unusual)
            self._plan = None

    def _apply_command(self) -> None:
        """The RPDO's controlword and target torque, acted on at SYNC (``commands_ignored``
        replaces this)."""
        self._apply_controlword(self._get(0x6040))
        self._target_permille = self._get(0x6071)
        if self.cia402_state == "operation_enabled":
            plan = self._cycle_plan()
            rated_nm = plan.rated_torque_mnm / 1000.0
            limit = min(self.peak_torque_nm, plan.max_torque_permille * rated_nm / 1000.0)
            torque = self._target_permille * rated_nm / 1000.0
            self._apply_torque(min(max(torque, -limit), limit), hold=False)
        else:
            self._apply_torque(0.0, hold=True)

    def _on_sync(self) -> None:
        self.sync_count += 1
        self._apply_command()
        self._update_actuals()
        counts = self._tpdo_syncs
        values = self._values
        for comm, cob, every_n, layout, keys in self._cycle_plan().tpdos:
            count = counts[comm] = counts.get(comm, 0) + 1
            if count >= every_n:
                counts[comm] = 0
                try:  # the process image holds every mapped value after the first SYNC
                    data = layout.pack(*[values[key] for key in keys])
                except KeyError:
                    data = self._pack(comm + 0x200)
                self._send(cob, data)
        if self.cia402_state == "quick_stop_active":  # option 2: stopped at once (the crank held)
            self.cia402_state = "switch_on_disabled"
            self._set(0x6041, STATUSWORDS[self.cia402_state])

    def _update_actuals(self) -> None:
        plant, values, plan = self.plant, self._values, self._cycle_plan()
        counts = int(round(plant.crank_angle_rad * self._counts_per_rad))
        values[(0x6064, 0)] = ((counts + (1 << 31)) % (1 << 32)) - (1 << 31)
        values[(0x606C, 0)] = int(round(plant.crank_speed_rad_s * self._counts_per_rad))
        values[(0x6077, 0)] = _int16(plant.motor_torque_nm * 1e6 / plan.rated_torque_mnm)
        values[(0x6078, 0)] = _int16(plant.motor_current_a * 1e6 / plan.rated_current_ma)
        values[(0x6061, 0)] = plan.mode
        values[(0x6041, 0)] = STATUSWORDS[self.cia402_state]

    def _pack(self, mapping: int) -> bytes:
        layout, keys = self._mapping(mapping)
        get = self._get
        return layout.pack(*[get(index, subindex) for index, subindex in keys])

    # -- the cycle ------------------------------------------------------------------------------------
    def process(self, now_s: float) -> None:
        """Advance the drive to ``now_s`` (virtual time, s): handle the received frames (NMT,
        SDO by the library's server, RPDO, SYNC, the master's heartbeat), watch the RPDO
        deadline and the heartbeat consumer, send the heartbeat when due."""
        self._now_s = now_s
        n = self.node_id
        plan = self._cycle_plan()
        rpdo_cob = plan.rpdo_cob if self.nmt_state == 0x05 else None
        consumer = plan.consumer
        master_hb = plan.master_hb
        for msg in drain(self.bus, self._who):
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                continue
            fid = msg.arbitration_id
            if fid == 0x000:
                self._on_nmt(bytes(msg.data))
                rpdo_cob = self._cob_id(0x1400) if self.nmt_state == 0x05 else None
            elif fid == 0x080 and self.nmt_state == 0x05:
                self._on_sync()
            elif fid == rpdo_cob:
                self._on_rpdo(bytes(msg.data), now_s)
            elif fid == master_hb:
                self._last_master_heartbeat_s = now_s
            elif fid == 0x600 + n and not self.muted:
                self.network.notify(fid, bytes(msg.data), now_s)  # the library's SDO server
        # the RPDO id, the consumer and the master's heartbeat id as they were before the
        # frames (an SDO write takes effect from the next call); the producer's period now
        self._supervise(now_s, consumer)
        period_ms = self._cycle_plan().heartbeat_period_ms
        due = self._next_heartbeat_s
        if period_ms and (due is None or now_s >= due - _EPS_S):
            if not self.heartbeat_muted:
                self._send(0x700 + n, bytes([self.nmt_state]))
            period_s = period_ms / 1000.0
            due = (now_s if due is None else due) + period_s
            self._next_heartbeat_s = due if due > now_s + _EPS_S else now_s + period_s

    def _supervise(self, now_s: float, consumer: int) -> None:
        if self.cia402_state != "operation_enabled":
            return
        deadline_ms = self._cycle_plan().rpdo_deadline_ms
        if deadline_ms and self._last_rpdo_s is not None and now_s - self._last_rpdo_s > deadline_ms / 1000.0 + _EPS_S:
            self._trip(FaultCode.COMMAND_TIMEOUT)
        elif (consumer & 0xFFFF and self._last_master_heartbeat_s is not None
              and now_s - self._last_master_heartbeat_s > (consumer & 0xFFFF) / 1000.0 + _EPS_S):
            self._trip(FaultCode.HEARTBEAT_LOST)


def _int16(value: float) -> int:
    return max(-32768, min(32767, int(round(value))))
