"""Full-scale vehicle plants of the simulated backend: the three-DOF variable-stiffness quarter
car of section 4.1.3 with its force elements (chapter 5), and the linear two-DOF quarter car of
section 2.1 with a modulated damper and spring; road profiles played at speed.

Parameters and their provenance: ``sim_backend/vehicle_params.yaml`` (:func:`load_vehicle_params`).
Force elements: :mod:`sim_backend.actuators`.

``kind="full_scale"`` (section 4.1.3, equation 4-2). Generalised coordinates ``q = [ys, theta,
d]``: ``ys`` the height of the wishbone pivot O on the body minus the tire's free radius (the
undeformed tire bottom, i.e. the wheel, is at ``ys + lD sin(theta)``), ``theta`` the lower
wishbone angle (wheel up positive, 0 horizontal), ``d`` the horizontal distance of the strut's
top mount B (the control mass md) from O. The vertical strut (``ks``, ``bs``, free length
derived) joins A at ``lA`` on the wishbone to B at height ``H`` above O::

    ls^2 = H^2 + d^2 + lA^2 - 2 lA d cos(theta) - 2 H lA sin(theta)

Kinetic energy as in M(theta) of 4-2 (only vertical motion of the wheel, assumption 1)::

    T = 1/2 Mt ys'^2 + mu lD cos(theta) ys' theta' + 1/2 (Ic + mu lD^2 cos^2 theta) theta'^2
        + 1/2 md d'^2,       Mt = ms + mu + md

and Lagrange's equations, with ``T_net = ks (ls - l0s) + bs ls' - F_v`` (``F_v`` the vertical
force element, positive extending), the linear tire ``F_t = kt (r - ys - lD sin) + bt (r' - ys'
- lD cos theta')`` (chapter 5: linear, it can pull) and ``F_stop`` the linear bump and rebound
stops between wishbone and body, acting on the wheel beyond ``wheel_bump_travel_m`` /
``wheel_rebound_travel_m`` of ``lD sin(theta)`` (not in 4-2, which assumes the linear range)::

    [ Mt         mu lD c        ] [ys''   ]   [ F_t - Mt g + mu lD s theta'^2                     ]
    [ mu lD c    Ic + mu lD^2 c^2] [theta''] = [ lD c (F_t + F_stop) - mu g lD c + mu lD^2 c s theta'^2
                                                - T_net dls/dtheta                                ]
    md d'' = -T_net dls/dd + F_h + u

``u = -bu d' - ku (d - l0d)`` (4-66) when released; when locked a servo moves d to the lock
position and the lock carries every horizontal force. ``F_h`` is the horizontal force element's
force on md (+d). Force elements (``force_elements``): ``"none"``; ``"hydraulic"`` (one
actuator along the vertical strut, piston velocity ``ls'``, and one on the control mass, piston
velocity ``d'``; states PL, xv each; ``"hydraulic_vertical"`` / ``"hydraulic_horizontal"``: only
that one, the other strut passive, as in the skyhook and NES columns of Table 5-3); ``"mr"`` (one MR damper along the strut, extension
velocity ``ls'``, one between body and control mass, extension velocity ``d'``; state Fh each).

``kind="two_dof"`` (section 2.1, Table 2-1): absolute heights ``zs``, ``zu`` (0 with every spring
at its free length on a flat road), the suspension force on the body
``ms g - k (x1) - c (zs' - zu')`` with ``x1 = zs - zu`` minus its static value, and the linear
tire ``kt (zr - zu) + bt (zr' - zu')``. ``c`` and ``k`` are the modulated coefficients
(:meth:`VehiclePlant.set_modulation`); the static preload ``ms g`` is carried as at nominal
stiffness, so a stiffness change acts on the deflection from static equilibrium as in (2-2).

Integration: semi-implicit Euler at ``integration_rate_hz`` (velocities from the forces at the
start of a substep, then the force elements' states with the new velocities, then positions);
the hydraulic pressure by backward Euler and the spool and MR filter exactly
(:mod:`sim_backend.actuators`). Nothing is random and nothing reads a clock.

The kernels are compiled with numba and cached on disk (:func:`sim_backend.plant._compiled`).
They call the compiled functions of :mod:`sim_backend.actuators`; numba's cache does not notice
edits to another file, so after changing ``actuators.py`` delete
``sim_backend/__pycache__/vehicle.*.nb[ci]`` (or touch this file).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from sim_backend.actuators import (hydraulic_constants, hydraulic_pressure_step, mr_constants,
                                   mr_filter_rate_1_per_s, mr_force_step, mr_max_force_n,
                                   mr_shape, spool_step)
from sim_backend.params import describe_entry, read_param_table
from sim_backend.plant import _compiled, advance_buffer

VEHICLE_PARAMS_PATH = Path(__file__).with_name("vehicle_params.yaml")
PROVENANCES = ("given", "estimated", "numerical")
PLANT_KINDS = ("full_scale", "two_dof")
FORCE_ELEMENTS = ("none", "hydraulic", "hydraulic_vertical", "hydraulic_horizontal", "mr")
#: Which hydraulic actuators each hydraulic variant fits: (vertical, horizontal). An actuator
#: that is not fitted exerts no force (its strut is the passive spring-damper alone).
HYDRAULIC_FITTED = {"hydraulic": (1.0, 1.0), "hydraulic_vertical": (1.0, 0.0),
                    "hydraulic_horizontal": (0.0, 1.0)}
ROAD_KINDS = ("bump", "hump", "sine")
#: 40 mph, the speed of every full-scale road of the dissertation, m/s.
SPEED_40_MPH_MPS = 40.0 * 0.44704
#: A Gaussian hump's "spread" is read as its +-2 sigma width (see :class:`RoadProfile`).
HUMP_SIGMAS_PER_SPREAD = 4.0
#: The hump's centre reaches the tire this many sigmas after the profile starts.
HUMP_LEAD_SIGMAS = 5.0
#: Largest omega * h accepted for the stiffest local modes (semi-implicit Euler is stable
#: below 2; below 0.5 its frequency error stays under 1 %).
MAX_OMEGA_STEP = 0.5


# ====================================================================== parameters
@dataclass(frozen=True)
class VehicleParams:
    """All parameters of the vehicle plants, SI units (the unit is in each name).

    Build it with :func:`load_vehicle_params`; the meaning and provenance of each field is in
    ``sim_backend/vehicle_params.yaml`` (:func:`describe_vehicle_params`). The ``mr_*`` numbers
    of Table 5-4 are stored as printed; :func:`sim_backend.actuators.mr_constants` converts them
    with ``mr_force_unit_n`` and ``mr_velocity_unit_m_per_s``.
    """

    body_mass_kg: float
    wheel_mass_kg: float
    strut_stiffness_n_per_m: float
    strut_damping_n_s_per_m: float
    tire_stiffness_n_per_m: float
    tire_damping_n_s_per_m: float
    gravity_m_per_s2: float
    modulated_damping_min_n_s_per_m: float
    modulated_damping_max_n_s_per_m: float
    modulated_stiffness_min_n_per_m: float
    modulated_stiffness_max_n_per_m: float
    control_mass_kg: float
    arm_inertia_kg_m2: float
    arm_wheel_length_m: float
    arm_strut_length_m: float
    strut_mount_height_m: float
    design_control_position_m: float
    wheel_bump_travel_m: float
    wheel_rebound_travel_m: float
    wheel_stop_stiffness_n_per_m: float
    horizontal_strut_stiffness_n_per_m: float
    horizontal_strut_damping_n_s_per_m: float
    hydraulic_alpha_n_per_m5: float
    hydraulic_beta_1_per_s: float
    hydraulic_gamma_n_per_m2_5_kg0_5: float
    valve_time_constant_s: float
    supply_pressure_pa: float
    piston_area_m2: float
    valve_gain_m_per_a: float
    relief_pressure_pa: float
    mr_a0: float
    mr_a1: float
    mr_a2: float
    mr_a3: float
    mr_a4: float
    mr_b0: float
    mr_b1: float
    mr_b2: float
    mr_v0: float
    mr_h0: float
    mr_h1: float
    mr_h2: float
    mr_force_bias: float
    mr_max_current_a: float
    mr_force_unit_n: float
    mr_velocity_unit_m_per_s: float
    strut_lock_speed_m_per_s: float
    servo_gain_1_per_s: float
    integration_rate_hz: float

    def derived(self) -> dict[str, float]:
        """Quantities derived from the parameters (SI units).

        Returns
        -------
        dict
            Three-DOF car: ``strut_static_length_m``, ``strut_static_force_n`` (tension
            positive: negative, the strut is compressed), ``strut_free_length_m`` (l0s),
            ``horizontal_free_position_m`` (l0d of 4-66), ``static_tire_force_n``
            (``(ms + mu + md) g``). The free lengths put the passive equilibrium (no force
            elements, released, flat road) at theta = 0, d = ``design_control_position_m``.
            Two-DOF car: ``two_dof_spring_deflection_m`` (``ms g / ks``, compression) and
            ``two_dof_tire_deflection_m`` (``(ms + mu) g / kt``).
        """
        g = self.gravity_m_per_s2
        la, ld, h, d0 = (self.arm_strut_length_m, self.arm_wheel_length_m,
                         self.strut_mount_height_m, self.design_control_position_m)
        ls0 = math.sqrt((d0 - la) ** 2 + h ** 2)
        dls_dtheta = -la * h / ls0
        dls_dd = (d0 - la) / ls0
        total = self.body_mass_kg + self.wheel_mass_kg + self.control_mass_kg
        # moment about O at theta = 0 with the tire carrying the total weight:
        # lD W - mu g lD - T dls/dtheta = 0
        tension = (ld * total * g - self.wheel_mass_kg * g * ld) / dls_dtheta
        # horizontal balance of the control mass: -T dls/dd - ku (d0 - l0d) = 0
        free_position = d0 + tension * dls_dd / self.horizontal_strut_stiffness_n_per_m
        return {
            "strut_static_length_m": ls0,
            "strut_static_force_n": tension,
            "strut_free_length_m": ls0 - tension / self.strut_stiffness_n_per_m,
            "horizontal_free_position_m": free_position,
            "static_tire_force_n": total * g,
            "two_dof_spring_deflection_m": self.body_mass_kg * g / self.strut_stiffness_n_per_m,
            "two_dof_tire_deflection_m": (self.body_mass_kg + self.wheel_mass_kg) * g
            / self.tire_stiffness_n_per_m,
        }


_FIELD_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(VehicleParams))
#: Parameters that may take any sign (polynomial coefficients, the velocity offset, the bias).
_ANY_SIGN = frozenset({"mr_a0", "mr_a1", "mr_a2", "mr_a3", "mr_a4", "mr_h1", "mr_h2", "mr_v0",
                       "mr_force_bias"})
#: Parameters that may be zero (dampers, the shape function's b1).
_NON_NEGATIVE = frozenset({"strut_damping_n_s_per_m", "tire_damping_n_s_per_m",
                           "horizontal_strut_damping_n_s_per_m", "mr_b1",
                           "wheel_stop_stiffness_n_per_m"})


def vehicle_param_names() -> tuple[str, ...]:
    """Names of all vehicle parameters (the fields of :class:`VehicleParams`), in file order.

    Returns
    -------
    tuple of str
        Valid keys for the ``overrides`` of :func:`load_vehicle_params`.
    """
    return _FIELD_NAMES


def _read_table(path: Path | None = None) -> dict[str, dict[str, Any]]:
    return read_param_table(path or VEHICLE_PARAMS_PATH, _FIELD_NAMES, PROVENANCES)


def describe_vehicle_params(name: str | None = None, path: Path | None = None) -> dict[str, Any]:
    """Provenance of one vehicle parameter, or of all of them.

    Parameters
    ----------
    name : str, optional
        A parameter name; None returns a dict of every parameter.
    path : Path, optional
        Another parameter file of the same layout (default ``vehicle_params.yaml``).

    Returns
    -------
    dict
        For one name: ``value`` (float), ``unit``, ``provenance``, ``note``. For None:
        ``{name: that dict}``.

    Raises
    ------
    ValueError
        If `name` is not a vehicle parameter.
    """
    table = _read_table(path)
    if name is None:
        return {n: describe_entry(table[n]) for n in _FIELD_NAMES}
    if name not in table:
        raise ValueError(f"unknown vehicle parameter {name!r}; valid: {', '.join(_FIELD_NAMES)}")
    return describe_entry(table[name])


def load_vehicle_params(overrides: Mapping[str, float] | None = None,
                        path: Path | None = None) -> VehicleParams:
    """Read the vehicle parameters, optionally overriding some of them.

    Parameters
    ----------
    overrides : mapping of str to float, optional
        ``{parameter name: value in its unit}`` replacing the file's values.
    path : Path, optional
        Another parameter file of the same layout (default ``vehicle_params.yaml``).

    Returns
    -------
    VehicleParams
        Frozen parameter set.

    Raises
    ------
    ValueError
        If an override names no vehicle parameter (the message lists the valid names), a value
        is not finite, a mass, length, stiffness or rate is not positive, a damping is
        negative, a modulation range is empty, P1(i) (5-43) or P2(i) (5-39) is not positive
        over ``[0, imax]`` (5-44), ``mr_b0 <= 1``, the relief pressure is below the supply pressure, or the
        integration rate is too low for the stiffest modes.
    """
    table = _read_table(path)
    values = {n: float(table[n]["value"]) for n in _FIELD_NAMES}
    for name, value in (overrides or {}).items():
        if name not in values:
            raise ValueError(f"unknown vehicle parameter {name!r}; valid: {', '.join(_FIELD_NAMES)}")
        values[name] = float(value)
    for name, value in values.items():
        if not math.isfinite(value):
            raise ValueError(f"vehicle parameter {name} = {value} is not finite")
        if name in _NON_NEGATIVE and value < 0.0:
            raise ValueError(f"vehicle parameter {name} = {value} must be >= 0")
        if name not in _ANY_SIGN and name not in _NON_NEGATIVE and value <= 0.0:
            raise ValueError(f"vehicle parameter {name} = {value} must be > 0")
    for low, high in (("modulated_damping_min_n_s_per_m", "modulated_damping_max_n_s_per_m"),
                      ("modulated_stiffness_min_n_per_m", "modulated_stiffness_max_n_per_m")):
        if values[low] > values[high]:
            raise ValueError(f"vehicle parameter {low} = {values[low]} exceeds {high} = {values[high]}")
    if values["relief_pressure_pa"] < values["supply_pressure_pa"]:
        raise ValueError(f"vehicle parameter relief_pressure_pa = {values['relief_pressure_pa']} "
                         f"must be >= supply_pressure_pa = {values['supply_pressure_pa']}")
    imax = values["mr_max_current_a"]
    for i in np.linspace(0.0, imax, 201):
        p1 = values["mr_h0"] + values["mr_h1"] * i + values["mr_h2"] * i * i
        if p1 <= 0.0:
            raise ValueError(f"MR filter rate P1({i:.3f} A) = {p1:.4g} 1/s must be > 0 (5-44)")
        p2 = sum(values[f"mr_a{j}"] * i ** j for j in range(5))
        if p2 <= 0.0:  # a damper that pushes with the motion: not a passive MR damper
            raise ValueError(f"MR damper force P2({i:.3f} A) = {p2:.4g} N must be > 0 (5-39); "
                             "check mr_a0..mr_a4")
    if not values["mr_b0"] > 1.0:
        raise ValueError(f"vehicle parameter mr_b0 = {values['mr_b0']} must be > 1 (Sb, 5-40, would "
                         "not increase with the velocity)")
    params = VehicleParams(**values)
    _check_integration_rate(params)
    return params


def stiff_modes_rad_s(params: VehicleParams) -> dict[str, float]:
    """Angular frequencies of the stiffest local modes the integrator must follow, rad/s.

    Parameters
    ----------
    params : VehicleParams
        Parameter set.

    Returns
    -------
    dict
        ``{description: omega}``: the tire on the wheel (with the stiffest modulated spring),
        the wheel's bump stop (with the tire), the hydraulic oil column ``alpha A^2`` on the
        control mass and (through the motion ratio ``lA / lD``) on the wheel, and the MR damper
        at ``imax`` on the same masses (the filter 5-46 around the steepest slope of ``Sb P2``,
        at ``vr = 0``: ``omega^2 = P1 c / m``).
    """
    p = params
    mr = mr_constants(p)
    ratio2 = (p.arm_strut_length_m / p.arm_wheel_length_m) ** 2
    oil = p.hydraulic_alpha_n_per_m5 * p.piston_area_m2 ** 2
    imax = p.mr_max_current_a
    slope = float(mr[7] * math.log(mr[5]))          # dSb/dv at vr = 0, s/m
    mr_rate = float(mr_filter_rate_1_per_s(imax, mr)) * slope * float(mr_max_force_n(imax, mr))
    k_two_dof = max(p.strut_stiffness_n_per_m, p.modulated_stiffness_max_n_per_m)
    return {
        "tire on the wheel": math.sqrt((p.tire_stiffness_n_per_m + k_two_dof) / p.wheel_mass_kg),
        "wheel stop on the wheel": math.sqrt(
            (p.wheel_stop_stiffness_n_per_m + p.tire_stiffness_n_per_m) / p.wheel_mass_kg),
        "hydraulic oil column on the control mass": math.sqrt(oil / p.control_mass_kg),
        "hydraulic oil column on the wheel": math.sqrt(oil * ratio2 / p.wheel_mass_kg),
        "MR damper at imax on the control mass": math.sqrt(mr_rate / p.control_mass_kg),
        "MR damper at imax on the wheel": math.sqrt(mr_rate * ratio2 / p.wheel_mass_kg),
    }


def _check_integration_rate(params: VehicleParams) -> None:
    """Refuse parameters whose stiffest modes the fixed integration step cannot follow."""
    h = 1.0 / params.integration_rate_hz
    for label, omega in stiff_modes_rad_s(params).items():
        if omega * h > MAX_OMEGA_STEP:
            raise ValueError(
                f"integration_rate_hz {params.integration_rate_hz:g} is too low for the {label} "
                f"(omega h = {omega * h:.2f} > {MAX_OMEGA_STEP}); it needs at least "
                f"{omega / MAX_OMEGA_STEP:.0f} Hz")
    if params.servo_gain_1_per_s * h >= 1.0:
        raise ValueError(f"servo_gain_1_per_s {params.servo_gain_1_per_s:g} must stay below "
                         f"integration_rate_hz {params.integration_rate_hz:g}")


# ====================================================================== roads
@dataclass(frozen=True)
class RoadProfile:
    """A road profile played at the tire from a start time (:meth:`VehiclePlant.set_road`).

    Parameters
    ----------
    kind : str
        ``"bump"``, ``"hump"`` or ``"sine"``.
    height_m : float, optional
        Bump or hump height, m (bump: required; hump: default 0.25, section 2.5.1).
    length_m, duration_s : float, optional
        Bump: its length along the road, m, or its duration at ``speed_mps``, s (exactly one).
    spread_m : float, optional
        Hump: its spread, m (default 3.5, section 2.5.1), read as the +-2 sigma width.
    speed_mps : float, optional
        Bump and hump: vehicle speed, m/s (default 40 mph = 17.8816 m/s).
    amplitude_m, frequency_hz : float, optional
        Sine: amplitude, m, and frequency, Hz (both required).

    Notes
    -----
    With ``tau = t - t0`` the time since the start (r = 0 before it):

    - bump: the text gives no shape; a one-period (1 - cos) bump
      ``r = h/2 (1 - cos(2 pi v tau / L))`` for ``0 <= tau <= L / v``, 0 after;
    - hump: Gaussian ``r = h exp(-(x - xc)^2 / (2 sigma^2))``, ``x = v tau``, ``sigma = spread /
      4`` (so the hump exceeds 5 % of its height over 4.3 m, the "length of about 4 m" of line
      2125), its centre ``xc = 5 sigma`` after the start (``r(t0) = 3.7e-6 h``);
    - sine: ``r = A sin(2 pi f tau)``.

    r, r' and r'' are evaluated analytically inside the plant's kernel.
    """

    kind: str
    height_m: float | None = None
    length_m: float | None = None
    duration_s: float | None = None
    spread_m: float | None = None
    speed_mps: float | None = None
    amplitude_m: float | None = None
    frequency_hz: float | None = None

    def __post_init__(self):
        if self.kind not in ROAD_KINDS:
            raise ValueError(f"road kind {self.kind!r} unknown; expected one of {ROAD_KINDS}")
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "kind"}
        for name, value in fields.items():
            if value is not None and not math.isfinite(float(value)):
                raise ValueError(f"road {name} must be finite, got {value}")
        allowed = {"bump": {"height_m", "length_m", "duration_s", "speed_mps"},
                   "hump": {"height_m", "spread_m", "speed_mps"},
                   "sine": {"amplitude_m", "frequency_hz"}}[self.kind]
        stray = [n for n, v in fields.items() if v is not None and n not in allowed]
        if stray:
            raise ValueError(f"a {self.kind} road takes no {', '.join(stray)}")
        set_ = lambda name, value: object.__setattr__(self, name, float(value))  # noqa: E731
        if self.kind in ("bump", "hump"):
            speed = SPEED_40_MPH_MPS if self.speed_mps is None else float(self.speed_mps)
            if not speed > 0.0:
                raise ValueError(f"road speed_mps must be > 0, got {self.speed_mps}")
            set_("speed_mps", speed)
        if self.kind == "bump":
            if self.height_m is None:
                raise ValueError("a bump road needs height_m")
            set_("height_m", self.height_m)
            if (self.length_m is None) == (self.duration_s is None):
                raise ValueError("a bump road needs exactly one of length_m and duration_s")
            if self.length_m is not None:
                if not self.length_m > 0.0:
                    raise ValueError(f"bump length_m must be > 0, got {self.length_m}")
                set_("length_m", self.length_m)
                set_("duration_s", self.length_m / self.speed_mps)
            else:
                if not self.duration_s > 0.0:
                    raise ValueError(f"bump duration_s must be > 0, got {self.duration_s}")
                set_("duration_s", self.duration_s)
                set_("length_m", self.duration_s * self.speed_mps)
        elif self.kind == "hump":
            set_("height_m", 0.25 if self.height_m is None else self.height_m)
            spread = 3.5 if self.spread_m is None else float(self.spread_m)
            if not spread > 0.0:
                raise ValueError(f"hump spread_m must be > 0, got {self.spread_m}")
            set_("spread_m", spread)
        else:
            if self.amplitude_m is None or self.frequency_hz is None:
                raise ValueError("a sine road needs amplitude_m and frequency_hz")
            if not self.frequency_hz > 0.0:
                raise ValueError(f"sine frequency_hz must be > 0, got {self.frequency_hz}")
            set_("amplitude_m", self.amplitude_m)
            set_("frequency_hz", self.frequency_hz)

    @property
    def sigma_m(self) -> float:
        """Hump: the Gaussian's standard deviation ``spread / 4``, m (nan for other kinds)."""
        return self.spread_m / HUMP_SIGMAS_PER_SPREAD if self.kind == "hump" else math.nan

    @property
    def active_duration_s(self) -> float:
        """Time from the start until the road is flat again, s (bump: L / v; hump: 10 sigma / v;
        sine: inf)."""
        if self.kind == "bump":
            return self.duration_s
        if self.kind == "hump":
            return 2.0 * HUMP_LEAD_SIGMAS * self.sigma_m / self.speed_mps
        return math.inf

    def kernel_array(self, start_time_s: float) -> np.ndarray:
        """The road as the kernel reads it: ``[code, t0, p1, p2, p3]`` (see :func:`_road`)."""
        t0 = float(start_time_s)
        if self.kind == "bump":
            omega = 2.0 * math.pi * self.speed_mps / self.length_m
            return np.array([1.0, t0, self.height_m, omega, self.duration_s])
        if self.kind == "hump":
            sigma_t = self.sigma_m / self.speed_mps
            return np.array([2.0, t0, self.height_m, HUMP_LEAD_SIGMAS * sigma_t, sigma_t])
        return np.array([3.0, t0, self.amplitude_m, 2.0 * math.pi * self.frequency_hz, 0.0])

    def evaluate(self, time_s: float, start_time_s: float = 0.0) -> tuple[float, float, float]:
        """Road height, velocity and acceleration at ``time_s`` (the kernel's own function).

        Parameters
        ----------
        time_s : float
            Time, s.
        start_time_s : float
            Start time of the profile, s.

        Returns
        -------
        tuple of float
            ``(r_m, r_mps, r_mps2)``.
        """
        r, rd, rdd = _road(float(time_s), self.kernel_array(start_time_s))
        return float(r), float(rd), float(rdd)


