"""Driver of the control strut: the horizontal strut that moves the top mount B of the vertical
strut, node id 2 by default (docs/can-protocol.md).

The strut releases itself (passive, fault ``command_timeout``) when no new command arrives for
its command timeout while it is locked, so the engine must send a command every control cycle
while the strut is locked (:meth:`ControlStrutDriver.resend` repeats the last one).
"""

from __future__ import annotations

from dataclasses import dataclass

from drivers import protocol
from drivers.network import CanNetwork, RawFrame, StatusDevice

STRUT_STATES = ("released", "moving", "locked", "fault")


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
        Time of the poll that received it, s (network clock).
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

    def __init__(self, network: CanNetwork, node_id: int = 2, status_timeout_s: float | None = None):
        super().__init__(network, node_id, status_timeout_s)
        self.mode = "release"
        self.lock_position_m = 0.0

    def _make_status(self, signals: dict, received_s: float) -> StrutStatus:
        return StrutStatus(
            position_m=signals["Position"],
            velocity_mps=signals["Velocity"],
            force_n=signals["Force"],
            state=signals["StrutState"],
            fault_code=signals["FaultCode"],
            counter=signals["Counter"],
            received_s=received_s,
        )

    def _send(self, mode: str, position_m: float) -> RawFrame:
        frame = self.network.send(
            protocol.STRUT_COMMAND, self.node_id, {"StrutMode": mode, "LockPosition": position_m}
        )
        self.mode = mode
        self.lock_position_m = float(position_m)
        return frame

    def lock(self, position_m: float) -> RawFrame:
        """Hold the top mount at ``position_m``, m (DBC range 0..0.6 m, 1e-5 m steps).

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
