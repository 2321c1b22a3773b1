"""Parameters of the full-scale vehicle plants, read from ``sim_backend/vehicle_params.yaml``.

Every parameter has a value in SI units, a unit, and a provenance (``given``, ``estimated``,
``numerical``) with a note; see the YAML file and ``docs/vehicle-models.md``.
:func:`load_vehicle_params` returns a frozen :class:`VehicleParams` whose attribute names carry
their units. Also here, computed from the parameters alone: the force elements' constant arrays
(:func:`hydraulic_constants`, :func:`mr_constants`), the stiffest local modes the integrator
must follow (:func:`stiff_modes_rad_s`) and the strut's design-point ratios.

This module is light (numpy and yaml, no numba, no kernel): ``rig/config.py`` imports it to
check a config's ``sim.plant`` overrides.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from sim_backend.param_files import ParamFile, check_integration_rate

VEHICLE_PARAMS_PATH = Path(__file__).with_name("vehicle_params.yaml")
PROVENANCES = ("given", "estimated", "numerical")
#: Layout of the hydraulic constants array (:func:`hydraulic_constants`).
HYDRAULIC_CONSTANTS = ("alpha", "beta", "gamma", "tau", "ps", "area", "gain", "relief")
#: Layout of the MR constants array (:func:`mr_constants`), SI.
MR_CONSTANTS = ("a0", "a1", "a2", "a3", "a4", "b0", "b1", "b2", "v0", "h0", "h1", "h2",
                "fbias", "imax")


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


#: The vehicle's parameter file (the reader is shared with the rig's:
#: :mod:`sim_backend.param_files`).
VEHICLE_PARAM_FILE = ParamFile(VEHICLE_PARAMS_PATH, VehicleParams, PROVENANCES, label="vehicle",
                               unknown_error=ValueError, names_word="valid")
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
    return VEHICLE_PARAM_FILE.names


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
    return VEHICLE_PARAM_FILE.describe(name, path)


def _check_sign(name: str, value: float) -> None:
    """Refuse a value of the wrong sign (most are positive; see ``_ANY_SIGN`` and
    ``_NON_NEGATIVE``)."""
    if name in _NON_NEGATIVE and value < 0.0:
        raise ValueError(f"vehicle parameter {name} = {value} must be >= 0")
    if name not in _ANY_SIGN and name not in _NON_NEGATIVE and value <= 0.0:
        raise ValueError(f"vehicle parameter {name} = {value} must be > 0")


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
    values = VEHICLE_PARAM_FILE.values(overrides, path, check=_check_sign)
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
    # P1(imax) (5-43) and P2(imax) (5-39), as sim_backend.actuators evaluates them
    p1 = mr[9] + imax * (mr[10] + imax * mr[11])
    p2 = mr[0] + imax * (mr[1] + imax * (mr[2] + imax * (mr[3] + imax * mr[4])))
    mr_rate = float(p1) * slope * float(p2)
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
    check_integration_rate(params.integration_rate_hz, stiff_modes_rad_s(params))
    if params.servo_gain_1_per_s * (1.0 / params.integration_rate_hz) >= 1.0:
        raise ValueError(f"servo_gain_1_per_s {params.servo_gain_1_per_s:g} must stay below "
                         f"integration_rate_hz {params.integration_rate_hz:g}")


# ---------------------------------------------------------------- force elements' constants
def hydraulic_constants(params: Any) -> np.ndarray:
    """The hydraulic constants array (:data:`HYDRAULIC_CONSTANTS`) of a parameter set.

    Parameters
    ----------
    params : VehicleParams or any object with the hydraulic attributes of
        ``sim_backend/vehicle_params.yaml`` (``hydraulic_*``, ``valve_*``, ``supply_pressure_pa``,
        ``piston_area_m2``, ``relief_pressure_pa``).

    Returns
    -------
    numpy.ndarray
        float64 ``[alpha, beta, gamma, tau, Ps, A, K, relief pressure]`` (SI).
    """
    p = params
    return np.array([p.hydraulic_alpha_n_per_m5, p.hydraulic_beta_1_per_s,
                     p.hydraulic_gamma_n_per_m2_5_kg0_5, p.valve_time_constant_s,
                     p.supply_pressure_pa, p.piston_area_m2, p.valve_gain_m_per_a,
                     p.relief_pressure_pa], dtype=np.float64)


def mr_constants(params: Any) -> np.ndarray:
    """The MR constants array (:data:`MR_CONSTANTS`) of a parameter set, converted to SI.

    Table 5-4's numbers are stored as given; ``mr_force_unit_n`` scales the ``A`` coefficients
    and ``Fbias`` to N, ``mr_velocity_unit_m_per_s`` converts ``b1``, ``b2`` (per velocity unit)
    and ``v0`` (velocity unit) to m/s.

    Parameters
    ----------
    params : VehicleParams or any object with the ``mr_*`` attributes of
        ``sim_backend/vehicle_params.yaml``.

    Returns
    -------
    numpy.ndarray
        float64 ``[A0..A4 (N), b0, b1 (s/m), b2 (s/m), v0 (m/s), h0, h1, h2 (1/s per A^k),
        Fbias (N), imax (A)]``.
    """
    p = params
    f, u = p.mr_force_unit_n, p.mr_velocity_unit_m_per_s
    return np.array([p.mr_a0 * f, p.mr_a1 * f, p.mr_a2 * f, p.mr_a3 * f, p.mr_a4 * f,
                     p.mr_b0, p.mr_b1 / u, p.mr_b2 / u, p.mr_v0 * u,
                     p.mr_h0, p.mr_h1, p.mr_h2, p.mr_force_bias * f, p.mr_max_current_a],
                    dtype=np.float64)


# ---------------------------------------------------------------- the strut at the design point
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