_FLAT_ROAD = np.zeros(5)


@_compiled
def _road(t, road):
    """Road height, velocity and acceleration at time ``t`` for the array of
    :meth:`RoadProfile.kernel_array` (code 0 flat, 1 bump, 2 hump, 3 sine)."""
    code = road[0]
    tau = t - road[1]
    if code == 0.0 or tau < 0.0:
        return 0.0, 0.0, 0.0
    if code == 1.0:
        if tau > road[4]:
            return 0.0, 0.0, 0.0
        half, w = 0.5 * road[2], road[3]
        return (half * (1.0 - math.cos(w * tau)), half * w * math.sin(w * tau),
                half * w * w * math.cos(w * tau))
    if code == 2.0:
        sig = road[4]
        u = (tau - road[3]) / sig
        e = road[2] * math.exp(-0.5 * u * u)
        return e, -e * u / sig, e * (u * u - 1.0) / (sig * sig)
    amp, w = road[2], road[3]
    return amp * math.sin(w * tau), amp * w * math.cos(w * tau), -amp * w * w * math.sin(w * tau)


# ====================================================================== two-DOF frequency response
def two_dof_frequency_response(frequency_hz: Any, params: VehicleParams | None = None,
                               damping_n_s_per_m: float | None = None,
                               stiffness_n_per_m: float | None = None) -> dict[str, np.ndarray]:
    """Analytic frequency response of the linear passive two-DOF quarter car (section 2.1).

    ``[ms s^2 + c s + k, -(c s + k); -(c s + k), mu s^2 + (c + bt) s + k + kt] [Zs, Zu] =
    [0, (kt + bt s) Zr]`` at ``s = j 2 pi f``.

    Parameters
    ----------
    frequency_hz : array_like
        Frequencies, Hz (> 0).
    params : VehicleParams, optional
        Parameter set (default: the file's).
    damping_n_s_per_m, stiffness_n_per_m : float, optional
        Suspension damping and stiffness (default the nominal ``strut_*`` values).

    Returns
    -------
    dict of numpy.ndarray (complex)
        Per metre of road height: ``body_accel`` (m/s^2 per m), ``wheel_accel`` (m/s^2 per m),
        ``body_displacement``, ``suspension_deflection`` (zs - zu), ``tire_deflection``
        (zu - zr), dimensionless.
    """
    p = params if params is not None else load_vehicle_params()
    f = np.atleast_1d(np.asarray(frequency_hz, dtype=float))
    c = p.strut_damping_n_s_per_m if damping_n_s_per_m is None else float(damping_n_s_per_m)
    k = p.strut_stiffness_n_per_m if stiffness_n_per_m is None else float(stiffness_n_per_m)
    ms, mu, kt, bt = p.body_mass_kg, p.wheel_mass_kg, p.tire_stiffness_n_per_m, p.tire_damping_n_s_per_m
    s = 2j * np.pi * f
    a11 = ms * s ** 2 + c * s + k
    a12 = -(c * s + k)
    a22 = mu * s ** 2 + (c + bt) * s + k + kt
    rhs = kt + bt * s
    det = a11 * a22 - a12 * a12
    zs = -a12 * rhs / det
    zu = a11 * rhs / det
    return {"body_accel": s ** 2 * zs, "wheel_accel": s ** 2 * zu, "body_displacement": zs,
            "suspension_deflection": zs - zu, "tire_deflection": zu - 1.0}


