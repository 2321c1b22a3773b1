"""Simulated ECUs: the road motor's drive and the control strut's controller, speaking the rig's
DBC on their own python-can bus (the device side of a ``virtual`` bus).

Each ECU is advanced by :meth:`process` with the virtual time: it drains the frames it received
(commands, the PC heartbeat), drops those whose CRC is wrong (counted as malformed: a corrupted
command never reaches the plant nor refreshes the watchdog), applies the rest to the plant, watches its command and heartbeat
watchdogs, and sends its status frame when its period is due, stamped with the virtual time.
No threads, no wall clock: with the same calls the same frames come out.

The plant is duck-typed; the ECUs use exactly these of its members:
``set_motor_torque(torque_nm)``, ``set_crank_hold(hold)``, ``crank_angle_rad``,
``crank_speed_rad_s``, ``motor_current_a``, ``motor_torque_nm``, ``set_strut_lock(position_m or
None)``, ``strut_position_m``, ``strut_velocity_mps``, ``strut_force_n``.

What the simulation does not model: bus arbitration and latency (a frame is in the receiver's
queue as soon as it is sent), error frames and bus-off, the drive's current loop and thermal
limits, and the SmartMotor's position-tracking velocity mode (a plain PI loop stands in).
"""

from __future__ import annotations

import math
from typing import Any

import can

from drivers import protocol
from drivers.can_bus import drain
from drivers.codec import CodecError, compile_codec
from drivers.errors import CanBusError, ProtocolError
from drivers.protocol import FaultCode

_TIME_EPS_S = 1e-9


def _next_due(due_s: float | None, now_s: float, period_s: float) -> float:
    """When a periodic frame sent at ``now_s`` (due at ``due_s``) is due next, s: on the period's
    grid, never at or before ``now_s``."""
    due_s = (now_s if due_s is None else due_s) + period_s
    return due_s if due_s > now_s + _TIME_EPS_S else now_s + period_s


_MISSING = object()
_CODECS: dict = {}  # message name -> its compiled codec (None: none, protocol.encode instead)
_BYTE = [bytes((i,)) for i in range(256)]


def _ranges(message_name: str, *signal_names: str) -> tuple[tuple[float, float], ...]:
    """The DBC ranges ``(low, high)`` of signals of a message (:func:`drivers.protocol.signal_range`),
    looked up once at an ECU's start-up for :func:`drivers.protocol.clip_into`."""
    return tuple(protocol.signal_range(message_name, name) for name in signal_names)


def frame_data(message_name: str, signals: dict, frame_id: int) -> bytes:
    """The data of one of the ECUs' own frames: ``protocol.encode(message_name, signals,
    frame_id)``, byte for byte, for values the ECUs have saturated into the DBC's ranges (their
    measured values), their labels, rolling counters and fault codes (1..63, the signal's
    bits): the message's codec compiled from the DBC (:func:`drivers.codec.compile_codec`)
    and the CRC, without ``encode``'s per-signal checks, which such values always pass.

    Parameters
    ----------
    message_name : str
        A message of the DBC.
    signals : dict
        Every signal but ``Crc`` (the dict gets ``Crc = 0``, as ``encode`` gives its codec).
    frame_id : int
        Id the frame goes out with (the CRC covers its low byte).

    Returns
    -------
    bytes
        The frame's data, the CRC in its byte.

    Raises
    ------
    ProtocolError
        A value the frame cannot carry.
    """
    codec = _CODECS.get(message_name, _MISSING)
    if codec is _MISSING:
        codec = _CODECS[message_name] = compile_codec(protocol.database().get_message_by_name(message_name))
    if codec is None:  # a message the compiled codecs do not handle: cantools through encode
        return protocol.encode(message_name, signals, frame_id)
    signals[protocol.CRC_SIGNAL] = 0
    try:
        data = codec.encode(signals)
    except CodecError as e:
        raise ProtocolError(f"cannot encode {message_name} from {signals!r}: {e}") from e
    crc_byte = protocol.CRC_BYTE  # the codec left it zero (Crc = 0): the CRC goes in its place
    return data[:crc_byte] + _BYTE[protocol.frame_crc(frame_id, data)] + data[crc_byte + 1:]


