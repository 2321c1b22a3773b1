"""Independent peers for the sweep tests: the variance gain of (4-84) with its analytic
reference integral (against rig.analysis.road_tests's numeric one), and a backend-free point function,
the two-DOF linear quarter car simulated in time by exact discretisation (against
sim_backend's plant)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rig.studies.sweep import SweepPoint



def variance_gain(time_s, signal, amplitude: float, frequency_hz: float, start_time_s: float) -> float:
    """Variance gain of equation (4-84) over the whole cycles of a record.

    ``G = sqrt( integral z^2 dt / integral A^2 sin^2(w t) dt )`` over the window
    ``[start_time_s, start_time_s + n T]``, ``T = 1 / frequency_hz`` and ``n`` the largest number
    of whole cycles that fits in the record after ``start_time_s`` (a trailing partial cycle is
    left out). The numerator is the trapezoid integral of ``z^2`` with ``z^2`` linearly
    interpolated at the window ends; the denominator is the exact ``A^2 n T / 2`` (the integral of
    ``sin^2`` over whole cycles does not depend on phase). Start the window after the transient
    (the dissertation integrates from the start of the excitation, assuming ``N`` cycles make the
    transient negligible).

    Parameters
    ----------
    time_s : array_like, shape (n_samples,)
        Sample times in s, strictly increasing (non-uniform spacing allowed).
    signal : array_like, shape (n_samples,)
        Response ``z`` at those times, any unit (m/s^2, m).
    amplitude : float
        Road amplitude ``A`` in m (> 0).
    frequency_hz : float
        Excitation frequency in Hz (> 0).
    start_time_s : float
        Start of the integration window in s, inside ``[time_s[0], time_s[-1])``.

    Returns
    -------
    float
        The gain in signal units per metre of road: (m/s^2)/m for an acceleration, m/m for a
        deflection. For ``z = B sin(w t + phi)`` it is ``|B| / A``.

    Raises
    ------
    ValueError
        Bad shapes, non-finite samples, non-increasing times, non-positive amplitude or
        frequency, or less than one whole cycle after ``start_time_s``.
    """
    t = np.asarray(time_s, dtype=float)
    z = np.asarray(signal, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise ValueError(f"time_s must be 1-D with at least 2 samples, got shape {t.shape}")
    if z.shape != t.shape:
        raise ValueError(f"signal shape {z.shape} must equal time_s shape {t.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(z))):
        raise ValueError("time_s and signal must be finite")
    if not np.all(np.diff(t) > 0):
        raise ValueError("time_s must be strictly increasing")
    if not (math.isfinite(amplitude) and amplitude > 0):
        raise ValueError(f"amplitude must be a finite value > 0 m, got {amplitude!r}")
    if not (math.isfinite(frequency_hz) and frequency_hz > 0):
        raise ValueError(f"frequency_hz must be a finite value > 0 Hz, got {frequency_hz!r}")
    if not (math.isfinite(start_time_s) and t[0] <= start_time_s < t[-1]):
        raise ValueError(f"start_time_s {start_time_s!r} must lie in [{t[0]!r}, {t[-1]!r}) s")
    period_s = 1.0 / frequency_hz
    # A record of exactly n cycles built with arange/linspace can end a rounding error short.
    n_cycles = math.floor((t[-1] - start_time_s) / period_s + 1e-9)
    if n_cycles < 1:
        raise ValueError(f"the record holds {(t[-1] - start_time_s) / period_s:.3g} cycles of "
                         f"{frequency_hz!r} Hz after start_time_s {start_time_s!r} s; need >= 1")
    begin_s = start_time_s
    end_s = min(start_time_s + n_cycles * period_s, float(t[-1]))
    z2 = z * z
    inside = (t > begin_s) & (t < end_s)
    t_window = np.concatenate(([begin_s], t[inside], [end_s]))
    z2_window = np.concatenate(([np.interp(begin_s, t, z2)], z2[inside], [np.interp(end_s, t, z2)]))
    response_integral = float(np.trapezoid(z2_window, t_window))
    reference_integral = amplitude * amplitude * (n_cycles * period_s) / 2.0
    return math.sqrt(response_integral / reference_integral)


# -- points and seeds -----------------------------------------------------------------------------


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


