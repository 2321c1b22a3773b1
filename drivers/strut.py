"""Driver of the control strut: the horizontal strut that moves the top mount B of the vertical
strut, node id 2 by default (docs/can-protocol.md).

The strut releases itself (passive, fault ``command_timeout``) when no new command arrives for
its command timeout while it is locked, so the engine must send a command every control cycle
while the strut is locked (:meth:`ControlStrutDriver.resend` repeats the last one).

Struts with force elements (the simulated full-scale and two-DOF vehicle plants) also take a
``StrutSetpoint`` frame (:meth:`ControlStrutDriver.setpoint`: hydraulic valve currents, MR
damper currents or modulated coefficients) and send a ``StrutTravel`` status
(:class:`StrutTravelMonitor`: suspension travel and the force elements' forces). The 1:10
rig's strut also sends a ``StrutDrive`` status (:class:`StrutDriveMonitor`: its actuator's
current).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

from drivers import protocol
from drivers.errors import ProtocolError
from drivers.network import CanNetwork, RawFrame, StatusDevice, frozen_status

STRUT_STATES = ("released", "moving", "locked", "fault")
#: Travel of the top mount, by the reported velocity, after which the reported position must
#: have changed, m: ten 1e-5 m steps of the ``Position`` signal. Strut statuses identical over
#: more reported travel carry no new information: they do not keep the strut fresh
#: (:class:`drivers.network.StatusDevice`).
NEWS_TRAVEL_M = 10 * 1e-5

#: Setpoint kinds of the ``StrutSetpoint`` frame and their signals (physical units).
SETPOINT_SIGNALS = {
    "valve": ("ValveCurrentVertical", "ValveCurrentHorizontal"),        # A
    "damper": ("DamperCurrentVertical", "DamperCurrentHorizontal"),     # A
    "modulation": ("Damping", "Stiffness"),                             # N s/m, N/m
}


@dataclass(frozen=True)
class StrutStatus:
    """One decoded control-strut status frame.

    Attributes
    ----------
    position_m : float
        Horizontal position d of the top mount B, m.
    velocity_mps : float
        Its velocity, m/s (2e-4 m/s steps).
    force_n : float
        Force of the strut on the top mount, N (1 N steps).
    state : str
        One of :data:`STRUT_STATES`.
    fault_code : int
        0 = no fault (see :class:`drivers.protocol.FaultCode`).
    counter : int
        Rolling counter of the frame.
    received_s : float
        Time of the poll that received it, s (network clock); of the last status that carried
        new information if this one repeats it (:class:`drivers.network.StatusDevice`).
    """

    position_m: float
    velocity_mps: float
    force_n: float
    state: str
    fault_code: int
    counter: int
    received_s: float


class ControlStrutDriver(StatusDevice):
    """The control strut as seen from the rig PC.

    Parameters
    ----------
    network : CanNetwork
        The rig PC's network.
    node_id : int
        Node id of the strut (frame ids shift with it).
    status_timeout_s : float, optional
        Status age beyond which the strut is stale, s (default three status periods, 3 ms).

    Attributes
    ----------
    mode : str
        Mode of the last command sent: ``"release"`` or ``"lock"``.
    lock_position_m : float
        Last lock position sent, m.
    """

    status_message = protocol.STRUT_STATUS
    #: The measurement keys :meth:`measure_into` gives (docs/controllers.md, section 1).
    measurement_names = ("strut_position_m", "strut_velocity_mps", "strut_force_n")

    def __init__(self, network: CanNetwork, node_id: int = 2, status_timeout_s: float | None = None):
        super().__init__(network, node_id, status_timeout_s)
        self.mode = "release"
        self.lock_position_m = 0.0
        self.last_setpoint_clipped = False

    def _make_status(self, signals: dict, received_s: float) -> StrutStatus:
        return frozen_status(StrutStatus, {
            "position_m": signals["Position"],
            "velocity_mps": signals["Velocity"],
            "force_n": signals["Force"],
            "state": signals["StrutState"],
            "fault_code": signals["FaultCode"],
            "counter": signals["Counter"],
            "received_s": received_s,
        })

    def _must_have_changed(self, signals: dict, elapsed_s: float) -> bool:
        """A top mount that moves at the reported velocity for ``elapsed_s`` (s) has travelled
        more than :data:`NEWS_TRAVEL_M`."""
        return abs(signals["Velocity"]) * elapsed_s > NEWS_TRAVEL_M

    def measure_into(self, measurements: dict) -> None:
        """Put the latest status's measurements into ``measurements``: ``strut_position_m``
        (m), ``strut_velocity_mps`` (m/s), ``strut_force_n`` (N); NaN before the first status.
        On the vehicle models :meth:`StrutTravelMonitor.measure_into` replaces
        ``strut_force_n``."""
        status = self.status
        if status is None:
            measurements.update(_NO_STRUT_MEASUREMENTS)
            return
        measurements["strut_position_m"] = status.position_m
        measurements["strut_velocity_mps"] = status.velocity_mps
        measurements["strut_force_n"] = status.force_n

    def status_record(self, now_s: float) -> dict | None:
        """The run-log record of the latest status at ``now_s`` (s), ``None`` before the first.

        Returns
        -------
        dict or None
            ``time_s`` (``now_s``), ``position_m`` (m), ``velocity_mps`` (m/s), ``force_n``
            (N), ``state``, ``fault_code``, ``counter`` and ``age_s`` (the status's age at
            ``now_s``, s): the ``/strut/status`` record of docs/run-log-format.md.
        """
        status = self.status
        if status is None:
            return None
        return {"time_s": now_s, "position_m": status.position_m, "velocity_mps": status.velocity_mps,
                "force_n": status.force_n, "state": str(status.state),
                "fault_code": int(status.fault_code), "counter": int(status.counter),
                "age_s": self.status_age_s(now_s)}

    def _send(self, mode: str, position_m: float) -> RawFrame:
        frame = self.network.send(
            protocol.STRUT_COMMAND, self.node_id, {"StrutMode": mode, "LockPosition": position_m}
        )
        self.mode = mode
        self.lock_position_m = float(position_m)
        return frame

    def lock(self, position_m: float) -> RawFrame:
        """Hold the top mount at ``position_m``, m (DBC range 0..0.65 m, 1e-5 m steps).

        Raises
        ------
        ProtocolError
            ``position_m`` outside the DBC range (nothing is sent).
        """
        return self._send("lock", position_m)

    def release(self) -> RawFrame:
        """Make the strut passive; acknowledges a latched fault."""
        return self._send("release", 0.0)

    def resend(self) -> RawFrame:
        """Send the last command again (with a new counter): keeps the strut's watchdog alive."""
        return self._send(self.mode, self.lock_position_m)

    def setpoint(self, kind: str, first: float, second: float, clip: bool = False) -> RawFrame:
        """Send the force elements' setpoint (one ``StrutSetpoint`` frame).

        Parameters
        ----------
        kind : str
            ``"valve"`` (vertical and horizontal servo-valve currents, A), ``"damper"``
            (vertical and horizontal MR damper currents, A) or ``"modulation"`` (damping
            N s/m, stiffness N/m).
        first, second : float
            The two values of ``kind``, in the order and units above.
        clip : bool
            Clip finite values into the DBC range (the device's range) instead of refusing
            them; :attr:`last_setpoint_clipped` tells whether it did.

        Raises
        ------
        ProtocolError
            Unknown kind, or a value outside the DBC range without ``clip`` (nothing is sent).
        """
        names = SETPOINT_SIGNALS.get(kind)
        if names is None:
            raise ProtocolError(
                f"unknown setpoint kind {kind!r}; expected one of {tuple(SETPOINT_SIGNALS)}")
        values = [first, second]
        self.last_setpoint_clipped = False
        if clip:
            for i, name in enumerate(names):
                inside = protocol.saturate(protocol.STRUT_SETPOINT, name, values[i])
                if inside != values[i]:
                    self.last_setpoint_clipped = True
                    values[i] = inside
        return self.network.send(protocol.STRUT_SETPOINT, self.node_id,
                                 {"SetpointKind": kind, names[0]: values[0], names[1]: values[1]})

    def passive_setpoint(self) -> RawFrame:
        """Send a ``StrutSetpoint`` of kind ``none``: the force elements go passive."""
        return self.network.send(protocol.STRUT_SETPOINT, self.node_id, {"SetpointKind": "none"})