# ====================================================================== the plant
# full-scale vector: state, outputs of the last substep, commands, time
_F_X = slice(0, 10)     # ys, ys', theta, theta', d, d', e0, e1, e2, e3 (force element states)
_F_OUT = slice(10, 19)  # body, wheel, road accel; tire force; strut tension; vertical element
                        # force; horizontal element force; horizontal strut / lock force; ls'
_F_LOCKED, _F_LOCK_M, _F_CUR_V, _F_CUR_H, _F_TIME = range(19, 24)
_F_LEN = 24
# two-DOF vector
_T_X = slice(0, 4)      # zs, zs', zu, zu'
_T_OUT = slice(4, 9)    # body, wheel, road accel; suspension force (from static); tire force
_T_DAMP, _T_STIFF, _T_TIME = range(9, 12)
_T_LEN = 12

_ELEMENT_CODES = {"none": 0.0, "hydraulic": 1.0, "hydraulic_vertical": 1.0,
                  "hydraulic_horizontal": 1.0, "mr": 2.0}

#: Order of the full-scale kernel's constants (must match its unpacking line).
_FULL_CONSTANTS = ("g", "mt", "md", "ld", "la", "hh", "ic", "mld", "ks", "bs", "l0s", "z_bump",
                   "z_rebound", "kstop", "ku", "bu", "l0d", "kt", "bt", "k_servo", "v_lock",
                   "elem")