_CRANK_COUNTS = 1 << 16
_CRANK_SCALE = 2.0 * math.pi / _CRANK_COUNTS


class _SimEcu:
    """Frame handling, counters, watchdogs and status timing shared by the simulated ECUs."""

    command_message = ""
    status_message = ""
    #: Further command frames a device takes (each with its own counter and watchdog).
    extra_command_messages: tuple[str, ...] = ()

    def __init__(
        self,
        bus: can.BusABC,
        plant: Any,
        node_id: int,
        status_period_s: float,
        command_timeout_s: float,
        heartbeat_timeout_s: float,
    ):
        for name, value in (
            ("status_period_s", status_period_s),
            ("command_timeout_s", command_timeout_s),
            ("heartbeat_timeout_s", heartbeat_timeout_s),
        ):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        self.bus = bus
        self.plant = plant
        self.node_id = node_id
        self.status_period_s = float(status_period_s)
        self.command_timeout_s = float(command_timeout_s)
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self._command_id = protocol.frame_id(self.command_message, node_id)
        self._extra_command_ids = {protocol.frame_id(name, node_id): name
                                   for name in self.extra_command_messages}
        self._heartbeat_id = protocol.frame_id(protocol.PC_HEARTBEAT, protocol.PC_NODE_ID)
        # the message of each frame id taken, in the precedence of _receive (command, PC
        # heartbeat, extra commands): any other frame is ignored before it is looked at
        self._taken_ids = {**self._extra_command_ids, self._heartbeat_id: protocol.PC_HEARTBEAT,
                           self._command_id: self.command_message}
        self._who = f"simulated ECU node {node_id}"
        self._status_id = protocol.frame_id(self.status_message, node_id)
        self._status_counter = protocol.RollingCounter()
        self._next_status_s: float | None = None
        self.command_counter = protocol.CounterMonitor()
        self.heartbeat_counter = protocol.CounterMonitor()
        self.fault_code = int(FaultCode.NONE)
        self.last_command_s: float | None = None
        self.last_heartbeat_s: float | None = None
        self.pc_state: str | None = None
        self.muted = False
        self.rx_count = 0
        self.ignored_count = 0
        self.malformed_count = 0
        self.crc_error_count = 0
        self.repeated_command_count = 0
        self.status_count = 0
        self.last_error: str | None = None

    # -- to be provided by the devices ------------------------------------------------------
    @property
    def energised(self) -> bool:
        raise NotImplementedError

    def _apply_command(self, signals: dict, now_s: float) -> None:
        raise NotImplementedError

    def _trip(self, code: FaultCode) -> None:
        raise NotImplementedError

    def _actuate(self, now_s: float) -> None:
        raise NotImplementedError

    def _status_signals(self) -> dict:
        raise NotImplementedError

    def _apply_extra_command(self, message_name: str, signals: dict, now_s: float) -> None:
        raise NotImplementedError

    def _send_other_frames(self, now_s: float) -> None:
        """Send the device's further periodic frames that are due (none by default)."""

    # -- the cycle --------------------------------------------------------------------------
    def process(self, now_s: float) -> None:
        """Advance the ECU to ``now_s``: take received frames, watch the watchdogs, drive the
        plant, send the status if due.

        Parameters
        ----------
        now_s : float
            Virtual time, s (non-decreasing between calls).
        """
        taken = self._taken_ids
        for msg in drain(self.bus, self._who):
            message_name = taken.get(msg.arbitration_id)
            if message_name is not None:
                self._receive(msg, now_s, message_name)
            else:  # what _receive does with a frame of another device, without the call
                self.rx_count += 1
                self.ignored_count += 1
        self._supervise(now_s)
        self._actuate(now_s)
        due = self._next_status_s
        if due is None or now_s >= due - _TIME_EPS_S:
            if not self.muted:
                self._send_status(now_s)
            self._next_status_s = _next_due(due, now_s, self.status_period_s)
        if not self.muted:
            self._send_other_frames(now_s)

    def _receive(self, msg: can.Message, now_s: float, message_name: str) -> None:
        """Take one frame whose id is one of :attr:`_taken_ids` (``message_name``: its message
        there, the precedence command, PC heartbeat, extra commands already applied)."""
        self.rx_count += 1
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            self.ignored_count += 1
            return
        fid = msg.arbitration_id
        data = bytes(msg.data)
        if not protocol.crc_ok(fid, data):
            self.malformed_count += 1
            if len(data) == protocol.FRAME_LENGTH:
                self.crc_error_count += 1
            self.last_error = f"{message_name} (0x{fid:03X}) {data.hex()}: wrong length or CRC"
            return
        try:
            signals = protocol.decode(message_name, data, fid, verify_crc=False)
        except ProtocolError as e:
            self.malformed_count += 1
            self.last_error = str(e)
            return
        if message_name == protocol.PC_HEARTBEAT:
            self.heartbeat_counter.check(signals[protocol.COUNTER_SIGNAL])
            self.last_heartbeat_s = now_s
            self.pc_state = signals["PcState"]
            return
        if message_name != self.command_message:
            self._apply_extra_command(message_name, signals, now_s)
            return
        if not self.command_counter.check(signals[protocol.COUNTER_SIGNAL]):
            self.repeated_command_count += 1
            return
        self.last_command_s = now_s
        self._apply_command(signals, now_s)

    def _supervise(self, now_s: float) -> None:
        if not self.energised:
            return
        if self.pc_state == "fault":
            self._trip(FaultCode.PC_FAULT)
        elif self.last_command_s is None or now_s - self.last_command_s > self.command_timeout_s + _TIME_EPS_S:
            self._trip(FaultCode.COMMAND_TIMEOUT)
        elif (
            self.last_heartbeat_s is not None
            and now_s - self.last_heartbeat_s > self.heartbeat_timeout_s + _TIME_EPS_S
        ):
            self._trip(FaultCode.HEARTBEAT_LOST)

    def _send_status(self, now_s: float) -> None:
        signals = self._status_signals()
        signals[protocol.COUNTER_SIGNAL] = self._status_counter.next()
        signals[protocol.FAULT_SIGNAL] = self.fault_code
        self._send_frame(self.status_message, self._status_id, signals, now_s)
        self.status_count += 1

    def _send_frame(self, message_name: str, frame_id: int, signals: dict, now_s: float) -> None:
        msg = can.Message(timestamp=now_s, arbitration_id=frame_id, is_extended_id=False,
                          data=frame_data(message_name, signals, frame_id))
        try:
            self.bus.send(msg)
        except can.CanError as e:
            raise CanBusError(f"simulated ECU node {self.node_id}: send failed: {e}") from e