@dataclass(frozen=True)
class StrutTravelStatus:
    """One decoded ``StrutTravel`` frame.

    Attributes
    ----------
    suspension_travel_m : float
        Suspension deflection from its static length, extension positive, m (1e-5 m steps).
    vertical_force_n : float
        Force of the vertical force element on the body, up positive, N (0.5 N steps).
    horizontal_force_n : float
        Force of the horizontal force element on the control mass, N.
    counter : int
        Rolling counter of the frame.
    received_s : float
        Time of the poll that received it, s (network clock).
    """

    suspension_travel_m: float
    vertical_force_n: float
    horizontal_force_n: float
    counter: int
    received_s: float
    fault_code: int = 0
    state: str = "ok"


class StrutTravelMonitor(StatusDevice):
    """The ``StrutTravel`` status of a strut with a travel sensor and force elements.

    Parameters
    ----------
    network : CanNetwork
        The rig PC's network.
    node_id : int
        Node id of the strut.
    status_timeout_s : float, optional
        Status age beyond which the travel is stale, s (default three periods, 3 ms).
    """

    status_message = protocol.STRUT_TRAVEL
    #: The measurement keys :meth:`measure_into` gives (docs/controllers.md, section 1).
    measurement_names = ("suspension_travel_m", "vertical_force_n", "strut_force_n")

    def _make_status(self, signals: Mapping, received_s: float) -> StrutTravelStatus:
        return StrutTravelStatus(
            suspension_travel_m=signals["SuspensionTravel"],
            vertical_force_n=signals["VerticalForce"],
            horizontal_force_n=signals["HorizontalForce"],
            counter=signals["Counter"],
            received_s=received_s,
        )

    def measure_into(self, measurements: dict) -> None:
        """Put the latest status's measurements into ``measurements``: ``suspension_travel_m``
        (m), ``vertical_force_n`` (N), and ``strut_force_n`` (N), the horizontal force
        element's force; NaN before the first status.

        ``strut_force_n`` replaces the control strut's (:meth:`ControlStrutDriver.measure_into`,
        so call this one after it): the force elements' range (+-16 kN) is wider than
        ``StrutStatus.Force``'s (+-3 kN), which saturates below the actuator's force
        (docs/vehicle-models.md, section 8).
        """
        status = self.status
        if status is None:
            measurements.update(_NO_TRAVEL_MEASUREMENTS)
            return
        measurements["suspension_travel_m"] = status.suspension_travel_m
        measurements["vertical_force_n"] = status.vertical_force_n
        measurements["strut_force_n"] = status.horizontal_force_n

    def status_record(self, now_s: float) -> dict | None:
        """The run-log record of the latest status at ``now_s`` (s), ``None`` before the first.

        Returns
        -------
        dict or None
            ``time_s`` (``now_s``), ``suspension_travel_m`` (m), ``vertical_force_n`` (N),
            ``horizontal_force_n`` (N), ``counter`` and ``age_s`` (the status's age at
            ``now_s``, s): the ``/strut/travel`` record of docs/run-log-format.md.
        """
        status = self.status
        if status is None:
            return None
        return {"time_s": now_s, "suspension_travel_m": status.suspension_travel_m,
                "vertical_force_n": status.vertical_force_n,
                "horizontal_force_n": status.horizontal_force_n,
                "counter": int(status.counter), "age_s": self.status_age_s(now_s)}


