"""Classic suspension laws as force laws, and their realisation through the force element in
parallel with the vertical strut: skyhook (continuous and on-off), groundhook, hybrid
skyhook-groundhook, acceleration-driven damping (ADD), and the hydraulic skyhook of Table 5-3.

Every force law returns the desired force of the element on the body, N, positive pushing the
body up (extending the suspension), the convention of ``vertical_force_n``. Velocities are
absolute and up positive; ``suspension_velocity_mps`` is the extension rate.

=================  =====================================================================
skyhook            ``F = -c_sky zs'``
skyhook on-off     ``F = -c v_rel`` with ``c = c_on`` if ``zs' v_rel > 0`` else ``c_off``
groundhook         ``F = +c_gnd zu'`` (the reaction on the wheel is ``-c_gnd zu'``)
hybrid             ``F = -c (a zs' - (1 - a) zu')`` (``a = 1`` skyhook, ``a = 0`` groundhook)
ADD                ``F = -c v_rel`` with ``c = c_max`` if ``zs'' v_rel > 0`` else ``c_min``
                   (Savaresi et al. 2005)
=================  =====================================================================

Two realisations (``device``):

- ``"mr"`` (semi-active): the vertical MR damper of :mod:`controllers.mr`. The desired force is
  turned into the damper's tension (``-F``), clipped into the passive region (5-51) and
  inverted into a current by Algorithm 5.3.1 (static inverse of the design model by default,
  ``adaptation_gain_per_a4_s = 0``). Commands ``setpoint.damper``.
- ``"hydraulic"`` (active): the vertical hydraulic actuator tracks the force with the adaptive
  law of :mod:`controllers.nes` (piston velocity = ``suspension_velocity_mps``). Commands
  ``setpoint.valve``.

Default gains are for the full-scale quarter car of Tables 5-1/5-3 (ms 315 kg, ks 29.5 kN/m:
critical damping about 6.1 kN s/m).
"""

from __future__ import annotations

import math
from abc import abstractmethod
from typing import ClassVar, Mapping

from controllers.base import (Commands, Controller, DamperCurrentCommand, Parameter,
                              StrutCommand, ValveCommand)
from controllers.checks import finite as _check_finite, lock_position, non_negative as _check_nonnegative
from controllers.mr import AdaptiveCurrentLaw, MrDamperModel
from controllers.nes import TRACKER_PARAMETERS, AdaptiveForceTracker, tracker_diagnostics

#: Standard gravity, m/s^2 per g.
STANDARD_GRAVITY_MPS2 = 9.80665

DEVICES = ("mr", "hydraulic")


def skyhook_force_n(body_velocity_mps: float, damping_n_s_per_m: float) -> float:
    """Continuous skyhook: ``-c_sky zs'``, N (up positive).

    Parameters
    ----------
    body_velocity_mps : float
        Absolute body velocity ``zs'``, m/s, up positive.
    damping_n_s_per_m : float
        ``c_sky``, N s/m.
    """
    return -damping_n_s_per_m * body_velocity_mps


def skyhook_onoff_force_n(body_velocity_mps: float, suspension_velocity_mps: float,
                          on_damping_n_s_per_m: float, off_damping_n_s_per_m: float) -> float:
    """On-off skyhook: ``-c v_rel``, ``c = c_on`` when ``zs' v_rel > 0``, else ``c_off``, N.

    Parameters
    ----------
    body_velocity_mps : float
        ``zs'``, m/s.
    suspension_velocity_mps : float
        Extension rate ``v_rel``, m/s.
    on_damping_n_s_per_m, off_damping_n_s_per_m : float
        ``c_on``, ``c_off``, N s/m.
    """
    on = body_velocity_mps * suspension_velocity_mps > 0
    c = on_damping_n_s_per_m if on else off_damping_n_s_per_m
    return -c * suspension_velocity_mps


def groundhook_force_n(wheel_velocity_mps: float, damping_n_s_per_m: float) -> float:
    """Groundhook: force on the body ``+c_gnd zu'`` (on the wheel ``-c_gnd zu'``), N.

    Parameters
    ----------
    wheel_velocity_mps : float
        Absolute wheel velocity ``zu'``, m/s.
    damping_n_s_per_m : float
        ``c_gnd``, N s/m.
    """
    return damping_n_s_per_m * wheel_velocity_mps


