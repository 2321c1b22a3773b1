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
``suspension_travel_m``  vertical strut (suspension) deflection from its static length,
                         extension positive, m (vehicle plants only: ``StrutTravel`` frame)
``vertical_force_n``     force of the vertical force element (actuator or MR damper), N
                         (vehicle plants only)
=======================  ==================================================================

Estimated quantities (produced by an :class:`Estimator`, never read from the plant) use the
same convention, e.g. ``body_velocity_mps``, ``wheel_velocity_mps``,
``suspension_deflection_m``, ``tire_deflection_m``.

Command names (what :attr:`Controller.produced_commands` lists and a backend provides):
``strut.mode`` and ``strut.position_m`` (:class:`StrutCommand`), ``setpoint.valve``
(:class:`ValveCommand`), ``setpoint.damper`` (:class:`DamperCurrentCommand`),
``setpoint.modulation`` (:class:`ModulationCommand`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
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
class ValveCommand:
    """Servo-valve input currents of the hydraulic actuators (equation 5-5's ``u``), A.

    Attributes
    ----------
    vertical_current_a : float
        Valve current of the actuator in parallel with the vertical strut, A.
    horizontal_current_a : float
        Valve current of the actuator driving the control mass horizontally, A.
    """

    vertical_current_a: float = 0.0
    horizontal_current_a: float = 0.0


@dataclass(frozen=True)
class DamperCurrentCommand:
    """Coil currents of the two MR dampers (section 5.3), A, each in ``[0, imax]``.

    Attributes
    ----------
    vertical_current_a : float
        Current of the damper in parallel with the vertical strut, A.
    horizontal_current_a : float
        Current of the damper acting on the control mass, A.
    """

    vertical_current_a: float = 0.0
    horizontal_current_a: float = 0.0


@dataclass(frozen=True)
class ModulationCommand:
    """Coefficients of the modulated elements of the linear quarter car (chapter 2).

    Attributes
    ----------
    damping_n_s_per_m : float
        Suspension damping coefficient to apply, N s/m.
    stiffness_n_per_m : float
        Suspension stiffness to apply, N/m.
    """

    damping_n_s_per_m: float
    stiffness_n_per_m: float


#: The setpoint command types and the command name each one is (``setpoint.<kind>``).
SETPOINT_KINDS = {ValveCommand: "setpoint.valve", DamperCurrentCommand: "setpoint.damper",
                  ModulationCommand: "setpoint.modulation"}


@dataclass(frozen=True)
class Commands:
    """Everything a controller commands in one cycle (``None``: no command for that device).

    Attributes
    ----------
    strut : StrutCommand or None
        Release or lock the control strut.
    setpoint : ValveCommand, DamperCurrentCommand, ModulationCommand or None
        The force elements' setpoint (one ``StrutSetpoint`` frame).
    diagnostics : mapping of str to float
        Internal values worth recording (desired forces, estimates, adaptive parameters), with
        units in their names; the engine records them on ``/controller/state``.
    """

    strut: StrutCommand | None = None
    setpoint: ValveCommand | DamperCurrentCommand | ModulationCommand | None = None
    diagnostics: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Parameter:
    """A tunable parameter of a control law, as ``rig controllers`` lists it.

    Attributes
    ----------
    name : str
        Keyword of the controller's constructor (with its unit in the name).
    default : float
        Default value, in the unit of the name.
    unit : str
        Unit, spelled out (``"N s/m"``).
    description : str
        One line: what it does.
    """

    name: str
    default: float
    unit: str
    description: str


class Controller(ABC):
    """Base class of every control law.

    Subclasses set :attr:`name`, :attr:`required_measurements`, :attr:`produced_commands`
    (and :attr:`parameters`, listed by ``rig controllers``) and implement :meth:`update` and
    :meth:`reset`. A controller that needs estimated quantities sets :attr:`estimator` to an
    :class:`Estimator` instance: the engine runs it in the *estimate* step and merges its
    outputs into the measurements passed to :meth:`update`; its
    :attr:`~Estimator.required_measurements` are then checked against the backend, and the
    controller's own against the backend's plus the estimator's outputs.
    """

    estimator: "Estimator | None" = None
    #: The hydraulic actuators a law drives through ``setpoint.valve`` (``"vertical"``,
    #: ``"horizontal"``): a fitted actuator it does not drive would sit at 0 A, its closed
    #: valve locking the strut, so the engine refuses that combination.
    driven_valves: tuple[str, ...] = ()

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    required_measurements: ClassVar[tuple[str, ...]] = ()
    produced_commands: ClassVar[tuple[str, ...]] = ()
    parameters: ClassVar[tuple[Parameter, ...]] = ()
    #: Keyword arguments the law takes from the experiment's timing: keyword -> the phase whose
    #: start time, s from the run's start, it gets unless the user sets it (the fixed case
    #: finds its lock position while the rig settles, until the ``lock`` phase starts).
    phase_start_arguments: ClassVar[Mapping[str, str]] = {}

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


class Estimator(ABC):
    """Base class of every observer: raw measurements in, estimated quantities out.

    Runs in the engine's *estimate* step, before the controller; its outputs are merged into
    the measurements the controller sees. Pure like a controller: no bus, no file, no clock.
    Subclasses set :attr:`required_measurements` and :attr:`provided_measurements` and
    implement :meth:`update` and :meth:`reset`.
    """

    name: ClassVar[str] = ""
    required_measurements: ClassVar[tuple[str, ...]] = ()
    provided_measurements: ClassVar[tuple[str, ...]] = ()

    @abstractmethod
    def reset(self) -> None:
        """Forget all state, as before the first update."""

    @abstractmethod
    def update(self, time_s: float, period_s: float, measurements: Mapping[str, float],
               last_commands: Commands | None) -> dict[str, float]:
        """Estimate from one cycle's measurements.

        Parameters
        ----------
        time_s : float
            Time since the start of the run, s.
        period_s : float
            Control period, s.
        measurements : mapping of str to float
            The raw measurements (at least :attr:`required_measurements`).
        last_commands : Commands or None
            What the controller commanded in the previous cycle (``None`` on the first), for
            estimators whose model depends on the applied setpoint.

        Returns
        -------
        dict of str to float
            One value per name of :attr:`provided_measurements`.
        """