@dataclass(frozen=True)
class StrutDriveStatus:
    """One decoded ``StrutDrive`` frame.

    Attributes
    ----------
    current_a : float
        Current of the actuator that holds and moves the top mount B, A (0.01 A steps; zero
        while the strut is released), signed like the force it produces.
    counter : int
        Rolling counter of the frame.
    received_s : float
        Time of the poll that received it, s (network clock).
    """

    current_a: float
    counter: int
    received_s: float
    fault_code: int = 0
    state: str = "ok"


class StrutDriveMonitor(StatusDevice):
    """The ``StrutDrive`` status of the control strut's actuator (the 1:10 rig's strut).

    Parameters
    ----------
    network : CanNetwork
        The rig PC's network.
    node_id : int
        Node id of the strut.
    status_timeout_s : float, optional
        Status age beyond which the drive current is stale, s (default three periods, 15 ms).
    """

    status_message = protocol.STRUT_DRIVE
    #: The measurement keys :meth:`measure_into` gives.
    measurement_names = ("strut_current_a",)

    def _make_status(self, signals: Mapping, received_s: float) -> StrutDriveStatus:
        # as StrutDriveStatus(current_a=..., counter=..., received_s=...) makes it, every field given
        return frozen_status(StrutDriveStatus, {
            "current_a": signals["DriveCurrent"], "counter": signals["Counter"], "received_s": received_s,
            "fault_code": StrutDriveStatus.fault_code, "state": StrutDriveStatus.state})  # the defaults

    def measure_into(self, measurements: dict) -> None:
        """Put the latest status's measurement into ``measurements``: ``strut_current_a`` (A);
        NaN before the first status."""
        status = self.status
        measurements["strut_current_a"] = status.current_a if status is not None else math.nan

    def status_record(self, now_s: float) -> dict | None:
        """The run-log record of the latest status at ``now_s`` (s), ``None`` before the first.

        Returns
        -------
        dict or None
            ``time_s`` (``now_s``), ``current_a`` (A), ``counter`` and ``age_s`` (the status's
            age at ``now_s``, s): the ``/strut/drive`` record of docs/run-log-format.md.
        """
        status = self.status
        if status is None:
            return None
        return {"time_s": now_s, "current_a": status.current_a, "counter": int(status.counter),
                "age_s": self.status_age_s(now_s)}


#: :meth:`ControlStrutDriver.measure_into` before the first status.
_NO_STRUT_MEASUREMENTS = dict.fromkeys(ControlStrutDriver.measurement_names, math.nan)
#: :meth:`StrutTravelMonitor.measure_into` before the first status.
_NO_TRAVEL_MEASUREMENTS = dict.fromkeys(StrutTravelMonitor.measurement_names, math.nan)