class SimMotorEcu(_SimEcu):
    """The road motor's drive (SmartMotor SM3440D + 49:1 gearhead) on the simulated bus.

    Modes: ``disabled`` applies zero torque and holds the crank; ``torque`` applies the commanded
    motor shaft torque, clamped to ``peak_torque_nm``; ``velocity`` runs a PI loop from crank
    speed error to shaft torque (same clamp, conditional-integration anti-windup). With no new
    command for ``command_timeout_s`` while energised, or without the PC heartbeat for
    ``heartbeat_timeout_s`` (once one was seen), or on a PC heartbeat in state ``fault``, the
    drive stops itself: zero torque, crank held, state ``fault`` with the fault code saying why.
    The fault latches until a command with ``DriveMode = disabled``.

    Parameters
    ----------
    bus : can.BusABC
        The drive's own bus (open ``virtual`` buses with ``preserve_timestamps=True``).
    plant : object
        The rig plant (see the module docstring for the members used).
    node_id : int
        CAN node id.
    status_period_s : float
        Period of the status frame, s.
    command_timeout_s : float
        Command watchdog, s.
    heartbeat_timeout_s : float
        PC heartbeat watchdog, s (armed by the first heartbeat).
    peak_torque_nm : float
        Peak motor shaft torque of the drive, N m.
    velocity_kp_nm_s_per_rad : float
        Proportional gain of the velocity loop, N m of shaft torque per rad/s of crank speed.
    velocity_ki_nm_per_rad : float
        Integral gain of the velocity loop, N m per rad of integrated crank-speed error.
    """

    command_message = protocol.MOTOR_COMMAND
    status_message = protocol.MOTOR_STATUS

    def __init__(
        self,
        bus: can.BusABC,
        plant: Any,
        node_id: int = 1,
        status_period_s: float = 0.002,
        command_timeout_s: float = 0.05,
        heartbeat_timeout_s: float = 0.35,
        peak_torque_nm: float = 7.0,
        velocity_kp_nm_s_per_rad: float = 0.3,
        velocity_ki_nm_per_rad: float = 1.0,
    ):
        super().__init__(bus, plant, node_id, status_period_s, command_timeout_s, heartbeat_timeout_s)
        if not peak_torque_nm > 0:
            raise ValueError(f"peak_torque_nm must be > 0, got {peak_torque_nm!r}")
        self.peak_torque_nm = float(peak_torque_nm)
        self.velocity_kp_nm_s_per_rad = float(velocity_kp_nm_s_per_rad)
        self.velocity_ki_nm_per_rad = float(velocity_ki_nm_per_rad)
        self.state = "disabled"
        self.torque_setpoint_nm = 0.0
        self.speed_setpoint_rad_s = 0.0
        self.applied_torque_nm = 0.0
        self._integral_nm = 0.0
        self._last_actuate_s: float | None = None
        self._hold: bool | None = None
        self._status_bounds = _ranges(self.status_message, "CrankSpeed", "MotorCurrent")

    @property
    def energised(self) -> bool:
        return self.state in ("enabled_torque", "enabled_velocity")

    def _apply_command(self, signals: dict, now_s: float) -> None:
        mode = signals["DriveMode"]
        if self.state == "fault":
            if mode == "disabled":
                self.state = "disabled"
                self.fault_code = int(FaultCode.NONE)
            return
        self.torque_setpoint_nm = signals["TorqueCommand"]
        self.speed_setpoint_rad_s = signals["VelocityCommand"]
        if mode == "disabled":
            self.state = "disabled"
        elif mode == "torque":
            self.state = "enabled_torque"
        elif mode == "velocity":
            if self.state != "enabled_velocity":
                # bumpless: the loop starts from the torque being applied now
                self._integral_nm = self.applied_torque_nm
            self.state = "enabled_velocity"

    def _trip(self, code: FaultCode) -> None:
        self.state = "fault"
        self.fault_code = int(code)
        self._apply_torque(0.0, hold=True)

    def _apply_torque(self, torque_nm: float, hold: bool) -> None:
        if hold != self._hold:
            self.plant.set_crank_hold(hold)
            self._hold = hold
        self.applied_torque_nm = torque_nm
        self.plant.set_motor_torque(torque_nm)

    def _clamp(self, torque_nm: float) -> float:
        peak = self.peak_torque_nm
        return min(max(torque_nm, -peak), peak)

    def _actuate(self, now_s: float) -> None:
        dt_s = 0.0 if self._last_actuate_s is None else max(now_s - self._last_actuate_s, 0.0)
        self._last_actuate_s = now_s
        state = self.state
        if state == "enabled_torque":
            self._apply_torque(self._clamp(self.torque_setpoint_nm), hold=False)
        elif state == "enabled_velocity":
            error = self.speed_setpoint_rad_s - self.plant.crank_speed_rad_s
            integral = self._integral_nm + self.velocity_ki_nm_per_rad * error * dt_s
            unclamped = self.velocity_kp_nm_s_per_rad * error + integral
            torque = self._clamp(unclamped)
            if torque == unclamped or (unclamped > torque) != (error > 0):
                self._integral_nm = self._clamp(integral)
            self._apply_torque(torque, hold=False)
        else:
            self._integral_nm = 0.0
            self._apply_torque(0.0, hold=True)

    def _status_signals(self) -> dict:
        plant = self.plant
        speed, current = self._status_bounds
        counts = round(plant.crank_angle_rad / _CRANK_SCALE) % _CRANK_COUNTS
        return {
            "CrankAngle": counts * _CRANK_SCALE,
            "CrankSpeed": protocol.clip_into(plant.crank_speed_rad_s, speed),
            "MotorCurrent": protocol.clip_into(plant.motor_current_a, current),
            "DriveState": self.state,
        }