def hybrid_force_n(body_velocity_mps: float, wheel_velocity_mps: float,
                   damping_n_s_per_m: float, skyhook_fraction: float) -> float:
    """Hybrid skyhook-groundhook: ``-c (a zs' - (1 - a) zu')``, N.

    Parameters
    ----------
    body_velocity_mps, wheel_velocity_mps : float
        ``zs'`` and ``zu'``, m/s.
    damping_n_s_per_m : float
        ``c``, N s/m.
    skyhook_fraction : float
        ``a`` in [0, 1]: 1 is skyhook, 0 groundhook.
    """
    a = skyhook_fraction
    return -damping_n_s_per_m * (a * body_velocity_mps - (1.0 - a) * wheel_velocity_mps)


def add_force_n(body_accel_mps2: float, suspension_velocity_mps: float,
                max_damping_n_s_per_m: float, min_damping_n_s_per_m: float) -> float:
    """Acceleration-driven damping: ``-c v_rel``, ``c = c_max`` when ``zs'' v_rel > 0``, N.

    Parameters
    ----------
    body_accel_mps2 : float
        Body acceleration ``zs''``, m/s^2, up positive.
    suspension_velocity_mps : float
        Extension rate ``v_rel``, m/s.
    max_damping_n_s_per_m, min_damping_n_s_per_m : float
        ``c_max``, ``c_min``, N s/m.
    """
    on = body_accel_mps2 * suspension_velocity_mps > 0
    c = max_damping_n_s_per_m if on else min_damping_n_s_per_m
    return -c * suspension_velocity_mps


MR_DEVICE_PARAMETERS = (
    Parameter("max_current_a", 2.0, "A", "largest MR coil current imax"),
    Parameter("adaptation_gain_per_a4_s", 0.0, "A^-4 s^-1",
              "L of Algorithm 5.3.1's update (5-75); 0: static inverse of the design model"),
    Parameter("parameter_bound_n", 2000.0, "N", "projection box of the P2-shape estimate"),
)
_MR_OPTIONS = {p.name for p in MR_DEVICE_PARAMETERS}
_HYDRAULIC_OPTIONS = {p.name for p in TRACKER_PARAMETERS}


