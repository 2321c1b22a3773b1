"""Driver of the road motor: an Animatics SmartMotor SM3440D with a 49:1 gearhead driving the
road generator's crank, node id 1 by default (docs/can-protocol.md).

Only :meth:`RoadMotorDriver.enable` energises the drive: set-point commands sent while the
driver is disabled go out with ``DriveMode = disabled`` (they keep the device's command
watchdog alive but never start the motor). The drive stops itself (zero torque, crank held,
fault ``command_timeout``) when no new command arrives for its command timeout, so the engine
must send a command every control cycle while the motor is enabled (:meth:`resend` repeats the
last one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from drivers import protocol
from drivers.network import CanNetwork, RawFrame, StatusDevice, frozen_status

MOTOR_STATES = ("disabled", "enabled_torque", "enabled_velocity", "fault")
#: Crank travel, by the reported speed, after which a turning crank's reported angle must have
#: changed, rad: ten counts of the 16-bit ``CrankAngle`` signal. Motor statuses identical over
#: more reported travel carry no new information (a hung firmware): they do not keep the motor
#: fresh (:class:`drivers.network.StatusDevice`).
NEWS_ANGLE_RAD = 10 * 2.0 * math.pi / 65536
MOTOR_MODES = ("disabled", "torque", "velocity")


@dataclass(frozen=True)
class MotorStatus:
    """One decoded road-motor status frame.

    Attributes
    ----------
    crank_angle_rad : float
        Crank angle, rad, in [0, 2 pi).
    crank_speed_rad_s : float
        Crank speed, rad/s.
    current_a : float
        Motor current, A (0.05 A steps).
    state : str
        One of :data:`MOTOR_STATES`.
    fault_code : int
        0 = no fault (see :class:`drivers.protocol.FaultCode`).
    counter : int
        Rolling counter of the frame.
    received_s : float
        Time of the poll that received it, s (network clock); of the last status that carried
        new information if this one repeats it (:class:`drivers.network.StatusDevice`).
    """

    crank_angle_rad: float
    crank_speed_rad_s: float
    current_a: float
    state: str
    fault_code: int
    counter: int
    received_s: float


class RoadMotorDriver(StatusDevice):
    """The road motor as seen from the rig PC.

    Parameters
    ----------
    network : CanNetwork
        The rig PC's network.
    node_id : int
        Node id of the motor (frame ids shift with it).
    status_timeout_s : float, optional
        Status age beyond which the motor is stale, s (default three status periods, 6 ms).

    Attributes
    ----------
    mode : str
        Mode of the last command sent (one of :data:`MOTOR_MODES`).
    torque_nm, speed_rad_s : float
        Last torque (motor shaft, N m) and crank-speed (rad/s) set points.
    """

    status_message = protocol.MOTOR_STATUS
    #: The measurement keys :meth:`measure_into` gives (docs/controllers.md, section 1).
    measurement_names = ("crank_angle_rad", "crank_speed_rad_s", "motor_current_a")

    def __init__(self, network: CanNetwork, node_id: int = 1, status_timeout_s: float | None = None):
        super().__init__(network, node_id, status_timeout_s)
        self.enabled = False
        self.mode = "disabled"
        self.torque_nm = 0.0
        self.speed_rad_s = 0.0

    def _make_status(self, signals: dict, received_s: float) -> MotorStatus:
        return frozen_status(MotorStatus, {
            "crank_angle_rad": signals["CrankAngle"],
            "crank_speed_rad_s": signals["CrankSpeed"],
            "current_a": signals["MotorCurrent"],
            "state": signals["DriveState"],
            "fault_code": signals["FaultCode"],
            "counter": signals["Counter"],
            "received_s": received_s,
        })

    def _must_have_changed(self, signals: dict, elapsed_s: float) -> bool:
        """A crank that turns at the reported speed for ``elapsed_s`` (s) has moved more than
        :data:`NEWS_ANGLE_RAD`."""
        return abs(signals["CrankSpeed"]) * elapsed_s > NEWS_ANGLE_RAD

    def measure_into(self, measurements: dict) -> None:
        """Put the latest status's measurements into ``measurements``: ``crank_angle_rad``
        (rad), ``crank_speed_rad_s`` (rad/s), ``motor_current_a`` (A); NaN before the first
        status."""
        status = self.status
        if status is None:
            measurements.update(_NO_MEASUREMENTS)
            return
        measurements["crank_angle_rad"] = status.crank_angle_rad
        measurements["crank_speed_rad_s"] = status.crank_speed_rad_s
        measurements["motor_current_a"] = status.current_a

    def status_record(self, now_s: float) -> dict | None:
        """The run-log record of the latest status at ``now_s`` (s), ``None`` before the first.

        Returns
        -------
        dict or None
            ``time_s`` (``now_s``), ``crank_angle_rad`` (rad), ``crank_speed_rad_s`` (rad/s),
            ``current_a`` (A), ``state``, ``fault_code``, ``counter`` and ``age_s`` (the
            status's age at ``now_s``, s): the ``/motor/status`` record of
            docs/run-log-format.md.
        """
        status = self.status
        if status is None:
            return None
        return {"time_s": now_s, "crank_angle_rad": status.crank_angle_rad,
                "crank_speed_rad_s": status.crank_speed_rad_s, "current_a": status.current_a,
                "state": str(status.state), "fault_code": int(status.fault_code),
                "counter": int(status.counter), "age_s": self.status_age_s(now_s)}

    def _send(self, enabled: bool, mode: str, torque_nm: float, speed_rad_s: float) -> RawFrame:
        frame = self.network.send(
            protocol.MOTOR_COMMAND,
            self.node_id,
            {
                "DriveMode": mode if enabled else "disabled",
                "TorqueCommand": torque_nm,
                "VelocityCommand": speed_rad_s,
            },
        )
        self.enabled = enabled
        self.mode = mode if enabled else "disabled"
        self.torque_nm = float(torque_nm)
        self.speed_rad_s = float(speed_rad_s)
        return frame

    def enable(self, torque_nm: float = 0.0) -> RawFrame:
        """Energise the drive in torque mode at ``torque_nm`` N m (default zero; also after a
        fault was cleared), in one command frame.

        Raises
        ------
        ProtocolError
            ``torque_nm`` outside the DBC range (nothing is sent).
        """
        return self._send(True, "torque", torque_nm, 0.0)

    def disable(self) -> RawFrame:
        """De-energise the drive (zero torque, crank held); acknowledges a latched fault."""
        return self._send(False, "disabled", 0.0, 0.0)

    def command_torque(self, torque_nm: float) -> RawFrame:
        """Command a motor shaft torque, N m (before the 49:1 gearhead; DBC range +-5 N m).

        Raises
        ------
        ProtocolError
            ``torque_nm`` outside the DBC range (nothing is sent).
        """
        return self._send(self.enabled, "torque", torque_nm, 0.0)

    def command_velocity(self, speed_rad_s: float) -> RawFrame:
        """Command a crank speed, rad/s (the drive's speed loop; DBC range +-20 rad/s).

        Raises
        ------
        ProtocolError
            ``speed_rad_s`` outside the DBC range (nothing is sent).
        """
        return self._send(self.enabled, "velocity", 0.0, speed_rad_s)

    def resend(self) -> RawFrame:
        """Send the last command again (with a new counter): keeps the drive's watchdog alive."""
        mode = self.mode if self.enabled else "torque"
        return self._send(self.enabled, mode, self.torque_nm, self.speed_rad_s)


#: :meth:`RoadMotorDriver.measure_into` before the first status.
_NO_MEASUREMENTS = dict.fromkeys(RoadMotorDriver.measurement_names, math.nan)
