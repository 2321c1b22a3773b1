"""A backend-free reference point function for the sweep tests: the two-DOF linear quarter car
simulated in time by exact discretisation (an independent peer of sim_backend's plant)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.sweep import SweepPoint, variance_gain


@dataclass(frozen=True)
class LinearQuarterCar:
    """Two-DOF linear quarter car of section 2.1 (physics.md 3.1), Table 2-1 defaults.

    State ``x = [zs - zu, zs', zu - zr, zu']``, input road velocity ``zr'``.

    Parameters
    ----------
    body_mass_kg : float
        Sprung mass ``ms`` (315 kg).
    wheel_mass_kg : float
        Unsprung mass ``mu`` (37.5 kg).
    damping_n_s_per_m : float
        Suspension damping ``bs`` (1500 N s/m).
    spring_n_per_m : float
        Suspension stiffness ``ks`` (29500 N/m).
    tire_n_per_m : float
        Tire stiffness ``kt`` (210000 N/m).
    """

    body_mass_kg: float = 315.0
    wheel_mass_kg: float = 37.5
    damping_n_s_per_m: float = 1500.0
    spring_n_per_m: float = 29500.0
    tire_n_per_m: float = 210000.0

    def matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A, L)`` of ``x' = A x + L zr'`` (A in 1/s and 1/s^2, L dimensionless)."""
        ms, mu = self.body_mass_kg, self.wheel_mass_kg
        bs, ks, kt = self.damping_n_s_per_m, self.spring_n_per_m, self.tire_n_per_m
        a = np.array([[0.0, 1.0, 0.0, -1.0],
                      [-ks / ms, -bs / ms, 0.0, bs / ms],
                      [0.0, 0.0, 0.0, 1.0],
                      [ks / mu, bs / mu, -kt / mu, -bs / mu]])
        return a, np.array([0.0, 0.0, -1.0, 0.0])

    def frequency_response(self, frequency_hz: float) -> dict[str, float]:
        """Steady-state gains ``|H(jw)|`` from road displacement (the exact variance gains).

        Parameters
        ----------
        frequency_hz : float
            Frequency in Hz.

        Returns
        -------
        dict
            ``body_accel`` in (m/s^2)/m, ``suspension_deflection`` and ``tire_deflection`` in m/m.
        """
        a, l_vec = self.matrices()
        w = 2.0 * math.pi * frequency_hz
        x = np.linalg.solve(1j * w * np.eye(4) - a, 1j * w * l_vec)  # per metre of road displacement
        return {"body_accel": float(abs(a[1] @ x)), "suspension_deflection": float(abs(x[0])),
                "tire_deflection": float(abs(x[2]))}


def linear_quarter_car_point(point: SweepPoint, *, samples_per_cycle: int = 2000,
                             model: LinearQuarterCar = LinearQuarterCar()) -> dict[str, float]:
    """Simulate the linear quarter car at one sweep point and return its variance gains (4-84).

    From rest, the road ``r = A sin(w t)`` runs for ``point.cycles`` cycles; the state is
    advanced by the exact first-order-hold discretisation of ``x' = A x + L zr'`` with
    ``samples_per_cycle`` steps per cycle (a plain Python loop: cost proportional to
    ``cycles * samples_per_cycle`` whatever the frequency, about 1-2 us per step), and the gains
    are taken with :func:`variance_gain` over the second half of the cycles (so ``cycles`` must be
    large enough for the transient to die out in the first half). A backend-free workload for
    tests and :func:`benchmark_sweep_scaling`.

    Parameters
    ----------
    point : SweepPoint
        The point (``seed`` is unused: the model is deterministic).
    samples_per_cycle : int, optional
        Integration steps per excitation cycle (>= 20).
    model : LinearQuarterCar, optional
        Parameters (Table 2-1 by default).

    Returns
    -------
    dict
        ``body_accel`` ((m/s^2)/m), ``suspension_deflection`` (m/m), ``tire_deflection`` (m/m).
    """
    from scipy.linalg import expm

    if isinstance(samples_per_cycle, bool) or not isinstance(samples_per_cycle, int) or samples_per_cycle < 20:
        raise ValueError(f"samples_per_cycle must be an integer >= 20, got {samples_per_cycle!r}")
    if point.cycles < 2:
        raise ValueError(f"point.cycles must be >= 2 (the gain uses the second half), got {point.cycles}")
    a, l_vec = model.matrices()
    w = 2.0 * math.pi * point.frequency_hz
    dt = 1.0 / (point.frequency_hz * samples_per_cycle)
    # Exact FOH: expm of the augmented [[A, L, 0], [0, 0, 1/dt], [0, 0, 0]] * dt.
    big = np.zeros((6, 6))
    big[:4, :4], big[:4, 4], big[4, 5] = a * dt, l_vec * dt, 1.0
    phi = expm(big)
    ad, gamma1, gamma2 = phi[:4, :4], phi[:4, 4], phi[:4, 5]
    b0, b1 = gamma1 - gamma2, gamma2  # x[k+1] = Ad x[k] + b0 u[k] + b1 u[k+1]
    ad_rows = [[float(v) for v in row] for row in ad]
    b0l, b1l = [float(v) for v in b0], [float(v) for v in b1]
    acc = [float(v) for v in a[1]]
    n_steps = point.cycles * samples_per_cycle
    u = (point.amplitude_m * w * np.cos(w * dt * np.arange(n_steps + 1))).tolist()
    body = [0.0] * (n_steps + 1)
    susp = [0.0] * (n_steps + 1)
    tire = [0.0] * (n_steps + 1)
    x0 = x1 = x2 = x3 = 0.0
    (a00, a01, a02, a03), (a10, a11, a12, a13), (a20, a21, a22, a23), (a30, a31, a32, a33) = ad_rows
    c0, c1, c2, c3 = acc
    for k in range(n_steps):
        uk, uk1 = u[k], u[k + 1]
        x0, x1, x2, x3 = (a00 * x0 + a01 * x1 + a02 * x2 + a03 * x3 + b0l[0] * uk + b1l[0] * uk1,
                          a10 * x0 + a11 * x1 + a12 * x2 + a13 * x3 + b0l[1] * uk + b1l[1] * uk1,
                          a20 * x0 + a21 * x1 + a22 * x2 + a23 * x3 + b0l[2] * uk + b1l[2] * uk1,
                          a30 * x0 + a31 * x1 + a32 * x2 + a33 * x3 + b0l[3] * uk + b1l[3] * uk1)
        body[k + 1] = c0 * x0 + c1 * x1 + c2 * x2 + c3 * x3
        susp[k + 1] = x0
        tire[k + 1] = x2
    t = dt * np.arange(n_steps + 1)
    start_s = (point.cycles // 2) / point.frequency_hz
    return {name: variance_gain(t, np.asarray(z), point.amplitude_m, point.frequency_hz, start_s)
            for name, z in (("body_accel", body), ("suspension_deflection", susp), ("tire_deflection", tire))}