class VerticalElementController(Controller):
    """Base of the laws acting through the vertical force element.

    Subclasses set :attr:`law_measurements` and implement :meth:`desired_force_n`.
    ``required_measurements`` and ``produced_commands`` are set per instance from ``device``
    (the class attributes describe the ``"mr"`` realisation).

    Parameters
    ----------
    device : {"mr", "hydraulic"}
        The realisation.
    **device_options : float
        ``"mr"``: ``max_current_a``, ``adaptation_gain_per_a4_s``, ``parameter_bound_n``
        (:data:`MR_DEVICE_PARAMETERS`); ``"hydraulic"``: the keywords of
        :class:`controllers.nes.AdaptiveForceTracker` (:data:`TRACKER_PARAMETERS`).
    """

    law_measurements: ClassVar[tuple[str, ...]] = ()
    strut_command: StrutCommand | None = None

    def __init__(self, device: str = "mr", **device_options: float):
        if device not in DEVICES:
            raise ValueError(f"device must be one of {DEVICES}, got {device!r}")
        self.device = device
        allowed = _MR_OPTIONS if device == "mr" else _HYDRAULIC_OPTIONS
        unknown = sorted(set(device_options) - allowed)
        if unknown:
            raise ValueError(f"unknown {device} option(s) {unknown}; "
                             f"expected some of {sorted(allowed)}")
        strut = ("strut.mode", "strut.position_m") if self.strut_command is not None else ()
        if device == "mr":
            options = {p.name: p.default for p in MR_DEVICE_PARAMETERS}
            options.update(device_options)
            max_current = options["max_current_a"]
            if not (isinstance(max_current, (int, float)) and math.isfinite(max_current)
                    and max_current > 0):
                raise ValueError(f"max_current_a must be a positive number of amperes, "
                                 f"got {max_current!r}")
            self.damper = AdaptiveCurrentLaw(MrDamperModel(max_current_a=float(max_current)),
                                             options["adaptation_gain_per_a4_s"],
                                             options["parameter_bound_n"])
            force = ("vertical_force_n",) if self.damper.adaptation_gain_per_a4_s > 0 else ()
            self.required_measurements = tuple(dict.fromkeys(
                (*self.law_measurements, "suspension_velocity_mps", *force)))
            self.produced_commands = (*strut, "setpoint.damper")
        else:
            self.tracker = AdaptiveForceTracker(**device_options)
            self.required_measurements = tuple(dict.fromkeys(
                (*self.law_measurements, "suspension_velocity_mps", "vertical_force_n")))
            self.produced_commands = (*strut, "setpoint.valve")
            self.driven_valves = ("vertical",)

    @abstractmethod
    def desired_force_n(self, measurements: Mapping[str, float]) -> float:
        """The law's desired force on the body, N (up positive)."""

    def reset(self) -> None:
        if self.device == "mr":
            self.damper.reset()
        else:
            self.tracker.reset()

    def update(self, time_s: float, period_s: float, measurements: Mapping[str, float]) -> Commands:
        desired = self.desired_force_n(measurements)
        velocity = measurements["suspension_velocity_mps"]
        if self.device == "mr":
            force = measurements.get("vertical_force_n")
            step = self.damper.update(-desired, velocity, None if force is None else -force,
                                      period_s)
            diagnostics = {"desired_force_n": desired, "clipped_force_n": -step.clipped_force_n,
                           "tracking_error_n": -step.error_n, "vertical_current_a": step.current_a,
                           "vertical_theta0_n_per_a2": step.theta[0],
                           "vertical_theta1_n_per_a3": step.theta[1],
                           "vertical_theta2_n_per_a4": step.theta[2]}
            setpoint = DamperCurrentCommand(vertical_current_a=step.current_a,
                                            horizontal_current_a=0.0)
        else:
            step = self.tracker.update(desired, measurements["vertical_force_n"], velocity,
                                       period_s)
            diagnostics = {"desired_force_n": desired, **tracker_diagnostics("", step)}
            setpoint = ValveCommand(vertical_current_a=step.current_a, horizontal_current_a=0.0)
        return Commands(strut=self.strut_command, setpoint=setpoint, diagnostics=diagnostics)


class SkyhookController(VerticalElementController):
    """Continuous skyhook ``F = -c_sky zs'`` through the vertical element.

    Parameters
    ----------
    skyhook_damping_n_s_per_m : float
        ``c_sky``, N s/m (>= 0).
    device : {"mr", "hydraulic"}
        Realisation (see :class:`VerticalElementController`).
    **device_options : float
        Options of the realisation.
    """

    name = "skyhook"
    description = "skyhook F = -c_sky zs' through the vertical MR damper (clipped, semi-active)"
    law_measurements = ("body_velocity_mps",)
    required_measurements = ("body_velocity_mps", "suspension_velocity_mps")
    produced_commands = ("setpoint.damper",)
    parameters = (Parameter("skyhook_damping_n_s_per_m", 3000.0, "N s/m", "skyhook coefficient"),
                  *MR_DEVICE_PARAMETERS)

    def __init__(self, skyhook_damping_n_s_per_m: float = 3000.0, device: str = "mr",
                 **device_options: float):
        self.skyhook_damping_n_s_per_m = _check_nonnegative("skyhook_damping_n_s_per_m",
                                                            skyhook_damping_n_s_per_m)
        super().__init__(device, **device_options)

    def desired_force_n(self, measurements: Mapping[str, float]) -> float:
        return skyhook_force_n(measurements["body_velocity_mps"], self.skyhook_damping_n_s_per_m)


