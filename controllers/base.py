"""The controller interface.

A controller is pure math: ``update(time_s, period_s, measurements) -> Commands`` with its own
state and a :meth:`Controller.reset`. It declares the measurements it needs and the commands it
produces; the engine checks them against what the backend provides before a run starts
(as ros2_control's controller manager checks state and command interfaces).

Measurement names (all SI or g, the unit in the name):

=======================  ==================================================================
``body_accel_g``         body accelerometer, latest DAQ sample, g (dynamic, no gravity)
``wheel_accel_g``        wheel-hub accelerometer, latest sample, g
``road_accel_g``         road-generator accelerometer, latest sample, g
``strut_position_m``     control-strut (top mount B) horizontal position d, m
``strut_velocity_mps``   control-strut velocity, m/s
``strut_force_n``        control-strut force, N
``crank_angle_rad``      road-generator crank angle, rad (wrapped to [0, 2 pi))
``crank_speed_rad_s``    crank angular speed, rad/s
=======================  ==================================================================
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, Mapping

STRUT_MODES = ("release", "lock")


@dataclass(frozen=True)
class StrutCommand:
    """A command for the control strut.

    Attributes
    ----------
    mode : str
        ``"release"``: the strut is passive (spring-damper, the control mass moves freely);
        ``"lock"``: hold the top mount at ``position_m``.
    position_m : float
        Lock position d of the top mount, m (used when ``mode == "lock"``).
    """

    mode: str
    position_m: float = 0.0

    def __post_init__(self):
        if self.mode not in STRUT_MODES:
            raise ValueError(f"unknown strut mode {self.mode!r}; expected one of {STRUT_MODES}")


@dataclass(frozen=True)
class Commands:
    """Everything a controller commands in one cycle (``None``: no command for that device)."""

    strut: StrutCommand | None = None


class Controller(ABC):
    """Base class of every control law.

    Subclasses set :attr:`name`, :attr:`required_measurements`, :attr:`produced_commands` and
    implement :meth:`update` and :meth:`reset`.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    required_measurements: ClassVar[tuple[str, ...]] = ()
    produced_commands: ClassVar[tuple[str, ...]] = ()

    @abstractmethod
    def reset(self) -> None:
        """Forget all state, as before the first update."""

    @abstractmethod
    def update(self, time_s: float, period_s: float, measurements: Mapping[str, float]) -> Commands:
        """Compute the commands of one control cycle.

        Parameters
        ----------
        time_s : float
            Time since the start of the run, s.
        period_s : float
            Control period, s.
        measurements : mapping of str to float
            The measurements named in :attr:`required_measurements` (and possibly more).

        Returns
        -------
        Commands
        """
