"""Analytic frequency response of the linear passive two-DOF quarter car (section 2.1), the
reference the simulated ``two_dof`` plant and the frequency-response study are checked against.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sim_backend.vehicle_params import VehicleParams, load_vehicle_params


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