class SkyhookOnOffController(VerticalElementController):
    """On-off skyhook: ``c_on`` when ``zs' v_rel > 0``, ``c_off`` otherwise.

    Parameters
    ----------
    on_damping_n_s_per_m, off_damping_n_s_per_m : float
        ``c_on`` and ``c_off``, N s/m (>= 0).
    device : {"mr", "hydraulic"}
        Realisation.
    **device_options : float
        Options of the realisation.
    """

    name = "skyhook-onoff"
    description = "on-off skyhook (c_on if zs' v_rel > 0 else c_off) through the vertical MR damper"
    law_measurements = ("body_velocity_mps", "suspension_velocity_mps")
    required_measurements = ("body_velocity_mps", "suspension_velocity_mps")
    produced_commands = ("setpoint.damper",)
    parameters = (Parameter("on_damping_n_s_per_m", 4000.0, "N s/m", "damping when on"),
                  Parameter("off_damping_n_s_per_m", 300.0, "N s/m", "damping when off"),
                  *MR_DEVICE_PARAMETERS)

    def __init__(self, on_damping_n_s_per_m: float = 4000.0, off_damping_n_s_per_m: float = 300.0,
                 device: str = "mr", **device_options: float):
        self.on_damping_n_s_per_m = _check_nonnegative("on_damping_n_s_per_m", on_damping_n_s_per_m)
        self.off_damping_n_s_per_m = _check_nonnegative("off_damping_n_s_per_m",
                                                        off_damping_n_s_per_m)
        if self.off_damping_n_s_per_m > self.on_damping_n_s_per_m:
            raise ValueError(f"off_damping_n_s_per_m ({off_damping_n_s_per_m!r}) must not exceed "
                             f"on_damping_n_s_per_m ({on_damping_n_s_per_m!r}): the law would be inverted")
        super().__init__(device, **device_options)

    def desired_force_n(self, measurements: Mapping[str, float]) -> float:
        return skyhook_onoff_force_n(measurements["body_velocity_mps"],
                                     measurements["suspension_velocity_mps"],
                                     self.on_damping_n_s_per_m, self.off_damping_n_s_per_m)


class GroundhookController(VerticalElementController):
    """Groundhook ``F = +c_gnd zu'`` (on the body) through the vertical element.

    Parameters
    ----------
    groundhook_damping_n_s_per_m : float
        ``c_gnd``, N s/m (>= 0).
    device : {"mr", "hydraulic"}
        Realisation.
    **device_options : float
        Options of the realisation.
    """

    name = "groundhook"
    description = "groundhook F = c_gnd zu' through the vertical MR damper (clipped, semi-active)"
    law_measurements = ("wheel_velocity_mps",)
    required_measurements = ("wheel_velocity_mps", "suspension_velocity_mps")
    produced_commands = ("setpoint.damper",)
    parameters = (Parameter("groundhook_damping_n_s_per_m", 1500.0, "N s/m",
                            "groundhook coefficient"),
                  *MR_DEVICE_PARAMETERS)

    def __init__(self, groundhook_damping_n_s_per_m: float = 1500.0, device: str = "mr",
                 **device_options: float):
        self.groundhook_damping_n_s_per_m = _check_nonnegative("groundhook_damping_n_s_per_m",
                                                               groundhook_damping_n_s_per_m)
        super().__init__(device, **device_options)

    def desired_force_n(self, measurements: Mapping[str, float]) -> float:
        return groundhook_force_n(measurements["wheel_velocity_mps"],
                                  self.groundhook_damping_n_s_per_m)


class HybridController(VerticalElementController):
    """Hybrid skyhook-groundhook ``F = -c (a zs' - (1 - a) zu')``.

    Parameters
    ----------
    hybrid_damping_n_s_per_m : float
        ``c``, N s/m (>= 0).
    skyhook_fraction : float
        ``a`` in [0, 1].
    device : {"mr", "hydraulic"}
        Realisation.
    **device_options : float
        Options of the realisation.
    """

    name = "hybrid"
    description = ("hybrid skyhook-groundhook F = -c (a zs' - (1 - a) zu') through the vertical "
                   "MR damper")
    law_measurements = ("body_velocity_mps", "wheel_velocity_mps")
    required_measurements = ("body_velocity_mps", "wheel_velocity_mps", "suspension_velocity_mps")
    produced_commands = ("setpoint.damper",)
    parameters = (Parameter("hybrid_damping_n_s_per_m", 3000.0, "N s/m", "hybrid coefficient c"),
                  Parameter("skyhook_fraction", 0.7, "1", "a: 1 skyhook, 0 groundhook"),
                  *MR_DEVICE_PARAMETERS)

    def __init__(self, hybrid_damping_n_s_per_m: float = 3000.0, skyhook_fraction: float = 0.7,
                 device: str = "mr", **device_options: float):
        self.hybrid_damping_n_s_per_m = _check_nonnegative("hybrid_damping_n_s_per_m",
                                                           hybrid_damping_n_s_per_m)
        a = _check_finite("skyhook_fraction", skyhook_fraction)
        if not 0.0 <= a <= 1.0:
            raise ValueError(f"skyhook_fraction must be in [0, 1], got {skyhook_fraction!r}")
        self.skyhook_fraction = a
        super().__init__(device, **device_options)

    def desired_force_n(self, measurements: Mapping[str, float]) -> float:
        return hybrid_force_n(measurements["body_velocity_mps"], measurements["wheel_velocity_mps"],
                              self.hybrid_damping_n_s_per_m, self.skyhook_fraction)