class SimStrutEcu(_SimEcu):
    """The control strut's controller on the simulated bus.

    ``lock`` makes the plant hold the top mount at the commanded position (state ``moving``
    until within ``lock_tolerance_m`` and slower than ``settle_speed_mps``, then ``locked``);
    ``release`` makes it passive. The reserved modes ``force`` and ``current`` are answered with
    fault ``unsupported_mode``. With no new command for ``command_timeout_s`` while locked, or
    without the PC heartbeat for ``heartbeat_timeout_s`` (once one was seen), or on a PC
    heartbeat in state ``fault``, the strut holds the top mount where it is (locks there) and
    reports state ``fault`` with the fault code saying why. The fault latches until a
    ``release`` command.

    Parameters
    ----------
    bus : can.BusABC
        The strut's own bus (open ``virtual`` buses with ``preserve_timestamps=True``).
    plant : object
        The rig plant (see the module docstring for the members used).
    node_id : int
        CAN node id.
    status_period_s : float
        Period of the status frame, s.
    command_timeout_s : float
        Command watchdog, s.
    heartbeat_timeout_s : float
        PC heartbeat watchdog, s (armed by the first heartbeat).
    lock_tolerance_m : float
        Position error within which a lock counts as reached, m.
    settle_speed_mps : float
        Speed below which a lock counts as reached, m/s.
    drive_period_s : float or None
        Period of the ``StrutDrive`` frame, s (default: the DBC's 5 ms); the vehicle struts do
        not send it.
    drive_force_constant_n_per_a : float
        Force per ampere of the actuator that holds and moves the top mount, N/A (estimated:
        a 2 mm-lead ball screw, 0.053 N m/A motor, 90 % efficiency: 2 pi 0.9 0.053 / 0.002).

    The drive's current (``StrutDrive``) is the force the actuator carries over its force
    constant while it holds or moves the mount (the plant's lock force, ``strut_force_n``),
    plus :attr:`drive_extra_load_n` (a mechanical overload injected by
    :mod:`sim_backend.faults`, acting with the force); zero while released, when the passive
    horizontal strut carries the force and the actuator is unpowered.
    """

    command_message = protocol.STRUT_COMMAND
    status_message = protocol.STRUT_STATUS
    #: Whether this strut has the drive-current frame (the 1:10 rig's strut).
    sends_drive = True

    def __init__(
        self,
        bus: can.BusABC,
        plant: Any,
        node_id: int = 2,
        status_period_s: float = 0.001,
        command_timeout_s: float = 0.05,
        heartbeat_timeout_s: float = 0.35,
        lock_tolerance_m: float = 2e-4,
        settle_speed_mps: float = 2e-3,
        drive_period_s: float | None = None,
        drive_force_constant_n_per_a: float = 150.0,
    ):
        super().__init__(bus, plant, node_id, status_period_s, command_timeout_s, heartbeat_timeout_s)
        self.lock_tolerance_m = float(lock_tolerance_m)
        self.settle_speed_mps = float(settle_speed_mps)
        if drive_period_s is None:
            drive_period_s = protocol.cycle_time_s(protocol.STRUT_DRIVE)
        for name, value in (("drive_period_s", drive_period_s),
                            ("drive_force_constant_n_per_a", drive_force_constant_n_per_a)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be finite and > 0, got {value!r}")
        self.drive_period_s = float(drive_period_s)
        self.drive_force_constant_n_per_a = float(drive_force_constant_n_per_a)
        self.drive_extra_load_n = 0.0
        self._drive_id = protocol.frame_id(protocol.STRUT_DRIVE, node_id)
        self._drive_counter = protocol.RollingCounter()
        self._next_drive_s: float | None = None
        self.drive_count = 0
        self.target_position_m: float | None = None
        self._faulted = False
        self._applied: float | None = None
        self._applied_once = False
        self._status_bounds = _ranges(self.status_message, "Position", "Velocity", "Force")
        (self._drive_bounds,) = _ranges(protocol.STRUT_DRIVE, "DriveCurrent")

    @property
    def energised(self) -> bool:
        return self.target_position_m is not None and not self._faulted

    @property
    def state(self) -> str:
        """``"released"``, ``"moving"``, ``"locked"`` or ``"fault"`` (from the plant's state now)."""
        if self._faulted:
            return "fault"
        if self.target_position_m is None:
            return "released"
        plant = self.plant
        if (
            abs(plant.strut_position_m - self.target_position_m) <= self.lock_tolerance_m
            and abs(plant.strut_velocity_mps) <= self.settle_speed_mps
        ):
            return "locked"
        return "moving"

    def _set_lock(self, position_m: float | None) -> None:
        self.target_position_m = position_m
        if not self._applied_once or position_m != self._applied:
            self.plant.set_strut_lock(position_m)
            self._applied = position_m
            self._applied_once = True

    def _apply_command(self, signals: dict, now_s: float) -> None:
        mode = signals["StrutMode"]
        if self._faulted:
            if mode == "release":
                self._faulted = False
                self.fault_code = int(FaultCode.NONE)
                self._set_lock(None)
            return
        if mode == "release":
            self._set_lock(None)
        elif mode == "lock":
            self._set_lock(signals["LockPosition"])
        else:
            self._trip(FaultCode.UNSUPPORTED_MODE)

    def _trip(self, code: FaultCode) -> None:
        # The strut's own stop: hold the top mount where it is (the rig's safe state).
        self._faulted = True
        self.fault_code = int(code)
        self._set_lock(float(self.plant.strut_position_m))

    def _actuate(self, now_s: float) -> None:
        if not self._applied_once:
            self._set_lock(None)

    def _status_signals(self) -> dict:
        plant = self.plant
        position, velocity, force = self._status_bounds
        return {
            "Position": protocol.clip_into(plant.strut_position_m, position),
            "Velocity": protocol.clip_into(plant.strut_velocity_mps, velocity),
            "Force": protocol.clip_into(plant.strut_force_n, force),
            "StrutState": self.state,
        }

    @property
    def drive_current_a(self) -> float:
        """Current of the strut's actuator now, A (see the class notes)."""
        if self.target_position_m is None:
            return 0.0
        force_n = float(self.plant.strut_force_n)
        return (force_n + math.copysign(self.drive_extra_load_n, force_n)) / self.drive_force_constant_n_per_a

    def _send_other_frames(self, now_s: float) -> None:
        if not self.sends_drive:
            return
        due = self._next_drive_s
        if due is None or now_s >= due - _TIME_EPS_S:
            name = protocol.STRUT_DRIVE
            self._send_frame(name, self._drive_id, {
                "DriveCurrent": protocol.clip_into(self.drive_current_a, self._drive_bounds),
                protocol.COUNTER_SIGNAL: self._drive_counter.next()}, now_s)
            self._next_drive_s = _next_due(due, now_s, self.drive_period_s)
            self.drive_count += 1


class SimVehicleStrutEcu(SimStrutEcu):
    """The strut of a simulated vehicle plant: the control strut plus the force elements.

    Besides ``StrutCommand`` (release / lock of the control mass, as :class:`SimStrutEcu`;
    a plant without a control mass answers ``lock`` with fault ``unsupported_mode``) it takes
    ``StrutSetpoint`` frames and applies them to the plant's force elements: ``valve`` (the
    hydraulic actuators' servo-valve currents), ``damper`` (the MR dampers' coil currents) or
    ``modulation`` (the modulated damping and stiffness); a kind the plant's elements cannot
    take is answered with fault ``unsupported_mode``. With every status it also sends a
    ``StrutTravel`` frame (suspension travel, the force elements' forces).

    Setpoint watchdog: once a setpoint arrived, a gap of more than ``command_timeout_s``
    without a new one (or a PC heartbeat in state ``fault``) trips the strut: the force
    elements go passive (valve and damper currents zero, coefficients nominal) and the control
    mass is held where it is.

    Parameters are those of :class:`SimStrutEcu`; ``plant`` is a
    :class:`sim_backend.vehicle.VehiclePlant`.
    """

    extra_command_messages = (protocol.STRUT_SETPOINT,)
    sends_drive = False

    def __init__(self, bus: can.BusABC, plant: Any, **kwargs):
        super().__init__(bus, plant, **kwargs)
        self._travel_id = protocol.frame_id(protocol.STRUT_TRAVEL, self.node_id)
        self._travel_counter = protocol.RollingCounter()
        self._travel_bounds = _ranges(protocol.STRUT_TRAVEL, "SuspensionTravel", "VerticalForce",
                                      "HorizontalForce")
        self.setpoint_counter = protocol.CounterMonitor()
        self.last_setpoint_s: float | None = None
        self.setpoint_kind = "none"
        self.has_control_mass = bool(getattr(plant, "has_control_mass", True))

    @property
    def energised(self) -> bool:
        return (super().energised or self.setpoint_kind != "none") and not self._faulted

    def _set_lock(self, position_m: float | None) -> None:
        if not self.has_control_mass:
            self.target_position_m = None
            self._applied_once = True
            return
        super()._set_lock(position_m)

    def _apply_command(self, signals: dict, now_s: float) -> None:
        if signals["StrutMode"] == "lock" and not self.has_control_mass and not self._faulted:
            self._trip(FaultCode.UNSUPPORTED_MODE)
            return
        super()._apply_command(signals, now_s)

    def _passive_elements(self) -> None:
        plant = self.plant
        self.setpoint_kind = "none"
        plant.set_passive_elements()

    def _apply_extra_command(self, message_name: str, signals: dict, now_s: float) -> None:
        if not self.setpoint_counter.check(signals[protocol.COUNTER_SIGNAL]):
            self.repeated_command_count += 1
            return
        if self._faulted:
            return
        self.last_setpoint_s = now_s
        kind = signals["SetpointKind"]
        plant = self.plant
        try:
            if kind == "valve":
                plant.set_valve_currents(signals["ValveCurrentVertical"], signals["ValveCurrentHorizontal"])
            elif kind == "damper":
                plant.set_damper_currents(signals["DamperCurrentVertical"], signals["DamperCurrentHorizontal"])
            elif kind == "modulation":
                plant.set_modulation(signals["Damping"], signals["Stiffness"])
            else:
                self._passive_elements()
                return
        except ValueError as e:
            self.last_error = f"StrutSetpoint {kind}: {e}"
            self._trip(FaultCode.UNSUPPORTED_MODE)
            return
        self.setpoint_kind = kind

    def _supervise(self, now_s: float) -> None:
        if self._faulted:
            return
        if self.target_position_m is not None:  # the control mass is locked: StrutCommand's watchdog
            super()._supervise(now_s)
            if self._faulted:
                return
        if self.setpoint_kind == "none":
            return
        if self.pc_state == "fault":
            self._trip(FaultCode.PC_FAULT)
        elif now_s - self.last_setpoint_s > self.command_timeout_s + _TIME_EPS_S:
            self._trip(FaultCode.COMMAND_TIMEOUT)
        elif (self.last_heartbeat_s is not None
              and now_s - self.last_heartbeat_s > self.heartbeat_timeout_s + _TIME_EPS_S):
            self._trip(FaultCode.HEARTBEAT_LOST)

    def _trip(self, code: FaultCode) -> None:
        self._faulted = True
        self.fault_code = int(code)
        self._passive_elements()
        if self.has_control_mass:
            self._set_lock(float(self.plant.strut_position_m))

    def _status_signals(self) -> dict:
        signals = super()._status_signals()
        if not self.has_control_mass:
            signals["StrutState"] = "fault" if self._faulted else "released"
        return signals

    def _send_status(self, now_s: float) -> None:
        super()._send_status(now_s)
        plant, name = self.plant, protocol.STRUT_TRAVEL
        travel, vertical, horizontal = self._travel_bounds
        signals = {
            "SuspensionTravel": protocol.clip_into(plant.suspension_travel_m, travel),
            "VerticalForce": protocol.clip_into(plant.vertical_force_n, vertical),
            "HorizontalForce": protocol.clip_into(plant.strut_force_n, horizontal),
            protocol.COUNTER_SIGNAL: self._travel_counter.next(),
        }
        self._send_frame(name, self._travel_id, signals, now_s)
