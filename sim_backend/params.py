"""Parameters of the simulated rig, read from the one data file ``rig_params.yaml``.

Every parameter has a value in SI units, a unit, and a provenance (``given``, ``estimated``,
``fitted`` with bounds, ``numerical``) with a note; see the YAML file and
``docs/physics-model.md``. :func:`load_rig_params` returns a frozen :class:`RigParams` whose
attribute names carry their units (``body_mass_kg``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from sim_backend.param_files import ParamFile, check_integration_rate

RIG_PARAMS_PATH = Path(__file__).with_name("rig_params.yaml")
PROVENANCES = ("given", "estimated", "fitted", "numerical")
#: The road-generator drive laws of :func:`sim_backend.actuators.drive_torque_nm`: name -> the
#: code the parameter ``motor_drive_model`` takes (a float, like every plant parameter).
DRIVE_MODELS = {"current_loop": 0.0, "back_emf_limited": 1.0}


@dataclass(frozen=True)
class RigParams:
    """All parameters of the 1:10 rig plant, SI units (the unit is in each name).

    Build it with :func:`load_rig_params`; the meaning and provenance of each field is in
    ``sim_backend/rig_params.yaml`` (:func:`describe`).
    """

    body_mass_kg: float
    wheel_mass_kg: float
    control_mass_kg: float
    arm_inertia_kg_m2: float
    arm_wheel_length_m: float
    arm_strut_length_m: float
    strut_mount_height_m: float
    design_control_position_m: float
    strut_stiffness_n_per_m: float
    strut_damping_n_s_per_m: float
    strut_topout_extension_m: float
    strut_bumpstop_compression_m: float
    strut_stop_stiffness_n_per_m: float
    horizontal_strut_stiffness_n_per_m: float
    horizontal_strut_damping_n_s_per_m: float
    control_mass_friction_n: float
    body_guide_friction_n: float
    tire_stiffness_n_per_m: float
    tire_damping_n_s_per_m: float
    gravity_m_per_s2: float
    crank_radius_m: float
    rod_length_m: float
    crank_rest_angle_rad: float
    crank_inertia_kg_m2: float
    gear_ratio: float
    gear_efficiency: float
    gear_input_inertia_kg_m2: float
    motor_rotor_inertia_kg_m2: float
    motor_torque_constant_nm_per_a: float
    motor_peak_torque_nm: float
    motor_no_load_speed_rad_s: float
    motor_winding_resistance_ohm: float
    motor_drive_model: float
    gear_mesh_order: float
    gear_transmission_error_rad: float
    crank_viscous_friction_nm_s_per_rad: float
    crank_coulomb_friction_nm: float
    platform_mass_kg: float
    platform_stiffness_n_per_m: float
    platform_damping_n_s_per_m: float
    platform_pin_clearance_m: float
    platform_guide_friction_n: float
    friction_smoothing_speed_m_per_s: float
    strut_lock_speed_m_per_s: float
    servo_gain_1_per_s: float
    lift_speed_m_per_s: float
    integration_rate_hz: float

    def derived(self) -> dict[str, float]:
        """Quantities derived from the parameters (SI units).

        Returns
        -------
        dict
            ``strut_static_length_m``, ``strut_static_force_n`` (tension positive; negative:
            the strut is compressed), ``strut_free_length_m`` (l0s), ``horizontal_free_position_m``
            (l0d of 4-66), ``crank_equivalent_inertia_kg_m2`` (crank + reflected rotor and gear
            input, kg m^2), ``static_tire_force_n``. The free lengths are chosen so that the
            unexcited passive equilibrium is the design geometry: wishbone horizontal
            (theta = 0) and the control mass at ``design_control_position_m``.
        """
        g = self.gravity_m_per_s2
        la, ld, h, d0 = (self.arm_strut_length_m, self.arm_wheel_length_m,
                         self.strut_mount_height_m, self.design_control_position_m)
        ls0 = math.sqrt((d0 - la) ** 2 + h ** 2)
        dls_dtheta = la * (-h) / ls0          # at theta = 0: lA (d sin0 - H cos0) / ls
        dls_dd = (d0 - la) / ls0
        # Moment balance about O at theta = 0 with the static tire force equal to the total
        # weight: lD W - mu g lD - T dls/dtheta = 0.
        weight_n = (self.body_mass_kg + self.wheel_mass_kg + self.control_mass_kg) * g
        tension_n = (ld * weight_n - self.wheel_mass_kg * g * ld) / dls_dtheta
        free_length_m = ls0 - tension_n / self.strut_stiffness_n_per_m
        # Horizontal balance of the control mass: -T dls/dd - ku (d0 - l0d) = 0.
        free_position_m = d0 + tension_n * dls_dd / self.horizontal_strut_stiffness_n_per_m
        n = self.gear_ratio
        inertia = self.crank_inertia_kg_m2 + n * n * (self.motor_rotor_inertia_kg_m2
                                                      + self.gear_input_inertia_kg_m2)
        return {
            "strut_static_length_m": ls0,
            "strut_static_force_n": tension_n,
            "strut_free_length_m": free_length_m,
            "horizontal_free_position_m": free_position_m,
            "crank_equivalent_inertia_kg_m2": inertia,
            "static_tire_force_n": weight_n,
        }


#: The rig's parameter file (the reader is shared with the vehicle's:
#: :mod:`sim_backend.param_files`).
RIG_PARAM_FILE = ParamFile(RIG_PARAMS_PATH, RigParams, PROVENANCES, label="rig",
                           unknown_error=KeyError, names_word="known")


def rig_param_names() -> tuple[str, ...]:
    """Names of all rig parameters (the fields of :class:`RigParams`), in file order.

    Returns
    -------
    tuple of str
        Valid keys for the ``overrides`` of :func:`load_rig_params` (``sim.plant`` in the
        rig's config).
    """
    return RIG_PARAM_FILE.names


def describe(name: str | None = None, path: Path | None = None) -> dict[str, Any]:
    """Provenance of one parameter, or of all of them.

    Parameters
    ----------
    name : str, optional
        A parameter name; None returns a dict of every parameter.
    path : Path, optional
        Another parameter file of the same layout (default ``rig_params.yaml``).

    Returns
    -------
    dict
        For one name: ``value`` (float, SI), ``unit``, ``provenance``, ``note`` and, for
        fitted parameters, ``bounds`` (lo, hi). For None: ``{name: that dict}``.

    Raises
    ------
    KeyError
        If `name` is not a rig parameter.
    """
    return RIG_PARAM_FILE.describe(name, path)


def fitted_bounds(path: Path | None = None) -> dict[str, tuple[float, float]]:
    """Bounds of the parameters marked ``fitted``.

    Parameters
    ----------
    path : Path, optional
        Another parameter file of the same layout (default ``rig_params.yaml``).

    Returns
    -------
    dict
        ``{name: (lower, upper)}`` in the parameter's SI unit.
    """
    table = RIG_PARAM_FILE.read(path)
    return {n: tuple(float(b) for b in table[n]["bounds"])
            for n in RIG_PARAM_FILE.names if table[n]["provenance"] == "fitted"}


def _check_sign(name: str, value: float) -> None:
    """Refuse a value of the wrong sign: most parameters are positive; friction, clearance and
    angle parameters may be zero (angles of any sign)."""
    if name == "motor_drive_model":
        if value not in DRIVE_MODELS.values():
            known = ", ".join(f"{code:g} ({label})" for label, code in DRIVE_MODELS.items())
            raise ValueError(f"rig parameter motor_drive_model = {value:g} is not a drive law; known: {known}")
        return
    positive = not (name.endswith(("_friction_n", "_clearance_m", "_rad", "_error_rad"))
                    or "friction_nm" in name)
    if positive and value <= 0.0:
        raise ValueError(f"rig parameter {name} = {value} must be > 0")
    if not positive and value < 0.0 and not name.endswith("_rad"):
        raise ValueError(f"rig parameter {name} = {value} must be >= 0")


def load_rig_params(overrides: Mapping[str, float] | None = None,
                    path: Path | None = None) -> RigParams:
    """Read the rig parameters, optionally overriding some of them.

    Parameters
    ----------
    overrides : mapping of str to float, optional
        ``{parameter name: value in its SI unit}`` replacing the file's values.
    path : Path, optional
        Another parameter file of the same layout (default ``rig_params.yaml``).

    Returns
    -------
    RigParams
        Frozen parameter set.

    Raises
    ------
    KeyError
        If an override names no rig parameter (the message lists the known names).
    ValueError
        If a value is not a finite number, or a mass, length, stiffness or rate is not
        positive.
    """
    values = RIG_PARAM_FILE.values(overrides, path, check=_check_sign)
    if values["rod_length_m"] <= values["crank_radius_m"]:
        raise ValueError("rod_length_m must exceed crank_radius_m (slider-crank)")
    _check_integration_rate(values)
    return RigParams(**values)


def _check_integration_rate(values: Mapping[str, float]) -> None:
    """Refuse parameters whose stiffest modes the fixed integration step cannot follow."""
    modes = {
        "tire on the wheel": (values["tire_stiffness_n_per_m"], values["wheel_mass_kg"]),
        "strut end stop on the wheel": (values["strut_stop_stiffness_n_per_m"], values["wheel_mass_kg"]),
        "tire and platform mounts on the platform": (
            values["tire_stiffness_n_per_m"] + values["platform_stiffness_n_per_m"], values["platform_mass_kg"]),
    }
    check_integration_rate(values["integration_rate_hz"],
                           {label: math.sqrt(stiffness / mass)
                            for label, (stiffness, mass) in modes.items()})
