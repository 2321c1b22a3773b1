"""The two-degree-of-freedom linear quarter car of the dissertation's section 2.1 (design model).

This is a *controller's* model (what the optimal laws of :mod:`controllers.optimal` are designed
on), not the plant. State and input, equation (2-1), (2-2)::

    x = [zs - zu, zs', zu - zr, zu']          (m, m/s, m, m/s; up positive, from static)
    x' = A x - b (T^T x) v + L zr'

``A`` holds the car's own (fixed) suspension spring ``ks`` and damper ``bs``; ``v`` is the
coefficient of a modulated element in parallel with them: a damping coefficient (N s/m) with
``T = [0 1 0 -1]^T`` or a stiffness (N/m) with ``T = [1 0 0 0]^T``. The element's force
``u = v T^T x`` (N) pulls the body down and the wheel up when the suspension extends, hence
``b = [0, 1/ms, 0, -1/mu]^T`` (the same for both kinds of element).

Performance index (2-3)::

    J = integral( zs''^2 + rho1^2 (zs - zu)^2 + rho2^2 (zu - zr)^2 ) dt

with ``zs'' = a^T x - u / ms`` (2-7), so that its integrand is (2-5)::

    g = x^T Q x - 2 (a^T x) u / ms + u^2 / ms^2,   Q = a a^T + diag(rho1^2, 0, rho2^2, 0)  (2-8)

a linear-quadratic cost in ``(x, u)`` with a cross term: in the standard form
``x^T Q x + 2 x^T N u + R u^2`` of an LQR with input matrix ``B = -b``, ``N = -a / ms`` and
``R = 1 / ms^2`` (:meth:`QuarterCar2Dof.lqr_weights`).
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields, replace

import numpy as np

#: The kinds of modulated element and their selection vectors ``T`` (2-26).
ELEMENTS = ("damper", "spring")


def _check_element(element: str) -> str:
    if element not in ELEMENTS:
        raise ValueError(f"element must be one of {ELEMENTS}, got {element!r}")
    return element


def _check_weight(name: str, value: float) -> float:
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite number >= 0 (1/s^2), got {value!r}")
    return float(value)


@dataclass(frozen=True)
class QuarterCar2Dof:
    """Parameters of the two-DOF linear quarter car (defaults: Table 2-1, full scale).

    Attributes
    ----------
    body_mass_kg : float
        Sprung mass ``ms``, kg.
    wheel_mass_kg : float
        Unsprung mass ``mu``, kg.
    damping_n_s_per_m : float
        Fixed suspension damping ``bs`` in ``A``, N s/m.
    stiffness_n_per_m : float
        Fixed suspension stiffness ``ks`` in ``A``, N/m.
    tire_stiffness_n_per_m : float
        Tire stiffness ``kt``, N/m.

    Raises
    ------
    ValueError
        If a mass or the tire stiffness is not a positive finite number, or the suspension
        damping or stiffness is negative or not finite.
    """

    body_mass_kg: float = 315.0
    wheel_mass_kg: float = 37.5
    damping_n_s_per_m: float = 1500.0
    stiffness_n_per_m: float = 29500.0
    tire_stiffness_n_per_m: float = 210000.0

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            positive = f.name in ("body_mass_kg", "wheel_mass_kg", "tire_stiffness_n_per_m")
            if not (isinstance(value, numbers.Real) and not isinstance(value, bool)
                    and math.isfinite(value)
                    and (value > 0 if positive else value >= 0)):
                bound = "> 0" if positive else ">= 0"
                raise ValueError(f"{f.name} must be a finite number {bound}, got {value!r}")

    def with_coefficients(self, damping_n_s_per_m: float | None = None,
                          stiffness_n_per_m: float | None = None) -> "QuarterCar2Dof":
        """The same car with other fixed suspension coefficients.

        Parameters
        ----------
        damping_n_s_per_m : float, optional
            New ``bs``, N s/m (default: unchanged).
        stiffness_n_per_m : float, optional
            New ``ks``, N/m (default: unchanged).

        Returns
        -------
        QuarterCar2Dof
        """
        return replace(
            self,
            damping_n_s_per_m=self.damping_n_s_per_m if damping_n_s_per_m is None
            else damping_n_s_per_m,
            stiffness_n_per_m=self.stiffness_n_per_m if stiffness_n_per_m is None
            else stiffness_n_per_m,
        )

    def a_matrix(self) -> np.ndarray:
        """System matrix ``A`` of (2-2), 4x4, SI units (1/s, 1/s^2 and 1 entries)."""
        ms, mu = self.body_mass_kg, self.wheel_mass_kg
        ks, bs, kt = self.stiffness_n_per_m, self.damping_n_s_per_m, self.tire_stiffness_n_per_m
        return np.array([
            [0.0, 1.0, 0.0, -1.0],
            [-ks / ms, -bs / ms, 0.0, bs / ms],
            [0.0, 0.0, 0.0, 1.0],
            [ks / mu, bs / mu, -kt / mu, -bs / mu],
        ])

    def b_vector(self, element: str | None = None) -> np.ndarray:
        """Input direction ``b = [0, 1/ms, 0, -1/mu]`` of a modulated element's force, 1/kg.

        The state equation is ``x' = A x - b u`` with ``u = v T^T x`` the element's force, N.
        ``b`` is the same for a damper and a spring (the element enters through ``T``);
        ``element``, if given, is only checked.

        Parameters
        ----------
        element : {"damper", "spring"}, optional

        Returns
        -------
        numpy.ndarray, shape (4,)
        """
        if element is not None:
            _check_element(element)
        return np.array([0.0, 1.0 / self.body_mass_kg, 0.0, -1.0 / self.wheel_mass_kg])

    @staticmethod
    def t_vector(element: str) -> np.ndarray:
        """Selection vector ``T`` (2-26): ``w = T^T x`` is the suspension's rate (damper, m/s)
        or extension (spring, m).

        Parameters
        ----------
        element : {"damper", "spring"}

        Returns
        -------
        numpy.ndarray, shape (4,)
        """
        if _check_element(element) == "damper":
            return np.array([0.0, 1.0, 0.0, -1.0])
        return np.array([1.0, 0.0, 0.0, 0.0])

    @staticmethod
    def road_vector() -> np.ndarray:
        """Road input direction ``L = [0, 0, -1, 0]`` of (2-2); the input is ``zr'`` in m/s."""
        return np.array([0.0, 0.0, -1.0, 0.0])

    def accel_vector(self) -> np.ndarray:
        """``a`` of (2-7): the body acceleration of the car alone is ``a^T x``, m/s^2 per state
        unit."""
        ms = self.body_mass_kg
        return np.array([-self.stiffness_n_per_m / ms, -self.damping_n_s_per_m / ms, 0.0,
                         self.damping_n_s_per_m / ms])

    def body_accel_mps2(self, state, force_n=0.0):
        """Body acceleration ``zs'' = a^T x - u / ms``, m/s^2.

        Parameters
        ----------
        state : array_like, shape (4,) or (n, 4)
            State(s) ``x`` (m, m/s, m, m/s).
        force_n : float or array_like, shape (n,)
            Force ``u`` of the modulated element(s), N (see :meth:`b_vector`).

        Returns
        -------
        float or numpy.ndarray, shape (n,)
        """
        return np.asarray(state) @ self.accel_vector() - np.asarray(force_n) / self.body_mass_kg

    @staticmethod
    def deflection_weights(rho1_per_s2: float, rho2_per_s2: float) -> np.ndarray:
        """``diag(rho1^2, 0, rho2^2, 0)``: the part of ``Q`` without the acceleration, 1/s^4.

        Parameters
        ----------
        rho1_per_s2, rho2_per_s2 : float
            Weights on the suspension and tire deflections, 1/s^2.

        Returns
        -------
        numpy.ndarray, shape (4, 4)
        """
        r1 = _check_weight("rho1_per_s2", rho1_per_s2)
        r2 = _check_weight("rho2_per_s2", rho2_per_s2)
        return np.diag([r1 * r1, 0.0, r2 * r2, 0.0])

    def q_matrix(self, rho1_per_s2: float, rho2_per_s2: float) -> np.ndarray:
        """State weight ``Q = a a^T + diag(rho1^2, 0, rho2^2, 0)`` of (2-8), SI units.

        Parameters
        ----------
        rho1_per_s2, rho2_per_s2 : float
            Weights on the suspension and tire deflections, 1/s^2.

        Returns
        -------
        numpy.ndarray, shape (4, 4)
        """
        a = self.accel_vector()
        return np.outer(a, a) + self.deflection_weights(rho1_per_s2, rho2_per_s2)

    def lqr_weights(self, rho1_per_s2: float, rho2_per_s2: float):
        """The cost (2-5) as a standard LQR with cross weight, for the force input ``u`` (N).

        ``g = x^T Q x + 2 x^T N u + R u^2`` with ``x' = A x + B u``, ``B = -b``.

        Parameters
        ----------
        rho1_per_s2, rho2_per_s2 : float
            Weights on the suspension and tire deflections, 1/s^2.

        Returns
        -------
        q : numpy.ndarray, shape (4, 4)
            ``Q`` of (2-8).
        n : numpy.ndarray, shape (4, 1)
            ``N = -a / ms`` (the cross term of (2-5)).
        r : numpy.ndarray, shape (1, 1)
            ``R = 1 / ms^2``.
        """
        ms = self.body_mass_kg
        q = self.q_matrix(rho1_per_s2, rho2_per_s2)
        n = (-self.accel_vector() / ms).reshape(4, 1)
        return q, n, np.array([[1.0 / ms ** 2]])