_TWO_DOF_CONSTANTS = ("ms", "mu", "kt", "bt", "x1s", "g")


@_compiled
def _integrate_full(n, dt, each, v, prm, road, hyd, mr, accel):
    """Run ``n`` semi-implicit Euler substeps of the three-DOF car on the vector ``v`` (in place).

    ``v``: layout ``_F_X``, ``_F_OUT``, commands, time; ``prm``: ``_FULL_CONSTANTS``; ``road``:
    :meth:`RoadProfile.kernel_array`; ``hyd``, ``mr``: the actuator constants. ``each`` false:
    substeps of ``dt / n`` and the time advanced by ``dt`` at the end (one ``step(dt)``); true:
    substeps of ``dt``, the time advanced by ``dt`` after each and the body, wheel and road
    accelerations of substep ``i`` written to column ``i`` of ``accel``.
    """
    (g, mt, md, ld, la, hh, ic, mld, ks, bs, l0s, z_bump, z_rebound, kstop, ku, bu, l0d, kt, bt,
     k_servo, v_lock, elem) = prm
    sin, cos, sqrt = math.sin, math.cos, math.sqrt
    ys, vys, th, vth, d, vd, e0, e1, e2, e3 = (v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7],
                                               v[8], v[9])
    locked = v[_F_LOCKED] != 0.0
    target = v[_F_LOCK_M]
    cur_v = v[_F_CUR_V]
    cur_h = v[_F_CUR_H]
    t = v[_F_TIME]
    h = dt if each else dt / n
    tr = t
    hydraulic = elem == 1.0
    damper = elem == 2.0
    decay_v = decay_h = 0.0
    if hydraulic:
        decay_v = math.exp(-h / hyd[3])
        decay_h = decay_v
    elif damper:
        decay_v = math.exp(-mr_filter_rate_1_per_s(cur_v, mr) * h)
        decay_h = math.exp(-mr_filter_rate_1_per_s(cur_h, mr) * h)
    fbias = mr[12]
    area = hyd[5]
    ays = ath = ad = ft = ten = fv = fh = fu = lsdot = rdd = 0.0
    s = sin(th)
    c = cos(th)
    for i in range(n):
        r, rd, rdd = _road(tr, road)
        # vertical strut A-B
        dx = d - la * c
        dy = hh - la * s
        ls = sqrt(dx * dx + dy * dy)
        lsth = la * (d * s - hh * c) / ls
        lsd = dx / ls
        lsdot = lsth * vth + lsd * vd
        # force elements: fv extends the strut, fh pushes the control mass towards +d
        if hydraulic:
            fv = area * e0
            fh = area * e2
        elif damper:
            fv = -(e0 + fbias)
            fh = -(e2 + fbias)
        ten = ks * (ls - l0s) + bs * lsdot
        tnet = ten - fv
        # bump / rebound stop between wishbone and body: force on the wheel, up positive
        zrel = ld * s
        fstop = 0.0
        if zrel > z_bump:
            fstop = -kstop * (zrel - z_bump)
        elif zrel < -z_rebound:
            fstop = -kstop * (zrel + z_rebound)
        # linear tire
        ft = kt * (r - ys - ld * s) + bt * (rd - vys - ld * c * vth)
        # control mass
        if locked:
            vnew = k_servo * (target - d)
            if vnew > v_lock:
                vnew = v_lock
            elif vnew < -v_lock:
                vnew = -v_lock
            ad = (vnew - vd) / h
            fu = md * ad + tnet * lsd - fh
        else:
            fu = -bu * vd - ku * (d - l0d)
            ad = (fu + fh - tnet * lsd) / md
        # body and wishbone: M(theta) [ys'', theta''] = [f1, f2]  (4-2)
        mc = mld * c
        jth = ic + mld * ld * c * c
        w2 = vth * vth
        f1 = ft - mt * g + mld * s * w2
        f2 = ld * c * (ft + fstop) - mc * g + mld * ld * c * s * w2 - tnet * lsth
        det = mt * jth - mc * mc
        ays = (jth * f1 - mc * f2) / det
        ath = (mt * f2 - mc * f1) / det
        awh = ays + ld * (c * ath - s * w2)
        # semi-implicit Euler: velocities, then the elements with the new velocities, positions
        vys += ays * h
        vth += ath * h
        vd += ad * h
        if hydraulic:
            if hyd[8] != 0.0:
                e1 = spool_step(e1, cur_v, decay_v, hyd)
                e0 = hydraulic_pressure_step(e0, e1, lsth * vth + lsd * vd, h, hyd)
            if hyd[9] != 0.0:
                e3 = spool_step(e3, cur_h, decay_h, hyd)
                e2 = hydraulic_pressure_step(e2, e3, vd, h, hyd)
        elif damper:
            e0 = mr_force_step(e0, lsth * vth + lsd * vd, cur_v, decay_v, mr)
            e2 = mr_force_step(e2, vd, cur_h, decay_h, mr)
        ys += vys * h
        th += vth * h
        d += vd * h
        s = sin(th)
        c = cos(th)
        if each:
            t += dt
            tr = t
            accel[0, i] = ays
            accel[1, i] = awh
            accel[2, i] = rdd
        else:
            tr += h
        if i == n - 1:
            v[11] = awh
    if not each:
        t += dt
    v[0] = ys
    v[1] = vys
    v[2] = th
    v[3] = vth
    v[4] = d
    v[5] = vd
    v[6] = e0
    v[7] = e1
    v[8] = e2
    v[9] = e3
    v[10] = ays
    v[12] = rdd
    v[13] = ft
    v[14] = ten
    v[15] = fv
    v[16] = fh
    v[17] = fu
    v[18] = lsdot
    v[_F_TIME] = t