class AddController(VerticalElementController):
    """Acceleration-driven damping: ``c_max`` when ``zs'' v_rel > 0``, ``c_min`` otherwise.

    Parameters
    ----------
    max_damping_n_s_per_m, min_damping_n_s_per_m : float
        ``c_max`` and ``c_min``, N s/m (>= 0).
    device : {"mr", "hydraulic"}
        Realisation.
    **device_options : float
        Options of the realisation.
    """

    name = "add"
    description = ("acceleration-driven damping (c_max if zs'' v_rel > 0 else c_min) through the "
                   "vertical MR damper")
    law_measurements = ("body_accel_g", "suspension_velocity_mps")
    required_measurements = ("body_accel_g", "suspension_velocity_mps")
    produced_commands = ("setpoint.damper",)
    parameters = (Parameter("max_damping_n_s_per_m", 4000.0, "N s/m", "damping c_max"),
                  Parameter("min_damping_n_s_per_m", 300.0, "N s/m", "damping c_min"),
                  *MR_DEVICE_PARAMETERS)

    def __init__(self, max_damping_n_s_per_m: float = 4000.0, min_damping_n_s_per_m: float = 300.0,
                 device: str = "mr", **device_options: float):
        self.max_damping_n_s_per_m = _check_nonnegative("max_damping_n_s_per_m",
                                                        max_damping_n_s_per_m)
        self.min_damping_n_s_per_m = _check_nonnegative("min_damping_n_s_per_m",
                                                        min_damping_n_s_per_m)
        if self.min_damping_n_s_per_m > self.max_damping_n_s_per_m:
            raise ValueError(f"min_damping_n_s_per_m ({min_damping_n_s_per_m!r}) must not exceed "
                             f"max_damping_n_s_per_m ({max_damping_n_s_per_m!r}): the law would be inverted")
        super().__init__(device, **device_options)

    def desired_force_n(self, measurements: Mapping[str, float]) -> float:
        return add_force_n(measurements["body_accel_g"] * STANDARD_GRAVITY_MPS2,
                           measurements["suspension_velocity_mps"], self.max_damping_n_s_per_m,
                           self.min_damping_n_s_per_m)


class SkyhookActiveController(SkyhookController):
    """Table 5-3's constant-stiffness active column: control mass locked, the vertical hydraulic
    actuator tracks the skyhook force ``-c_sky zs'`` with the adaptive law of (5-19, 5-31).

    Parameters
    ----------
    skyhook_damping_n_s_per_m : float
        ``c_sky``, N s/m (>= 0).
    lock_position_m : float
        Position d the control mass is locked at, m.
    **tracker_options : float
        Keywords of :class:`controllers.nes.AdaptiveForceTracker`.
    """

    name = "skyhook-active"
    description = ("control mass locked; vertical hydraulic actuator tracks the skyhook force "
                   "with the adaptive force-tracking law (5-19, 5-31)")
    required_measurements = ("body_velocity_mps", "suspension_velocity_mps", "vertical_force_n")
    produced_commands = ("strut.mode", "strut.position_m", "setpoint.valve")
    parameters = (Parameter("skyhook_damping_n_s_per_m", 3000.0, "N s/m", "skyhook coefficient"),
                  Parameter("lock_position_m", 0.4556, "m", "lock position d of the control mass"),
                  *TRACKER_PARAMETERS)

    def __init__(self, skyhook_damping_n_s_per_m: float = 3000.0, lock_position_m: float = 0.4556,
                 **tracker_options: float):
        self.lock_position_m = lock_position("lock_position_m", lock_position_m)
        self.strut_command = StrutCommand("lock", self.lock_position_m)
        super().__init__(skyhook_damping_n_s_per_m, "hydraulic", **tracker_options)