def performance_index(time_s, states, body_accel_mps2, rho1_per_s2: float,
                      rho2_per_s2: float) -> float:
    """Performance index (2-3) of a recorded response, by the trapezoid rule.

    Parameters
    ----------
    time_s : array_like, shape (n,)
        Sample times, s (increasing).
    states : array_like, shape (n, 4)
        States ``x`` at those times (m, m/s, m, m/s); columns 0 and 2 are used.
    body_accel_mps2 : array_like, shape (n,)
        Body acceleration ``zs''``, m/s^2.
    rho1_per_s2, rho2_per_s2 : float
        Weights on the suspension and tire deflections, 1/s^2.

    Returns
    -------
    float
        ``J``, m^2/s^3.

    Raises
    ------
    ValueError
        If the shapes disagree or the times do not increase.
    """
    t = np.asarray(time_s, dtype=float)
    x = np.asarray(states, dtype=float)
    acc = np.asarray(body_accel_mps2, dtype=float)
    r1 = _check_weight("rho1_per_s2", rho1_per_s2)
    r2 = _check_weight("rho2_per_s2", rho2_per_s2)
    if t.ndim != 1 or x.shape != (t.size, 4) or acc.shape != t.shape:
        raise ValueError(f"time_s (n,), states (n, 4) and body_accel_mps2 (n,) must agree, got "
                         f"{t.shape}, {x.shape}, {acc.shape}")
    if t.size and np.any(np.diff(t) <= 0):
        raise ValueError("time_s must be strictly increasing")
    integrand = acc ** 2 + (r1 * x[:, 0]) ** 2 + (r2 * x[:, 2]) ** 2
    return float(np.trapezoid(integrand, t)) if t.size > 1 else 0.0