@_compiled
def _integrate_two_dof(n, dt, each, v, prm, road, accel):
    """Run ``n`` semi-implicit Euler substeps of the two-DOF car on ``v`` (layout ``_T_*``);
    ``each`` as in :func:`_integrate_full`."""
    ms, mu, kt, bt, x1s, g = prm
    zs, vzs, zu, vzu = v[0], v[1], v[2], v[3]
    cdamp = v[_T_DAMP]
    kspring = v[_T_STIFF]
    t = v[_T_TIME]
    h = dt if each else dt / n
    tr = t
    azs = azu = rdd = fs = ft = 0.0
    for i in range(n):
        r, rd, rdd = _road(tr, road)
        fs = -kspring * (zs - zu - x1s) - cdamp * (vzs - vzu)
        ft = kt * (r - zu) + bt * (rd - vzu)
        azs = fs / ms
        azu = (ft - ms * g - fs - mu * g) / mu
        vzs += azs * h
        vzu += azu * h
        zs += vzs * h
        zu += vzu * h
        if each:
            t += dt
            tr = t
            accel[0, i] = azs
            accel[1, i] = azu
            accel[2, i] = rdd
        else:
            tr += h
    if not each:
        t += dt
    v[0] = zs
    v[1] = vzs
    v[2] = zu
    v[3] = vzu
    v[4] = azs
    v[5] = azu
    v[6] = rdd
    v[7] = fs
    v[8] = ft
    v[_T_TIME] = t


