"""MR dampers, the semi-active case of section 5.3: design model, passivity clipping, adaptive
current law (Algorithm 5.3.1) and the two semi-active cases of Table 5-5.

Design model (Song et al.'s non-parametric model, equations 5-39..5-47, Table 5-4)::

    P2(i) = A0 + A1 i + A2 i^2 + A3 i^3 + A4 i^4                       (5-39)
    Sb(v) = ((b0 + b1|x|)^(b2 x) - (b0 + b1|x|)^(-b2 x))
            / (b0^(b2 x) + b0^(-b2 x)),   x = (v - v0) / u_v            (5-40, 5-41)
    Fh'   = -P1(i) Fh + P1(i) Sb(v) P2(i),   P1(i) = h0 + h1 i + h2 i^2 (5-43, 5-46)
    F     = Fh + Fbias                                                 (5-47)

Units (Table 5-4 states none; chosen so that the damper is a plausible automotive MR damper):

- current ``i`` in A, ``imax = 2 A``; ``P2`` in N (so ``A_j`` in N/A^j): 165 N off-state,
  1715 N at 1 A, 2147 N at 2 A, monotone on [0, 2 A];
- the shape function's velocity is read in **inches per second**, ``u_v = 0.0254 m/s``
  (``v`` itself is in m/s everywhere in this package; ``v0 = 0.6248 in/s = 0.0159 m/s``).
  Read in m/s, ``v0 = 0.62 m/s`` would make the damper push *with* the motion below 0.62 m/s
  and Sb would saturate only at several m/s; read in cm/s, the factor ``(b0 + b1|x|)^(b2 x)``
  grows to ~20 kN at 1 m/s. In in/s the damper yields at ~5 cm/s, gives 1.88 kN at 1 A and
  0.5 m/s and 2.5 kN at 1 A and 1 m/s;
- ``P1`` in 1/s (``h0`` 1/s, ``h1`` 1/(s A), ``h2`` 1/(s A^2)): time constants 3.3 ms at 0 A,
  0.467 ms at 2 A; ``P1 > 0`` for every current (negative discriminant);
- ``Fbias = 0 N``.

Sign convention of the damper model: ``v`` is the damper's *extension* rate, ``F`` its force
positive in *tension* (resisting extension), so ``(v - v0) Sb(v) > 0`` and a passive damper's
``F`` has the sign of ``v - v0``. The controllers convert to the measurement conventions of
contract.md: the vertical damper extends with the suspension (``v = suspension_velocity_mps``)
and ``vertical_force_n = -F`` (positive pushing the body up); the horizontal damper extends as
``d`` grows (``v = strut_velocity_mps``) and ``strut_force_n = -F`` (force on the control mass
along +d).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from controllers.base import (Commands, Controller, DamperCurrentCommand, Parameter,
                              StrutCommand)
from controllers.checks import finite as _check_finite, lock_position, non_negative as _check_nonnegative, positive as _check_positive
from controllers.fixed import RestPosition
from controllers.nes import mr_nes_force_n

#: Velocity unit of the shape function's coefficients (Table 5-4): inches per second, in m/s.
VELOCITY_UNIT_M_PER_S = 0.0254


@dataclass(frozen=True)
class MrDamperModel:
    """The MR damper design model of equations 5-39..5-47 with Table 5-4's values.

    Attributes
    ----------
    p2_coefficients_n : tuple of 5 floats
        ``A0..A4`` of P2(i) (5-39), N/A^j (P2 in N, i in A).
    b0 : float
        Shape-function base (5-40), dimensionless, > 0.
    b1_per_velocity_unit : float
        ``b1`` of (5-40), per in/s (see :data:`VELOCITY_UNIT_M_PER_S`).
    b2_per_velocity_unit : float
        ``b2`` of (5-40), per in/s.
    v0_mps : float
        Velocity offset ``v0`` (5-41), m/s (0.6248 in/s).
    p1_coefficients_per_s : tuple of 3 floats
        ``h0, h1, h2`` of P1(i) (5-43): 1/s, 1/(s A), 1/(s A^2).
    bias_force_n : float
        ``Fbias`` (5-45), N.
    max_current_a : float
        ``imax``, the largest coil current, A.
    velocity_unit_m_per_s : float
        The unit the shape function's velocity is read in, m/s.
    """

    p2_coefficients_n: tuple[float, ...] = (164.8, 1316.5, 1407.8, -1562.8, 388.8)
    b0: float = 5.8646
    b1_per_velocity_unit: float = 0.0060
    b2_per_velocity_unit: float = 0.2536
    v0_mps: float = 0.6248 * VELOCITY_UNIT_M_PER_S
    p1_coefficients_per_s: tuple[float, ...] = (299.7733, -210.32, 566.0)
    bias_force_n: float = 0.0
    max_current_a: float = 2.0
    velocity_unit_m_per_s: float = VELOCITY_UNIT_M_PER_S

    def __post_init__(self):
        if len(self.p2_coefficients_n) != 5:
            raise ValueError(
                f"p2_coefficients_n must have 5 entries, got {self.p2_coefficients_n!r}")
        if len(self.p1_coefficients_per_s) != 3:
            raise ValueError(
                f"p1_coefficients_per_s must have 3 entries, got {self.p1_coefficients_per_s!r}")
        for c in (*self.p2_coefficients_n, *self.p1_coefficients_per_s):
            _check_finite("MR damper coefficient", c)
        if not self.b0 > 1:
            raise ValueError(f"b0 must be > 1 (Sb would not be increasing), got {self.b0!r}")
        _check_positive("b1_per_velocity_unit", self.b1_per_velocity_unit)
        _check_positive("b2_per_velocity_unit", self.b2_per_velocity_unit)
        _check_finite("v0_mps", self.v0_mps)
        _check_finite("bias_force_n", self.bias_force_n)
        _check_positive("max_current_a", self.max_current_a)
        _check_positive("velocity_unit_m_per_s", self.velocity_unit_m_per_s)
        grid = np.linspace(0.0, self.max_current_a, 201)
        if np.any(self.p1_per_s(grid) <= 0):
            raise ValueError(
                "P1(i) must be positive on [0, imax] (5-44); check p1_coefficients_per_s")
        p2 = self.p2_n(grid)
        if np.any(p2 <= 0):
            raise ValueError("P2(i) must be positive on [0, imax]; check p2_coefficients_n")

    def p2_n(self, current_a):
        """Maximum damping force P2(i) (5-39), N, for a current in A (scalar or array)."""
        return np.polynomial.polynomial.polyval(current_a, self.p2_coefficients_n)

    def p1_per_s(self, current_a):
        """Filter rate P1(i) (5-43), 1/s, for a current in A (scalar or array)."""
        return np.polynomial.polynomial.polyval(current_a, self.p1_coefficients_per_s)

    def shape(self, velocity_mps):
        """Shape function Sb(v) (5-40), dimensionless, for an extension rate in m/s.

        Evaluated as ``sinh(b2 x ln(b0 + b1|x|)) / cosh(b2 x ln b0)`` in an overflow-free form.
        """
        x = (np.asarray(velocity_mps, dtype=float) - self.v0_mps) / self.velocity_unit_m_per_s
        a = self.b2_per_velocity_unit * x * np.log(self.b0 + self.b1_per_velocity_unit * np.abs(x))
        c = np.abs(self.b2_per_velocity_unit * x * math.log(self.b0))
        a_abs = np.abs(a)
        value = np.sign(a) * (np.exp(a_abs - c) - np.exp(-a_abs - c)) / (1.0 + np.exp(-2.0 * c))
        return float(value) if value.ndim == 0 else value

    def steady_force_n(self, velocity_mps, current_a):
        """Steady-state damper force Sb(v) P2(i) + Fbias (5-50), N (tension positive)."""
        return self.shape(velocity_mps) * self.p2_n(current_a) + self.bias_force_n

    def p2_bounds_n(self) -> tuple[float, float]:
        """``(P2min, P2max)`` of P2 over [0, imax] (5-52, 5-53), N."""
        p = np.polynomial.Polynomial(self.p2_coefficients_n)
        candidates = [0.0, self.max_current_a]
        for r in p.deriv().roots():
            if abs(r.imag) < 1e-12 and 0.0 < r.real < self.max_current_a:
                candidates.append(float(r.real))
        values = [float(p(c)) for c in candidates]
        return min(values), max(values)

    def ideal_theta(self) -> np.ndarray:
        """The exact ``[theta0, theta1, theta2]`` of (5-59..5-62) for this P2, N/A^2, N/A^3, N/A^4.

        Exact when P2 is monotone on [0, imax] (then P2(0) = P2min, P2(imax) = P2max), as for
        Table 5-4; matching the expanded form (5-61) with (5-39) from the top coefficient down.
        """
        a = self.p2_coefficients_n
        imax = self.max_current_a
        theta2 = a[4]
        theta1 = a[3] + imax * theta2
        theta0 = a[2] + imax * theta1
        return np.array([theta0, theta1, theta2])

    def step_force_n(self, force_n: float, velocity_mps: float, current_a: float,
                     period_s: float) -> float:
        """Advance the damper force (5-46, 5-47) exactly over ``period_s`` at constant v and i.

        Parameters
        ----------
        force_n : float
            Damper force F at the start, N (tension positive).
        velocity_mps : float
            Extension rate, m/s, held over the step.
        current_a : float
            Coil current, A, held over the step.
        period_s : float
            Step, s.

        Returns
        -------
        float
            F at the end of the step, N.
        """
        target = self.shape(velocity_mps) * float(self.p2_n(current_a)) + self.bias_force_n
        decay = math.exp(-float(self.p1_per_s(current_a)) * period_s)
        return target + (force_n - target) * decay


def clip_passive_force_n(desired_force_n: float, velocity_mps: float,
                         model: MrDamperModel) -> float:
    """Passivity clipping of a desired damper force (5-51..5-53), N (tension positive).

    The trackable steady forces at extension rate ``v`` are ``Sb(v) P2`` with
    ``P2 in [P2min, P2max]``; the desired force is clipped into that interval, so the result
    always has the sign of ``Sb(v)`` (never an active force).

    Parameters
    ----------
    desired_force_n : float
        Desired damper force, N (tension positive).
    velocity_mps : float
        Damper extension rate, m/s.
    model : MrDamperModel
        The design model.

    Returns
    -------
    float
        The clipped desired force ``Fd``, N.
    """
    p2_min, p2_max = model.p2_bounds_n()
    sb = model.shape(velocity_mps)
    low, high = sorted((sb * p2_min, sb * p2_max))
    return min(max(float(desired_force_n), low), high)


def regressor(current_a: float, max_current_a: float) -> np.ndarray:
    """``Y(i) = i (i - imax) [1, i, i^2]`` (5-67), A^2, A^3, A^4."""
    i = float(current_a)
    return i * (i - max_current_a) * np.array([1.0, i, i * i])


def p2_estimate_n(current_a, theta, p2_min_n: float, p2_max_n: float, max_current_a: float):
    """``P2_hat(i) = P2min + (i/imax)(P2max - P2min) + Y(i)^T theta`` (5-68), N."""
    i = np.asarray(current_a, dtype=float)
    t0, t1, t2 = theta
    return (p2_min_n + i / max_current_a * (p2_max_n - p2_min_n)
            + i * (i - max_current_a) * (t0 + t1 * i + t2 * i * i))


def smallest_current_root_a(ratio_n: float, theta, p2_min_n: float, p2_max_n: float,
                            max_current_a: float) -> float:
    """Smallest ``i in [0, imax]`` with ``P2_hat(i) = ratio`` (Algorithm 5.3.1's ``ic``), A.

    ``ratio = Fd / Sb(v)`` lies in ``[P2min, P2max]`` after clipping, and ``P2_hat(0) = P2min``,
    ``P2_hat(imax) = P2max`` whatever theta is, so a root exists (Lemma 3).

    Parameters
    ----------
    ratio_n : float
        ``Fd / Sb(v)``, N (clipped into [P2min, P2max] here).
    theta : sequence of 3 floats
        Estimate of ``[theta0, theta1, theta2]``, N/A^2, N/A^3, N/A^4.
    p2_min_n, p2_max_n : float
        Bounds of P2 over [0, imax], N.
    max_current_a : float
        ``imax``, A.

    Returns
    -------
    float
        The current, A.
    """
    imax = max_current_a
    r = min(max(float(ratio_n), p2_min_n), p2_max_n)
    if r <= p2_min_n:
        return 0.0
    t0, t1, t2 = (float(t) for t in theta)
    slope = (p2_max_n - p2_min_n) / imax
    # expanded (5-61) minus r, highest power first
    coefficients = [t2, t1 - t2 * imax, t0 - t1 * imax, slope - t0 * imax, p2_min_n - r]

    def q(i: float) -> float:
        return float(np.polyval(coefficients, i))

    tol = 1e-9 * imax
    best = None
    for root in np.roots(coefficients):
        if abs(root.imag) <= 1e-7 * max(1.0, abs(root.real)) and -1e-6 <= root.real <= imax + 1e-6:
            candidate = min(max(float(root.real), 0.0), imax)
            if best is None or candidate < best:
                best = candidate
    # Bisection on the first sign change of a fine grid: the fallback when np.roots lost a
    # root, and a refinement of np.roots' answer otherwise.
    grid = np.linspace(0.0, imax, 257)
    values = np.polyval(coefficients, grid)
    crossing = np.nonzero(values >= 0.0)[0]
    k = int(crossing[0]) if crossing.size else len(grid) - 1
    if best is not None and best <= grid[k] + tol:
        return best
    lo, hi = (grid[k - 1], grid[k]) if k > 0 else (0.0, 0.0)
    for _ in range(60):
        if hi - lo <= tol:
            break
        mid = 0.5 * (lo + hi)
        if q(mid) >= 0.0:
            hi = mid
        else:
            lo = mid
    return float(hi)


@dataclass(frozen=True)
class CurrentStep:
    """One step of :class:`AdaptiveCurrentLaw` (all forces tension positive).

    Attributes
    ----------
    current_a : float
        Commanded coil current ``ic``, A, in [0, imax].
    clipped_force_n : float
        Passivity-clipped desired force ``Fd`` (5-51), N.
    error_n : float
        Tracking error ``e = F - Fd`` (5-54), N (NaN without a force measurement).
    theta : tuple of 3 floats
        Estimate ``[theta0, theta1, theta2]`` after the update, N/A^2, N/A^3, N/A^4.
    """

    current_a: float
    clipped_force_n: float
    error_n: float
    theta: tuple[float, float, float]


class AdaptiveCurrentLaw:
    """Algorithm 5.3.1: clip the desired force, find the current, adapt P2's shape.

    Each step: ``Fd <- clip(fd, v)`` (5-51); ``e <- F - Fd`` (5-54);
    ``ic <- smallest root in [0, imax] of -Fd + Sb(v) P2_hat(i)`` (5-76);
    ``theta <- theta + L e Sb(v) Y(ic) period`` (5-75, forward Euler), then theta is projected
    into ``theta_ideal +- parameter_bound_n / imax^(2+j)`` (a safeguard the dissertation does not
    have: it keeps ``|P2_hat - P2_ideal| <= 0.75 parameter_bound_n`` on [0, imax]).
    With ``adaptation_gain_per_a4_s = 0`` this is the static inverse of the design model.
    A non-finite desired force or velocity gives 0 A and leaves theta untouched.

    The update compares the measured force with the clipped desired force although the damper
    answers through the first-order lag (5-46): when ``Fd`` moves, that lag alone makes ``e``
    non-zero and biases theta (the text assumes ``Fd`` nearly constant). With an exact design
    model and L = 1 the bias stays below ~40 N/A^2 on theta0 over seconds of excitation.

    Parameters
    ----------
    model : MrDamperModel
        The design model (P2min, P2max, Sb, imax and the initial theta).
    adaptation_gain_per_a4_s : float
        ``L`` of (5-75), A^-4 s^-1 for theta0 (A^-6 s^-1, A^-8 s^-1 for theta1, theta2), >= 0.
    parameter_bound_n : float
        Size of the projection box on theta, N (> 0).
    initial_theta : sequence of 3 floats or None
        ``theta(0)``, N/A^2, N/A^3, N/A^4; ``None`` takes the model's exact values (5-62).
    """

    def __init__(self, model: MrDamperModel | None = None, adaptation_gain_per_a4_s: float = 1.0,
                 parameter_bound_n: float = 2000.0, initial_theta: Sequence[float] | None = None):
        self.model = model if model is not None else MrDamperModel()
        self.adaptation_gain_per_a4_s = _check_nonnegative("adaptation_gain_per_a4_s",
                                                           adaptation_gain_per_a4_s)
        self.parameter_bound_n = _check_positive("parameter_bound_n", parameter_bound_n)
        self.p2_min_n, self.p2_max_n = self.model.p2_bounds_n()
        self._ideal = self.model.ideal_theta()
        imax = self.model.max_current_a
        self._bound = self.parameter_bound_n / imax ** np.arange(2, 5)
        if initial_theta is None:
            self._theta0 = self._ideal.copy()
        else:
            theta = np.asarray(initial_theta, dtype=float)
            if theta.shape != (3,) or not np.all(np.isfinite(theta)):
                raise ValueError(f"initial_theta must be 3 finite numbers, got {initial_theta!r}")
            self._theta0 = np.clip(theta, self._ideal - self._bound, self._ideal + self._bound)
        self.reset()

    def reset(self) -> None:
        """Return theta to its initial value."""
        self.theta = self._theta0.copy()

    def update(self, desired_force_n: float, velocity_mps: float, measured_force_n: float | None,
               period_s: float) -> CurrentStep:
        """One step of Algorithm 5.3.1.

        Parameters
        ----------
        desired_force_n : float
            Desired damper force ``fd``, N (tension positive).
        velocity_mps : float
            Damper extension rate ``v``, m/s.
        measured_force_n : float or None
            Measured damper force ``F``, N (tension positive); ``None`` or NaN: no adaptation.
        period_s : float
            Control period, s.

        Returns
        -------
        CurrentStep
        """
        model = self.model
        imax = model.max_current_a
        theta = (float(self.theta[0]), float(self.theta[1]), float(self.theta[2]))
        if not (math.isfinite(desired_force_n) and math.isfinite(velocity_mps)):
            return CurrentStep(0.0, math.nan, math.nan, theta)
        sb = model.shape(velocity_mps)
        low, high = sorted((sb * self.p2_min_n, sb * self.p2_max_n))
        fd = min(max(float(desired_force_n) - model.bias_force_n, low), high)
        if abs(sb) < 1e-12:
            current = 0.0
        else:
            current = smallest_current_root_a(fd / sb, self.theta, self.p2_min_n, self.p2_max_n,
                                              imax)
        error = math.nan
        if measured_force_n is not None and math.isfinite(measured_force_n):
            error = float(measured_force_n) - (fd + model.bias_force_n)
            if self.adaptation_gain_per_a4_s > 0:
                self.theta = self.theta + (self.adaptation_gain_per_a4_s * error * sb * period_s
                                           * regressor(current, imax))
                self.theta = np.clip(self.theta, self._ideal - self._bound,
                                     self._ideal + self._bound)
        return CurrentStep(current, fd + model.bias_force_n, error,
                           (float(self.theta[0]), float(self.theta[1]), float(self.theta[2])))


def _theta_diagnostics(prefix: str, theta: Sequence[float]) -> dict[str, float]:
    return {f"{prefix}theta0_n_per_a2": theta[0], f"{prefix}theta1_n_per_a3": theta[1],
            f"{prefix}theta2_n_per_a4": theta[2]}


_MR_PARAMETERS = (
    Parameter("max_current_a", 2.0, "A", "largest MR coil current imax"),
    Parameter("adaptation_gain_per_a4_s", 1.0, "A^-4 s^-1",
              "L of the P2-shape update (5-75) (A^-6, A^-8 s^-1 for theta1, theta2); 0: static"),
    Parameter("parameter_bound_n", 2000.0, "N", "projection box on the P2-shape estimate"),
)


class MrSkyhookController(Controller):
    """Table 5-5's constant-stiffness case: control mass locked, the vertical MR damper tracks
    the skyhook force ``fdV = bsky ys'`` (5-49) through Algorithm 5.3.1.

    In the damper's tension-positive convention (5-49) is ``+bsky ys'``: a body moving up is
    pulled down. The horizontal damper gets 0 A (the control mass is locked).

    With ``lock_at_rest`` = 1 the lock position is measured instead of given, as section 5.3.4
    has it ("locked at a fixed position corresponding to the equilibrium position of the control
    mass for the variable stiffness system"): until ``settle_s`` the strut is released and both
    dampers get 0 A (the car at rest, as the MR-NES law leaves it), the measured strut position
    is averaged over the second half of that time, and from ``settle_s`` on the mass is locked
    there and the skyhook runs (as :class:`controllers.fixed.FixedController` finds its lock).

    Parameters
    ----------
    skyhook_damping_n_s_per_m : float
        ``bsky``, N s/m (>= 0).
    lock_position_m : float
        Position d the control mass is locked at, m (with ``lock_at_rest`` 0).
    lock_at_rest : float
        1: lock at the measured rest position (above); 0: at ``lock_position_m``.
    settle_s : float
        With ``lock_at_rest`` 1: how long the car settles released before the lock, s (> 0;
        the runner passes the start of the experiment's ``lock`` phase).
    max_current_a : float
        ``imax`` of the damper, A (> 0).
    adaptation_gain_per_a4_s : float
        ``L`` of (5-75), >= 0.
    parameter_bound_n : float
        Projection box of the estimate, N (> 0).
    """

    name = "mr-skyhook"
    description = ("control mass locked; vertical MR damper tracks the skyhook force (5-49) "
                   "with the adaptive current law of Algorithm 5.3.1")
    required_measurements = ("body_velocity_mps", "suspension_velocity_mps", "vertical_force_n",
                             "strut_position_m")
    produced_commands = ("strut.mode", "strut.position_m", "setpoint.damper")
    parameters = (
        Parameter("skyhook_damping_n_s_per_m", 3000.0, "N s/m", "skyhook coefficient bsky (5-49)"),
        Parameter("lock_position_m", 0.4556, "m", "lock position d of the control mass"),
        Parameter("lock_at_rest", 0.0, "1",
                  "1: lock where the released car rests (measured while settling), 0: at lock_position_m"),
        Parameter("settle_s", 1.0, "s",
                  "with lock_at_rest 1: how long the car settles released (default: until the lock phase)"),
        *_MR_PARAMETERS,
    )
    #: with lock_at_rest the car settles released until the ``lock`` phase
    phase_start_arguments = {"settle_s": "lock"}

    def __init__(self, skyhook_damping_n_s_per_m: float = 3000.0, lock_position_m: float = 0.4556,
                 lock_at_rest: float = 0.0, settle_s: float = 1.0, max_current_a: float = 2.0,
                 adaptation_gain_per_a4_s: float = 1.0, parameter_bound_n: float = 2000.0):
        self.skyhook_damping_n_s_per_m = _check_nonnegative("skyhook_damping_n_s_per_m",
                                                            skyhook_damping_n_s_per_m)
        self.lock_position_m = lock_position("lock_position_m", lock_position_m)
        if lock_at_rest not in (0, 1):
            raise ValueError(f"lock_at_rest must be 0 or 1, got {lock_at_rest!r}")
        self.lock_at_rest = bool(lock_at_rest)
        self.settle_s = _check_positive("settle_s", settle_s)
        model = MrDamperModel(max_current_a=_check_positive("max_current_a", max_current_a))
        self.vertical = AdaptiveCurrentLaw(model, adaptation_gain_per_a4_s, parameter_bound_n)
        self.reset()

    def reset(self) -> None:
        self.vertical.reset()
        self._rest = RestPosition(self.settle_s, "mr-skyhook")
        self._strut = None if self.lock_at_rest else StrutCommand("lock", self.lock_position_m)

    _RELEASE = StrutCommand("release")
    _AT_REST = DamperCurrentCommand(vertical_current_a=0.0, horizontal_current_a=0.0)

    def update(self, time_s: float, period_s: float, measurements: Mapping[str, float]) -> Commands:
        if self._strut is None:  # lock_at_rest: still settling, or the lock position just found
            rest_m = self._rest.update(time_s, measurements["strut_position_m"])
            if rest_m is None:
                return Commands(strut=self._RELEASE, setpoint=self._AT_REST)
            self._strut = StrutCommand("lock", rest_m)
        body_velocity = measurements["body_velocity_mps"]
        desired = self.skyhook_damping_n_s_per_m * body_velocity  # (5-49), tension positive
        step = self.vertical.update(desired, measurements["suspension_velocity_mps"],
                                    -measurements["vertical_force_n"], period_s)
        diagnostics = {"desired_force_n": -desired, "clipped_force_n": -step.clipped_force_n,
                       "tracking_error_n": -step.error_n, "vertical_current_a": step.current_a,
                       **_theta_diagnostics("vertical_", step.theta)}
        return Commands(strut=self._strut,
                        setpoint=DamperCurrentCommand(vertical_current_a=step.current_a,
                                                      horizontal_current_a=0.0),
                        diagnostics=diagnostics)


class MrNesController(Controller):
    """Table 5-5's variable-stiffness case: strut released, the horizontal MR damper tracks the
    NES force ``fdH = k sinh(alpha (l0d - d))`` (5-48) on the control mass and the vertical one
    the skyhook force (5-49), each through its own Algorithm 5.3.1.

    ``fdH`` is the force on the control mass along +d (a hardening pull back towards
    ``l0d``); the horizontal damper, extending as d grows, must then produce the tension
    ``-fdH``. It can only do so while the mass moves away from ``l0d``, so its current is
    mostly bang-bang (0 or imax), as the dissertation observes.

    Parameters
    ----------
    nes_force_n : float
        ``k1`` of (5-48), N (>= 0). The default and ``nes_rate_per_m``'s are the gains
        ``rig reproduce mr-nes-gains`` chose (docs/vehicle-models.md section 14).
    nes_rate_per_m : float
        ``alpha1`` of (5-48), 1/m (> 0).
    free_length_m : float
        ``l0d``, the position where the NES force vanishes, m.
    skyhook_damping_n_s_per_m : float
        ``bsky`` of (5-49), N s/m (>= 0).
    max_current_a : float
        ``imax`` of both dampers, A (> 0).
    adaptation_gain_per_a4_s : float
        ``L`` of (5-75) of both dampers, >= 0.
    parameter_bound_n : float
        Projection box of the estimates, N (> 0).
    """

    name = "mr-nes"
    description = ("strut released; horizontal MR damper tracks the NES force (5-48), vertical "
                   "MR damper the skyhook force (5-49), both with Algorithm 5.3.1")
    required_measurements = ("body_velocity_mps", "suspension_velocity_mps", "vertical_force_n",
                             "strut_position_m", "strut_velocity_mps", "strut_force_n")
    produced_commands = ("strut.mode", "setpoint.damper")
    parameters = (
        Parameter("nes_force_n", 250.0, "N",
                  "k1 of the NES force k1 sinh(alpha1 (l0d - d)) (5-48); rig reproduce mr-nes-gains"),
        Parameter("nes_rate_per_m", 30.0, "1/m", "alpha1 of the NES force (5-48)"),
        Parameter("free_length_m", 0.4556, "m", "l0d: control-mass position of zero NES force"),
        Parameter("skyhook_damping_n_s_per_m", 3000.0, "N s/m", "skyhook coefficient bsky (5-49)"),
        *_MR_PARAMETERS,
    )

    def __init__(self, nes_force_n: float = 250.0, nes_rate_per_m: float = 30.0,
                 free_length_m: float = 0.4556, skyhook_damping_n_s_per_m: float = 3000.0,
                 max_current_a: float = 2.0, adaptation_gain_per_a4_s: float = 1.0,
                 parameter_bound_n: float = 2000.0):
        self.nes_force_n = _check_nonnegative("nes_force_n", nes_force_n)
        self.nes_rate_per_m = _check_positive("nes_rate_per_m", nes_rate_per_m)
        self.free_length_m = _check_finite("free_length_m", free_length_m)
        self.skyhook_damping_n_s_per_m = _check_nonnegative("skyhook_damping_n_s_per_m",
                                                            skyhook_damping_n_s_per_m)
        model = MrDamperModel(max_current_a=_check_positive("max_current_a", max_current_a))
        self.horizontal = AdaptiveCurrentLaw(model, adaptation_gain_per_a4_s, parameter_bound_n)
        self.vertical = AdaptiveCurrentLaw(model, adaptation_gain_per_a4_s, parameter_bound_n)

    _RELEASE = StrutCommand("release")

    def reset(self) -> None:
        self.horizontal.reset()
        self.vertical.reset()

    def update(self, time_s: float, period_s: float, measurements: Mapping[str, float]) -> Commands:
        nes = mr_nes_force_n(measurements["strut_position_m"], self.nes_force_n,
                             self.nes_rate_per_m, self.free_length_m)
        h = self.horizontal.update(-nes, measurements["strut_velocity_mps"],
                                   -measurements["strut_force_n"], period_s)
        sky = self.skyhook_damping_n_s_per_m * measurements["body_velocity_mps"]
        v = self.vertical.update(sky, measurements["suspension_velocity_mps"],
                                 -measurements["vertical_force_n"], period_s)
        diagnostics = {
            "horizontal_desired_force_n": nes, "horizontal_clipped_force_n": -h.clipped_force_n,
            "horizontal_tracking_error_n": -h.error_n, "horizontal_current_a": h.current_a,
            "vertical_desired_force_n": -sky, "vertical_clipped_force_n": -v.clipped_force_n,
            "vertical_tracking_error_n": -v.error_n, "vertical_current_a": v.current_a,
            **_theta_diagnostics("horizontal_", h.theta),
            **_theta_diagnostics("vertical_", v.theta),
        }
        return Commands(strut=self._RELEASE,
                        setpoint=DamperCurrentCommand(vertical_current_a=v.current_a,
                                                      horizontal_current_a=h.current_a),
                        diagnostics=diagnostics)