class VehiclePlant:
    """A full-scale quarter car advanced in fixed steps (see the module notes for the models).

    Parameters
    ----------
    params : VehicleParams, optional
        Parameters (default :func:`load_vehicle_params` without overrides).
    kind : str
        ``"full_scale"`` (three-DOF variable-stiffness car, section 4.1.3) or ``"two_dof"``
        (linear two-DOF car, section 2.1).
    force_elements : str
        Full scale: ``"none"``, ``"hydraulic"`` or ``"mr"``. The two-DOF car has its
        modulated damper and spring instead and takes only ``"none"``.

    Notes
    -----
    Start state (and :meth:`reset_to_equilibrium`): the static equilibrium under gravity on a
    flat road, control mass released, valve and damper currents zero, modulation nominal,
    force elements in their steady state at rest, ``time_s = 0``.

    Full scale with ``"hydraulic"``: at zero valve current the closed valve locks the oil
    column (``alpha A^2`` = 5.1e6 N/m, relaxing with ``beta`` = 1 1/s): the actuators stiffen
    the suspension until a controller drives the valves. With ``"mr"`` Table 5-4's offset
    ``v0`` makes each damper push with ``-Sb(0) P2(i)`` = 45 N at 0 A at rest; the equilibrium
    includes that force at 0 A (the control mass then rests 2.1 mm off 45.56 cm).
    """

    def __init__(self, params: VehicleParams | None = None, kind: str = "full_scale",
                 force_elements: str = "none"):
        if kind not in PLANT_KINDS:
            raise ValueError(f"plant kind {kind!r} unknown; expected one of {PLANT_KINDS}")
        if force_elements not in FORCE_ELEMENTS:
            raise ValueError(f"force_elements {force_elements!r} unknown; expected one of "
                             f"{FORCE_ELEMENTS}")
        if kind == "two_dof" and force_elements != "none":
            raise ValueError(f"the two_dof plant has modulated elements, not force_elements "
                             f"{force_elements!r}")
        self.params = params if params is not None else load_vehicle_params()
        self.kind = kind
        self.force_elements = force_elements
        p = self.params
        self.integration_rate_hz = float(p.integration_rate_hz)
        self._substep_s = 1.0 / self.integration_rate_hz
        self._derived = p.derived()
        # the hydraulic constants plus which actuators are fitted (kernel reads hyd[8], hyd[9])
        self._hyd = np.append(hydraulic_constants(p), HYDRAULIC_FITTED.get(force_elements, (0.0, 0.0)))
        self._mr = mr_constants(p)
        self._road = _FLAT_ROAD.copy()
        self.road_profile: RoadProfile | None = None
        self.road_start_s = 0.0
        self._no_samples = np.empty((3, 0))
        if kind == "full_scale":
            self._v = np.zeros(_F_LEN)
            self._prm = self._full_constants()
        else:
            self._v = np.zeros(_T_LEN)
            self._prm = np.array([p.body_mass_kg, p.wheel_mass_kg, p.tire_stiffness_n_per_m,
                                  p.tire_damping_n_s_per_m,
                                  -self._derived["two_dof_spring_deflection_m"],
                                  p.gravity_m_per_s2])
        self._eq = self._solve_equilibrium()
        self.reset_to_equilibrium()
        # compile or load the kernel now, not inside the first step of a run (a scratch vector)
        self._kernel(1, self._substep_s, True, self._v.copy(), np.empty((3, 1)))

    # ------------------------------------------------------------------ kernel plumbing
    def _full_constants(self) -> np.ndarray:
        p, dv = self.params, self._derived
        mt = p.body_mass_kg + p.wheel_mass_kg + p.control_mass_kg
        values = {
            "g": p.gravity_m_per_s2, "mt": mt, "md": p.control_mass_kg,
            "ld": p.arm_wheel_length_m, "la": p.arm_strut_length_m, "hh": p.strut_mount_height_m,
            "ic": p.arm_inertia_kg_m2, "mld": p.wheel_mass_kg * p.arm_wheel_length_m,
            "ks": p.strut_stiffness_n_per_m, "bs": p.strut_damping_n_s_per_m,
            "l0s": dv["strut_free_length_m"], "z_bump": p.wheel_bump_travel_m,
            "z_rebound": p.wheel_rebound_travel_m, "kstop": p.wheel_stop_stiffness_n_per_m,
            "ku": p.horizontal_strut_stiffness_n_per_m,
            "bu": p.horizontal_strut_damping_n_s_per_m, "l0d": dv["horizontal_free_position_m"],
            "kt": p.tire_stiffness_n_per_m, "bt": p.tire_damping_n_s_per_m,
            "k_servo": p.servo_gain_1_per_s, "v_lock": p.strut_lock_speed_m_per_s,
            "elem": _ELEMENT_CODES[self.force_elements],
        }
        return np.array([float(values[name]) for name in _FULL_CONSTANTS], dtype=np.float64)

    def _kernel(self, n: int, dt: float, each: bool, v: np.ndarray, accel: np.ndarray) -> None:
        if self.kind == "full_scale":
            _integrate_full(n, dt, each, v, self._prm, self._road, self._hyd, self._mr, accel)
        else:
            _integrate_two_dof(n, dt, each, v, self._prm, self._road, accel)

    @property
    def has_control_mass(self) -> bool:
        """True for the full-scale car (a control mass that can be locked), False for two-DOF."""
        return self.kind == "full_scale"

    # ------------------------------------------------------------------ commands
    def set_strut_lock(self, position_m: float | None) -> None:
        """Lock the control mass at ``position_m`` (m, the coordinate d), or release it (None).

        Locked: a servo moves d towards the target at most ``strut_lock_speed_m_per_s``
        (velocity ``clip(servo_gain * error, +-speed)``), then holds it rigidly; the horizontal
        strut is bypassed and the lock carries every horizontal force. Released: the passive
        spring-damper (4-66) plus the horizontal force element.

        Raises
        ------
        ValueError
            On the two-DOF plant (no control mass) for a position, or a non-finite position.
        """
        if position_m is None:
            if self.kind == "full_scale":
                self._v[_F_LOCKED] = 0.0
            return
        if self.kind != "full_scale":
            raise ValueError(f"the {self.kind} plant has no control mass: strut lock is not supported")
        position_m = float(position_m)
        if not math.isfinite(position_m):
            raise ValueError(f"strut lock position must be finite, got {position_m}")
        self._v[_F_LOCKED] = 1.0
        self._v[_F_LOCK_M] = position_m

    def set_valve_currents(self, vertical_a: float, horizontal_a: float) -> None:
        """Servo-valve currents u of the vertical and the horizontal hydraulic actuator, A.

        Raises
        ------
        ValueError
            If the plant has no hydraulic actuators, or a current is not finite.
        """
        if not self.force_elements.startswith("hydraulic"):
            raise ValueError(f"the {self.kind} plant with force_elements {self.force_elements!r} "
                             "has no hydraulic actuators (valve currents)")
        for name, value in (("vertical_a", vertical_a), ("horizontal_a", horizontal_a)):
            if not math.isfinite(float(value)):
                raise ValueError(f"valve current {name} must be finite, got {value}")
        self._v[_F_CUR_V] = float(vertical_a)
        self._v[_F_CUR_H] = float(horizontal_a)

    def set_damper_currents(self, vertical_a: float, horizontal_a: float) -> None:
        """Coil currents of the vertical and the horizontal MR damper, A, clamped to [0, imax].

        Raises
        ------
        ValueError
            If the plant has no MR dampers, or a current is not finite.
        """
        if self.force_elements != "mr":
            raise ValueError(f"the {self.kind} plant with force_elements {self.force_elements!r} "
                             "has no MR dampers (damper currents)")
        imax = self.params.mr_max_current_a
        for index, name, value in ((_F_CUR_V, "vertical_a", vertical_a),
                                   (_F_CUR_H, "horizontal_a", horizontal_a)):
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"damper current {name} must be finite, got {value}")
            self._v[index] = min(max(value, 0.0), imax)

    def set_modulation(self, damping_n_s_per_m: float, stiffness_n_per_m: float) -> None:
        """Modulated suspension damping and stiffness of the two-DOF car, clamped to the ranges
        of section 2.5 (``modulated_*_min/max``), N s/m and N/m.

        Raises
        ------
        ValueError
            On the full-scale plant, or for a non-finite value.
        """
        if self.kind != "two_dof":
            raise ValueError(f"the {self.kind} plant has no modulated damper and spring "
                             "(modulation is two_dof only)")
        p = self.params
        for name, value in (("damping_n_s_per_m", damping_n_s_per_m),
                            ("stiffness_n_per_m", stiffness_n_per_m)):
            if not math.isfinite(float(value)):
                raise ValueError(f"modulation {name} must be finite, got {value}")
        self._v[_T_DAMP] = min(max(float(damping_n_s_per_m), p.modulated_damping_min_n_s_per_m),
                               p.modulated_damping_max_n_s_per_m)
        self._v[_T_STIFF] = min(max(float(stiffness_n_per_m), p.modulated_stiffness_min_n_per_m),
                                p.modulated_stiffness_max_n_per_m)

    def set_passive_elements(self) -> None:
        """Put the force elements in their passive state: valve and damper currents zero, the
        modulated coefficients nominal (works on every plant; the lock is left as it is)."""
        if self.kind == "full_scale":
            self._v[_F_CUR_V] = 0.0
            self._v[_F_CUR_H] = 0.0
        else:
            self._v[_T_DAMP] = self.params.strut_damping_n_s_per_m
            self._v[_T_STIFF] = self.params.strut_stiffness_n_per_m

    @property
    def commanded_currents_a(self) -> tuple[float, float]:
        """Valve (hydraulic) or coil (MR, after clamping) currents in force, (vertical,
        horizontal), A; (0, 0) on plants without them."""
        if self.kind != "full_scale":
            return 0.0, 0.0
        return float(self._v[_F_CUR_V]), float(self._v[_F_CUR_H])

    @property
    def modulation(self) -> tuple[float, float]:
        """Two-DOF: the suspension (damping N s/m, stiffness N/m) in force (after clamping);
        full scale: the vertical strut's nominal ``(bs, ks)``."""
        if self.kind != "two_dof":
            return self.params.strut_damping_n_s_per_m, self.params.strut_stiffness_n_per_m
        return float(self._v[_T_DAMP]), float(self._v[_T_STIFF])

    def set_road(self, profile: RoadProfile | None, start_time_s: float) -> None:
        """Play ``profile`` at the tire from ``start_time_s`` (flat before); None: flat road.

        Parameters
        ----------
        profile : RoadProfile or None
            The road.
        start_time_s : float
            Plant time at which the profile starts, s.
        """
        start_time_s = float(start_time_s)
        if not math.isfinite(start_time_s):
            raise ValueError(f"road start_time_s must be finite, got {start_time_s}")
        if profile is None:
            self._road[:] = _FLAT_ROAD
        else:
            if not isinstance(profile, RoadProfile):
                raise ValueError(f"road profile must be a RoadProfile or None, got {type(profile).__name__}")
            self._road[:] = profile.kernel_array(start_time_s)
        self.road_profile = profile
        self.road_start_s = start_time_s

    def reset_to_equilibrium(self) -> None:
        """Put the plant in its start state (class notes); ``time_s`` keeps running."""
        eq = self._eq
        v = self._v
        if self.kind == "full_scale":
            v[_F_X] = [eq["body_position_m"], 0.0, eq["theta_rad"], 0.0, eq["strut_position_m"],
                       0.0, eq["_e0"], 0.0, eq["_e2"], 0.0]
            v[_F_OUT] = [0.0, 0.0, 0.0, eq["tire_force_n"], eq["strut_tension_n"],
                         eq["vertical_element_force_n"], eq["horizontal_element_force_n"],
                         eq["horizontal_strut_force_n"], 0.0]
            v[_F_LOCKED] = 0.0
            v[_F_LOCK_M] = eq["strut_position_m"]
        else:
            v[_T_X] = [eq["body_position_m"], 0.0, eq["wheel_position_m"], 0.0]
            v[_T_OUT] = [0.0, 0.0, 0.0, 0.0, eq["tire_force_n"]]
        self.set_passive_elements()
        self.set_road(None, 0.0)

    # ------------------------------------------------------------------ time
    def step(self, dt_s: float) -> None:
        """Advance by ``dt_s`` seconds in ``max(1, round(dt_s * integration_rate_hz))`` equal
        substeps (commands held).

        Parameters
        ----------
        dt_s : float
            Time to advance, s (> 0).
        """
        if not dt_s > 0.0:
            raise ValueError(f"step needs dt_s > 0, got {dt_s}")
        n = int(dt_s * self.integration_rate_hz + 0.5) or 1
        self._kernel(n, float(dt_s), False, self._v, self._no_samples)

    def advance(self, n_substeps: int, out: np.ndarray | None = None) -> np.ndarray:
        """Run ``n_substeps`` substeps of ``1 / integration_rate_hz`` s in one call.

        Bit-identical to ``n_substeps`` calls of ``advance(1)`` (the commands stay as set for
        all of them), readouts afterwards included.

        Parameters
        ----------
        n_substeps : int
            Number of substeps (>= 1).
        out : numpy.ndarray, optional
            float64 array of shape (3, >= n_substeps) to write into (columns ``0 .. n - 1``).

        Returns
        -------
        numpy.ndarray
            ``out`` (or a new (3, n_substeps) array): rows body, wheel and road vertical
            acceleration without gravity, m/s^2, one column after each substep.
        """
        n, out = advance_buffer(n_substeps, out)
        self._kernel(n, self._substep_s, True, self._v, out)
        return out

    @property
    def time_s(self) -> float:
        """Simulated time, s (``reset_to_equilibrium`` keeps it)."""
        return float(self._v[_F_TIME if self.kind == "full_scale" else _T_TIME])

    @time_s.setter
    def time_s(self, value_s: float) -> None:
        self._v[_F_TIME if self.kind == "full_scale" else _T_TIME] = float(value_s)

    # ------------------------------------------------------------------ readouts
    def _full(self) -> bool:
        return self.kind == "full_scale"

    @property
    def strut_position_m(self) -> float:
        """Control mass position d, m (0 on the two-DOF plant)."""
        return float(self._v[4]) if self._full() else 0.0

    @property
    def strut_velocity_mps(self) -> float:
        """Control mass velocity d', m/s (0 on the two-DOF plant)."""
        return float(self._v[5]) if self._full() else 0.0

    @property
    def strut_force_n(self) -> float:
        """Force of the horizontal force element on the control mass (+d), N (0 with none)."""
        return float(self._v[16]) if self._full() else 0.0

    @property
    def horizontal_strut_force_n(self) -> float:
        """Horizontal force on the control mass from the passive horizontal strut (released) or
        from the lock (locked), N (+d; 0 on the two-DOF plant)."""
        return float(self._v[17]) if self._full() else 0.0

    @property
    def vertical_force_n(self) -> float:
        """Force of the vertical force element, N, positive pushing the body up (extending).

        Full scale: the actuator or MR damper along the strut (0 with none). Two-DOF: the
        modulated spring and damper's force on the body minus its static value.
        """
        return float(self._v[15]) if self._full() else float(self._v[7])

    @property
    def body_accel_mps2(self) -> float:
        """Body vertical acceleration without gravity, m/s^2 (after the last substep)."""
        return float(self._v[10] if self._full() else self._v[4])

    @property
    def wheel_accel_mps2(self) -> float:
        """Wheel vertical acceleration without gravity, m/s^2."""
        return float(self._v[11] if self._full() else self._v[5])

    @property
    def road_accel_mps2(self) -> float:
        """Road profile acceleration r'', m/s^2."""
        return float(self._v[12] if self._full() else self._v[6])

    @property
    def tire_force_n(self) -> float:
        """Tire force on the wheel, N (up positive; the linear tire may pull)."""
        return float(self._v[13] if self._full() else self._v[8])

    def _zs_zu(self) -> tuple[float, float, float, float]:
        """Body and wheel heights and velocities (full scale: O and the wheel, minus the tire's
        free radius), m and m/s."""
        v = self._v
        if self._full():
            ld = self.params.arm_wheel_length_m
            return (float(v[0]), float(v[0] + ld * math.sin(v[2])), float(v[1]),
                    float(v[1] + ld * math.cos(v[2]) * v[3]))
        return float(v[0]), float(v[2]), float(v[1]), float(v[3])

    @property
    def suspension_travel_m(self) -> float:
        """What the strut's travel sensor measures, m, extension positive: full scale, the
        vertical strut's length ``ls`` minus its static length (the sensor sits on the strut,
        along the force elements, so its rate is their velocity); two-DOF, ``zs - zu`` minus
        its static value. The analysis's suspension deflection is ``zs - zu`` on both
        (:meth:`truth`, section 5.2.4)."""
        if self._full():
            return self._strut_length_m() - self._derived["strut_static_length_m"]
        zs, zu, _, _ = self._zs_zu()
        return zs - zu - self._eq["_travel0"]

    def _strut_length_m(self) -> float:
        p, v = self.params, self._v
        la, hh = p.arm_strut_length_m, p.strut_mount_height_m
        th, d = float(v[2]), float(v[4])
        return math.hypot(d - la * math.cos(th), hh - la * math.sin(th))

    def road_state(self) -> tuple[float, float, float]:
        """Road height, velocity and acceleration now, (m, m/s, m/s^2)."""
        r, rd, rdd = _road(self.time_s, self._road)
        return float(r), float(rd), float(rdd)

    def truth(self) -> dict[str, float]:
        """The true state for the analysis of simulated runs (controllers never see it).

        Returns
        -------
        dict
            ``body_accel_mps2``, ``wheel_accel_mps2``, ``road_accel_mps2``,
            ``suspension_deflection_m`` (zs - zu minus static, section 5.2.4),
            ``suspension_velocity_mps`` (two-DOF: zs' - zu'; full scale: the vertical strut's
            length rate ls'), ``tire_deflection_m`` (zu - zr minus static), ``road_height_m``,
            ``road_velocity_mps``, ``body_velocity_mps``, ``wheel_velocity_mps``,
            ``strut_position_m``, ``strut_velocity_mps``, ``vertical_force_n``,
            ``strut_force_n``, ``tire_force_n``, SI units.
        """
        zs, zu, vzs, vzu = self._zs_zu()
        r, rd, _ = self.road_state()
        if self._full():
            p, v = self.params, self._v
            la, hh = p.arm_strut_length_m, p.strut_mount_height_m
            th, d = float(v[2]), float(v[4])
            ls = math.hypot(d - la * math.cos(th), hh - la * math.sin(th))
            susp_v = (la * (d * math.sin(th) - hh * math.cos(th)) / ls * float(v[3])
                      + (d - la * math.cos(th)) / ls * float(v[5]))
        else:
            susp_v = vzs - vzu
        return {
            "body_accel_mps2": self.body_accel_mps2, "wheel_accel_mps2": self.wheel_accel_mps2,
            "road_accel_mps2": self.road_accel_mps2,
            "suspension_deflection_m": zs - zu - self._eq["_travel0"],
            "suspension_velocity_mps": susp_v,
            "tire_deflection_m": zu - r - self._eq["_tire0"],
            "road_height_m": r, "road_velocity_mps": rd,
            "body_velocity_mps": vzs, "wheel_velocity_mps": vzu,
            "strut_position_m": self.strut_position_m, "strut_velocity_mps": self.strut_velocity_mps,
            "vertical_force_n": self.vertical_force_n, "strut_force_n": self.strut_force_n,
            "tire_force_n": self.tire_force_n,
        }

    # state access for tests
    def _state_index(self) -> dict[str, int]:
        if self._full():
            index = {"body_position_m": 0, "body_velocity_mps": 1, "theta_rad": 2,
                     "theta_rate_rad_s": 3, "strut_position_m": 4, "strut_velocity_mps": 5}
            if self.force_elements.startswith("hydraulic"):
                index.update(vertical_pressure_pa=6, vertical_spool_m=7,
                             horizontal_pressure_pa=8, horizontal_spool_m=9)
            elif self.force_elements == "mr":
                index.update(vertical_hysteretic_force_n=6, horizontal_hysteretic_force_n=8)
            return index
        return {"body_position_m": 0, "body_velocity_mps": 1, "wheel_position_m": 2,
                "wheel_velocity_mps": 3}

    def state(self) -> dict[str, float]:
        """The full state (names as :meth:`set_state` takes them), SI units.

        Full scale: ``body_position_m`` (ys), ``body_velocity_mps``, ``theta_rad``,
        ``theta_rate_rad_s``, ``strut_position_m``, ``strut_velocity_mps`` and the force
        elements' states (``vertical_pressure_pa``, ``vertical_spool_m``, ... or
        ``vertical_hysteretic_force_n``, ``horizontal_hysteretic_force_n``). Two-DOF:
        ``body_position_m``, ``body_velocity_mps``, ``wheel_position_m``, ``wheel_velocity_mps``
        (absolute, 0 with the springs at their free lengths).
        """
        return {name: float(self._v[i]) for name, i in self._state_index().items()}

    def set_state(self, **state: float) -> None:
        """Overwrite parts of the state (tests); keys as in :meth:`state`.

        Raises
        ------
        ValueError
            For a name that is not a state variable of this plant.
        """
        index = self._state_index()
        for name, value in state.items():
            if name not in index:
                raise ValueError(f"unknown state variable {name!r}; valid: {', '.join(index)}")
            self._v[index[name]] = float(value)

    # ------------------------------------------------------------------ statics
    def passive_equilibrium(self) -> dict[str, float]:
        """The static equilibrium under gravity on a flat road (released, currents zero).

        Returns
        -------
        dict
            Full scale: ``strut_position_m`` (d), ``theta_rad``, ``body_position_m`` (ys),
            ``wheel_position_m``, ``tire_force_n``, ``strut_length_m``, ``strut_tension_n``
            (spring force along the strut, tension positive), ``horizontal_strut_force_n`` (u of
            4-66 on the control mass), ``vertical_element_force_n``,
            ``horizontal_element_force_n`` (force elements at rest), ``static_residual_moment_nm``,
            ``static_residual_force_n``. Two-DOF: ``body_position_m``, ``wheel_position_m``,
            ``spring_deflection_m`` (compression ``ms g / k``), ``tire_deflection_m``
            (compression ``(ms + mu) g / kt``), ``tire_force_n``.
        """
        return {k: v for k, v in self._eq.items() if not k.startswith("_")}

    def _rest_forces(self) -> tuple[float, float, float, float]:
        """Force elements at rest at zero current: (vertical force extending, horizontal force
        on md, vertical state, horizontal state)."""
        if self.force_elements == "mr":
            fh_state = float(mr_shape(0.0, self._mr) * mr_max_force_n(0.0, self._mr))
            force = -(fh_state + float(self._mr[12]))
            return force, force, fh_state, fh_state
        return 0.0, 0.0, 0.0, 0.0

    def _static_residuals(self, theta: float, d: float) -> tuple[float, float, float, float, float]:
        p, dv = self.params, self._derived
        g = p.gravity_m_per_s2
        la, ld, hh = p.arm_strut_length_m, p.arm_wheel_length_m, p.strut_mount_height_m
        fv, fh, _, _ = self._rest_forces()
        s, c = math.sin(theta), math.cos(theta)
        dx, dy = d - la * c, hh - la * s
        ls = math.hypot(dx, dy)
        tension = p.strut_stiffness_n_per_m * (ls - dv["strut_free_length_m"])
        tnet = tension - fv
        zrel = ld * s
        fstop = 0.0
        if zrel > p.wheel_bump_travel_m:
            fstop = -p.wheel_stop_stiffness_n_per_m * (zrel - p.wheel_bump_travel_m)
        elif zrel < -p.wheel_rebound_travel_m:
            fstop = -p.wheel_stop_stiffness_n_per_m * (zrel + p.wheel_rebound_travel_m)
        u = -p.horizontal_strut_stiffness_n_per_m * (d - dv["horizontal_free_position_m"])
        weight = dv["static_tire_force_n"]
        r2 = (ld * c * (weight + fstop) - p.wheel_mass_kg * g * ld * c
              - tnet * la * (d * s - hh * c) / ls)
        r3 = -tnet * dx / ls + u + fh
        return r2, r3, u, tension, ls

    def _solve_equilibrium(self) -> dict[str, float]:
        p, dv = self.params, self._derived
        g = p.gravity_m_per_s2
        if self.kind == "two_dof":
            x1 = dv["two_dof_spring_deflection_m"]
            x3 = dv["two_dof_tire_deflection_m"]
            return {"body_position_m": -x1 - x3, "wheel_position_m": -x3,
                    "spring_deflection_m": x1, "tire_deflection_m": x3,
                    "tire_force_n": (p.body_mass_kg + p.wheel_mass_kg) * g,
                    "_travel0": -x1, "_tire0": -x3}
        # from the design point (the equilibrium without force elements, by the free lengths)
        theta, d = 0.0, p.design_control_position_m
        for _ in range(60):
            r2, r3, *_ = self._static_residuals(theta, d)
            eps = 1e-7
            a2, a3, *_ = self._static_residuals(theta + eps, d)
            b2, b3, *_ = self._static_residuals(theta, d + eps)
            j11, j12, j21, j22 = (a2 - r2) / eps, (b2 - r2) / eps, (a3 - r3) / eps, (b3 - r3) / eps
            det = j11 * j22 - j12 * j21
            dth = (r2 * j22 - r3 * j12) / det
            dd = (j11 * r3 - j21 * r2) / det
            theta, d = theta - dth, d - dd
            if abs(dth) < 1e-14 and abs(dd) < 1e-14:
                break
        r2, r3, u, tension, ls = self._static_residuals(theta, d)
        weight = dv["static_tire_force_n"]
        ld = p.arm_wheel_length_m
        wheel = -weight / p.tire_stiffness_n_per_m
        ys = wheel - ld * math.sin(theta)
        fv, fh, e0, e2 = self._rest_forces()
        eq = {"strut_position_m": d, "theta_rad": theta, "body_position_m": ys,
              "wheel_position_m": wheel, "tire_force_n": weight, "strut_length_m": ls,
              "strut_tension_n": tension, "horizontal_strut_force_n": u,
              "vertical_element_force_n": fv, "horizontal_element_force_n": fh,
              "static_residual_moment_nm": r2, "static_residual_force_n": r3,
              "_e0": e0, "_e2": e2, "_travel0": ys - wheel, "_tire0": wheel}
        self._check_static_stability(eq)
        return eq

    def _check_static_stability(self, eq: Mapping[str, float]) -> None:
        """Refuse a released equilibrium with a non-positive-definite stiffness (the compressed
        leaning strut is a negative stiffness on d that ku must overcome)."""
        stiffness = self.static_stiffness_matrix(eq["theta_rad"], eq["strut_position_m"])
        eig = np.linalg.eigvalsh(0.5 * (stiffness + stiffness.T))
        if eig.min() <= 0.0:
            raise ValueError(
                "the released control mass is statically unstable at d = "
                f"{eq['strut_position_m']:.4f} m (stiffness eigenvalue {eig.min():.4g}); raise "
                "horizontal_strut_stiffness_n_per_m")

    def static_stiffness_matrix(self, theta_rad: float, strut_position_m: float) -> np.ndarray:
        """Stiffness matrix (released, no force elements' dynamics) about (theta, d), by central
        differences of the generalised static forces; rows and columns ``[theta, d]``, with
        ``ys`` eliminated through the tire at constant tire force.

        Parameters
        ----------
        theta_rad, strut_position_m : float
            The configuration, rad and m.

        Returns
        -------
        numpy.ndarray
            2 x 2, ``-dQ/dq``: N m/rad, N m/m (= N/rad), N/m.
        """
        eps = 1e-6
        out = np.empty((2, 2))
        for j, (dth, dd) in enumerate(((eps, 0.0), (0.0, eps))):
            plus = self._static_residuals(theta_rad + dth, strut_position_m + dd)
            minus = self._static_residuals(theta_rad - dth, strut_position_m - dd)
            out[0, j] = -(plus[0] - minus[0]) / (2 * eps)
            out[1, j] = -(plus[1] - minus[1]) / (2 * eps)
        return out


def design_motion_ratio(params: VehicleParams | None = None) -> float:
    """Motion ratio of the full-scale car's vertical strut at the design point (theta = 0, d at
    the passive equilibrium): strut length rate per unit suspension deflection rate,
    ``ls' / (zs' - zu') = lA H / (ls lD)`` with the control mass still (dimensionless).

    Parameters
    ----------
    params : VehicleParams, optional
        Default: ``sim_backend/vehicle_params.yaml``.
    """
    p = params if params is not None else load_vehicle_params()
    ls0 = p.derived()["strut_static_length_m"]
    return p.arm_strut_length_m * p.strut_mount_height_m / (ls0 * p.arm_wheel_length_m)


def design_control_mass_ratio(params: VehicleParams | None = None) -> float:
    """``dls/dd`` of the full-scale car's vertical strut at the design point: strut length rate
    per unit velocity of its top mount (dimensionless), ``(d - lA) / ls`` with theta = 0.

    Parameters
    ----------
    params : VehicleParams, optional
        Default: ``sim_backend/vehicle_params.yaml``.
    """
    p = params if params is not None else load_vehicle_params()
    ls0 = p.derived()["strut_static_length_m"]
    return (p.design_control_position_m - p.arm_strut_length_m) / ls0
