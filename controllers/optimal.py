"""Optimal semi-active modulation of a damper and/or a spring (dissertation chapter 2).

The design model is :class:`controllers.linear_quarter_car.QuarterCar2Dof`: ``A`` holds fixed
suspension coefficients and each modulated element adds a coefficient ``v`` in ``[0, v_max]``
(equations (2-10), (2-29)) through the force ``u = v T^T x`` (N), ``x' = A x - b u``.

Riccati problem (derived from the cost (2-5) with its cross term)
-----------------------------------------------------------------
With ``u`` free, (2-2)/(2-5) is a standard LQR with cross weight: ``B = -b``, ``Q`` of (2-8),
``N = -a / ms``, ``R = 1 / ms^2``. Its algebraic Riccati equation
``A^T P + P A - (P B + N) R^-1 (B^T P + N^T) + Q = 0`` expands to::

    Abar^T P + P Abar - ms^2 P b b^T P + Qbar = 0,  Abar = A - ms b a^T,  Qbar = Q - a a^T

and the optimal force is ``u* = ms (a^T + ms b^T P) x`` with cost-to-go ``x^T P x``. The
dissertation writes the costate as ``p = P_text x`` with Hamiltonian ``g + p^T f``, so
``P_text = 2 P``: then its ``Bbar = ms^2 b b^T / 2`` (2-13), its law
``v* = ms / (2 w) (2 a^T + ms b^T P_text) x`` (2-12) and its value ``x^T P_text x / 2`` (2-14)
are the ones above (the extraction lost the over-bars and, in (2-13)/(A-10), the factor 2 on
``Qbar`` that (A-8) shows). :func:`solve_active_riccati` returns ``P`` (``J* = x0^T P x0``),
``Pa`` of (2-22).

Theorem 2.1 (unconstrained): ``v* = u* / w`` with ``w = T^T x``, the active optimum.
Theorem 2.2 (``0 <= v <= v_max``): ``v* = clip(u* / w, 0, v_max)`` (``0`` when ``w = 0``).
By (2-21), ``J = x0^T Pa x0 + integral (w v / ms - (ms b^T Pa + a^T) x)^2 dt`` for *any* ``v``,
and this clipped law minimises that integrand at every instant.

The state-dependent, region-switched Riccati equations (2-17), (2-54) and (2-71) are
differential equations with ``P(tf) = 0``, coupled to the state trajectory: solving them needs
the whole future trajectory (a two-point boundary-value problem), which a causal controller
does not have. The laws here use the algebraic (infinite-horizon) solutions, i.e. the
"engineering approach" of the proof of Theorem 2.3 (instantaneous minimisation):

* Theorem 2.4, sequential: the first element is modulated by Theorem 2.2 with the second at
  ``v2 = 0``; the second then minimises the residual index (2-48) for the closed loop (2-46)
  with ``v1*`` frozen. That residual problem is the active problem in the variable
  ``u_total = v1* w1 + u2``, so its Riccati solution is ``Pa`` again
  (:func:`solve_residual_riccati` shows it) and ``v2* = clip((u* - v1* w1) / w2, 0, v2_max)``.
  Dropped with the freezing: ``P2'`` and the terms in ``M1 = dv1*/dx`` of (2-54).
* Theorem 2.5, simultaneous: the upper-bounded cost (2-67) is an LQR with two inputs,
  ``R = (2 / ms^2) I``, ``N = -[a a] / ms`` (:func:`solve_simultaneous_riccati`); its solution is
  again ``Pa`` and each element is asked for half of ``u*``: ``vi* = clip(u* / (2 wi), 0, vi_max)``
  ((2-69) with ``P_text = 2 P``). Without saturation both double laws apply the same total
  force ``u*`` (the bound (2-65) is tight at ``u1 = u2``), hence the same trajectory.

Bounds and nominal values (section 2.5, Table 2-1)
--------------------------------------------------
Table 2-1 gives the passive car, ``bs = 1500 N s/m``, ``ks = 29500 N/m``. Section 2.5: "For the
modulated elements, the damping coefficient and the spring constant are allowed to vary in the
interval [900 1670] N/m/s and [17000 30600] N/m". Both nominal values lie inside those
intervals, so they are read as the range of the *total* coefficient of each element. In the
theory's form (a modulated ``v >= 0`` in parallel with fixed elements, Figure 2-2) the fixed
part is the lower bound and ``v_max = upper - lower`` (770 N s/m, 13600 N/m). A single
modulation law holds the other element at its nominal (Table 2-1) value, as in Theorem 2.2's
``A``; the double laws start from both lower bounds (Theorem 2.4's ``v2 = 0``). The text does
not say what the single laws do with the other element; the nominal value is this module's
choice. The controllers command the total coefficients.

With ``rho1 = rho2 = 1 s^-2`` the active optimum is strongly comfort-weighted (about a 445 N s/m
skyhook on the body and almost no spring: total force ``~ 315 x1 + 445 zs' + 306 x3 - 6 zu'``),
so the clipped laws sit at the lower bounds much of the time.
"""

from __future__ import annotations

import math
import numbers
from typing import Mapping, NamedTuple

import numpy as np
from scipy.linalg import solve_continuous_are

from controllers.base import Commands, Controller, ModulationCommand, Parameter
from controllers.linear_quarter_car import ELEMENTS, QuarterCar2Dof

__all__ = [
    "solve_active_riccati", "solve_simultaneous_riccati", "solve_residual_riccati",
    "optimal_force_gain", "clipped_coefficient", "single_modulation", "sequential_modulation",
    "simultaneous_modulation", "simultaneous_force_gains", "SingleModulation", "DoubleModulation",
    "OptimalDamperController", "OptimalSpringController", "OptimalSequentialController",
    "OptimalSimultaneousController", "STILL_MOTION",
]


#: ``|T^T x|`` at or below which an element counts as still (m/s or m): ``v* = 0`` there.
STILL_MOTION = 1e-12


def _check_element(element: str) -> str:
    if element not in ELEMENTS:
        raise ValueError(f"element must be one of {ELEMENTS}, got {element!r}")
    return element


def _check_max(name: str, value: float) -> float:
    if not value >= 0:
        raise ValueError(f"{name} must be a number >= 0 (inf: unbounded), got {value!r}")
    return float(value)


def _state(state) -> np.ndarray:
    x = np.asarray(state, dtype=float)
    if x.shape != (4,):
        raise ValueError(f"state must have shape (4,), got {x.shape}")
    return x


# --------------------------------------------------------------------------- Riccati problems

def solve_active_riccati(car: QuarterCar2Dof, rho1_per_s2: float = 1.0,
                         rho2_per_s2: float = 1.0) -> np.ndarray:
    """Solve the algebraic Riccati equation of the unconstrained problem (Theorem 2.1, (2-22)).

    Parameters
    ----------
    car : QuarterCar2Dof
        Design model; its coefficients are the fixed part in ``A``.
    rho1_per_s2, rho2_per_s2 : float
        Weights of the suspension and tire deflections in (2-3), 1/s^2.

    Returns
    -------
    numpy.ndarray, shape (4, 4)
        ``P = P^T > 0`` with optimal cost-to-go ``x^T P x`` (m^2/s^3 for ``x`` in SI units);
        the dissertation's ``P`` is twice this. ``P`` does not depend on the fixed
        coefficients of ``car`` (the optimal *total* force is the same whatever part of it
        ``A`` already holds).
    """
    q, n, r = car.lqr_weights(rho1_per_s2, rho2_per_s2)
    b = car.b_vector().reshape(4, 1)
    return solve_continuous_are(car.a_matrix(), -b, q, r, s=n)


def solve_simultaneous_riccati(car: QuarterCar2Dof, rho1_per_s2: float = 1.0,
                               rho2_per_s2: float = 1.0) -> np.ndarray:
    """Solve the Riccati equation of the simultaneous law's upper-bounded cost (2-67), (2-71)
    without saturation: two force inputs ``u1, u2``, ``B = -[b b]``,
    ``R = (2 / ms^2) I``, ``N = -[a a] / ms``.

    Parameters
    ----------
    car : QuarterCar2Dof
        Design model.
    rho1_per_s2, rho2_per_s2 : float
        Weights of (2-3), 1/s^2.

    Returns
    -------
    numpy.ndarray, shape (4, 4)
        ``P`` (cost-to-go ``x^T P x``); equal to :func:`solve_active_riccati`'s.
    """
    q, n, _ = car.lqr_weights(rho1_per_s2, rho2_per_s2)
    ms = car.body_mass_kg
    b = car.b_vector().reshape(4, 1)
    return solve_continuous_are(car.a_matrix(), -np.hstack([b, b]), q,
                                (2.0 / ms ** 2) * np.eye(2), s=np.hstack([n, n]))


def solve_residual_riccati(car: QuarterCar2Dof, first_element: str,
                           first_added_coefficient: float, rho1_per_s2: float = 1.0,
                           rho2_per_s2: float = 1.0) -> np.ndarray:
    """Solve the second step of the sequential law (Theorem 2.4) with the first element's
    coefficient frozen: dynamics ``A1 = A - v1 b T1^T`` (2-47), residual index (2-48) with
    ``a1 = a - v1 T1 / ms`` (2-50), the second element's force ``u2`` free.

    Parameters
    ----------
    car : QuarterCar2Dof
        Design model (with the first element at its fixed part).
    first_element : {"damper", "spring"}
        The element modulated first.
    first_added_coefficient : float
        Its frozen added coefficient ``v1*``, N s/m (damper) or N/m (spring).
    rho1_per_s2, rho2_per_s2 : float
        Weights of (2-3), 1/s^2.

    Returns
    -------
    numpy.ndarray, shape (4, 4)
        ``P2`` (cost-to-go ``x^T P2 x``), equal to ``Pa`` for every ``v1*``.
    """
    _check_element(first_element)
    v1 = float(first_added_coefficient)
    if not math.isfinite(v1):
        raise ValueError(f"first_added_coefficient must be finite, got {first_added_coefficient!r}")
    ms = car.body_mass_kg
    b = car.b_vector()
    t1 = car.t_vector(first_element)
    a1 = car.accel_vector() - v1 * t1 / ms
    a1_matrix = car.a_matrix() - v1 * np.outer(b, t1)
    q = np.outer(a1, a1) + car.deflection_weights(rho1_per_s2, rho2_per_s2)
    return solve_continuous_are(a1_matrix, -b.reshape(4, 1), q, np.array([[1.0 / ms ** 2]]),
                                s=(-a1 / ms).reshape(4, 1))


def optimal_force_gain(car: QuarterCar2Dof, riccati: np.ndarray) -> np.ndarray:
    """Gain of the unconstrained optimal added force ``u* = g^T x = ms (a^T + ms b^T P) x``.

    Parameters
    ----------
    car : QuarterCar2Dof
        Design model (the fixed coefficients the force is added to).
    riccati : numpy.ndarray, shape (4, 4)
        ``P`` from :func:`solve_active_riccati`.

    Returns
    -------
    numpy.ndarray, shape (4,)
        ``g`` in N/m, N s/m, N/m, N s/m; ``u*`` is positive when it pulls the body down (the
        sign of a spring or damper force when the suspension extends).
    """
    ms = car.body_mass_kg
    return ms * (car.accel_vector() + ms * (car.b_vector() @ np.asarray(riccati, dtype=float)))


# --------------------------------------------------------------------------- clipped laws

class SingleModulation(NamedTuple):
    """Result of a single-element law, in the element's unit (N s/m or N/m).

    Attributes
    ----------
    added_coefficient : float
        The applied ``v*`` in ``[0, v_max]``.
    unclipped_coefficient : float
        Theorem 2.1's ``u* / w`` (``0`` when ``w = 0``).
    """

    added_coefficient: float
    unclipped_coefficient: float


class DoubleModulation(NamedTuple):
    """Result of a double-modulation law: added coefficients and their unclipped values.

    Attributes
    ----------
    added_damping_n_s_per_m, added_stiffness_n_per_m : float
        Applied ``v*`` of the damper and the spring.
    unclipped_damping_n_s_per_m, unclipped_stiffness_n_per_m : float
        Each element's unclipped value (``0`` when its ``w = 0``).
    """

    added_damping_n_s_per_m: float
    added_stiffness_n_per_m: float
    unclipped_damping_n_s_per_m: float
    unclipped_stiffness_n_per_m: float


def clipped_coefficient(desired_force_n: float, element_motion: float, max_added: float):
    """The ``v`` in ``[0, max_added]`` that minimises ``(v w - u_desired)^2`` (Theorem 2.2).

    Parameters
    ----------
    desired_force_n : float
        Desired force ``u`` of the element, N (positive pulls the body down).
    element_motion : float
        ``w = T^T x``: suspension extension rate, m/s (damper), or extension, m (spring).
    max_added : float
        ``v_max``, N s/m or N/m.

    Returns
    -------
    SingleModulation
        ``(v*, u / w)``; when ``|w| <= STILL_MOTION`` the element does not move, its force does
        not depend on ``v`` and ``v* = 0`` (Theorem 2.1's ``w = 0`` case; the threshold keeps
        ``u / w`` finite).
    """
    if abs(element_motion) <= STILL_MOTION:
        return SingleModulation(0.0, 0.0)
    unclipped = desired_force_n / element_motion
    if unclipped > max_added:
        return SingleModulation(max_added, unclipped)
    return SingleModulation(unclipped if unclipped > 0.0 else 0.0, unclipped)


def single_modulation(state, force_gain, element: str, max_added: float) -> SingleModulation:
    """Clipped-optimal single modulation (Theorem 2.2; Theorem 2.1 with ``max_added = inf``).

    Parameters
    ----------
    state : array_like, shape (4,)
        ``x = [zs - zu, zs', zu - zr, zu']`` (m, m/s, m, m/s).
    force_gain : array_like, shape (4,)
        ``g`` from :func:`optimal_force_gain` for the car with this element at its fixed part.
    element : {"damper", "spring"}
        The modulated element.
    max_added : float
        ``v_max``: N s/m (damper) or N/m (spring).

    Returns
    -------
    SingleModulation
    """
    x = _state(state)
    _check_element(element)
    _check_max("max_added", max_added)
    w = float(QuarterCar2Dof.t_vector(element) @ x)
    return clipped_coefficient(float(np.asarray(force_gain) @ x), w, float(max_added))


def sequential_modulation(state, force_gain, first_element: str, max_added_damping: float,
                          max_added_stiffness: float) -> DoubleModulation:
    """Sequential double modulation (Theorem 2.4, causal form with ``v1*`` frozen).

    The first element follows Theorem 2.2 with the second at ``v2 = 0``; the second then
    supplies as much as it can of the residual force ``u* - v1* w1``.

    Parameters
    ----------
    state : array_like, shape (4,)
        ``x`` (m, m/s, m, m/s).
    force_gain : array_like, shape (4,)
        ``g`` from :func:`optimal_force_gain` for the car with both elements at their fixed
        parts.
    first_element : {"damper", "spring"}
        The element modulated first.
    max_added_damping, max_added_stiffness : float
        ``v_max`` of the damper (N s/m) and of the spring (N/m).

    Returns
    -------
    DoubleModulation
    """
    x = _state(state)
    _check_element(first_element)
    max_d = _check_max("max_added_damping", max_added_damping)
    max_s = _check_max("max_added_stiffness", max_added_stiffness)
    w_d = float(x[1] - x[3])
    w_s = float(x[0])
    force = float(np.asarray(force_gain) @ x)
    if first_element == "damper":
        damper = clipped_coefficient(force, w_d, max_d)
        spring = clipped_coefficient(force - damper.added_coefficient * w_d, w_s, max_s)
    else:
        spring = clipped_coefficient(force, w_s, max_s)
        damper = clipped_coefficient(force - spring.added_coefficient * w_s, w_d, max_d)
    return DoubleModulation(damper.added_coefficient, spring.added_coefficient,
                            damper.unclipped_coefficient, spring.unclipped_coefficient)


def simultaneous_modulation(state, force_gains, max_added_damping: float,
                            max_added_stiffness: float) -> DoubleModulation:
    """Simultaneous double modulation (Theorem 2.5, (2-69)): each element is clipped on its own.

    Parameters
    ----------
    state : array_like, shape (4,)
        ``x`` (m, m/s, m, m/s).
    force_gains : array_like, shape (2, 4)
        Rows: the damper's and the spring's optimal force gains of the two-input problem
        (``-K`` of :func:`solve_simultaneous_riccati`'s LQR; each is half of
        :func:`optimal_force_gain`'s), for the car with both elements at their fixed parts.
    max_added_damping, max_added_stiffness : float
        ``v_max`` of the damper (N s/m) and of the spring (N/m).

    Returns
    -------
    DoubleModulation
    """
    x = _state(state)
    gains = np.asarray(force_gains, dtype=float)
    if gains.shape != (2, 4):
        raise ValueError(f"force_gains must have shape (2, 4), got {gains.shape}")
    max_d = _check_max("max_added_damping", max_added_damping)
    max_s = _check_max("max_added_stiffness", max_added_stiffness)
    damper = clipped_coefficient(float(gains[0] @ x), float(x[1] - x[3]), max_d)
    spring = clipped_coefficient(float(gains[1] @ x), float(x[0]), max_s)
    return DoubleModulation(damper.added_coefficient, spring.added_coefficient,
                            damper.unclipped_coefficient, spring.unclipped_coefficient)


def simultaneous_force_gains(car: QuarterCar2Dof, riccati: np.ndarray) -> np.ndarray:
    """Force gains ``-K = -R^-1 (B^T P + N^T)`` of the two-input LQR of the cost (2-67).

    Parameters
    ----------
    car : QuarterCar2Dof
        Design model.
    riccati : numpy.ndarray, shape (4, 4)
        ``P`` from :func:`solve_simultaneous_riccati`.

    Returns
    -------
    numpy.ndarray, shape (2, 4)
        Rows for the damper's and the spring's force (N per state unit); each row is half of
        :func:`optimal_force_gain`'s.
    """
    ms = car.body_mass_kg
    b = car.b_vector().reshape(4, 1)
    a = car.accel_vector().reshape(4, 1)
    b2 = -np.hstack([b, b])
    n2 = -np.hstack([a, a]) / ms
    r2 = (2.0 / ms ** 2) * np.eye(2)
    return -np.linalg.solve(r2, b2.T @ np.asarray(riccati, dtype=float) + n2.T)


# --------------------------------------------------------------------------- controllers

_MEASUREMENTS = ("suspension_deflection_m", "body_velocity_mps", "tire_deflection_m",
                 "wheel_velocity_mps")

_PARAMETERS = (
    Parameter("body_mass_kg", 315.0, "kg", "design model sprung mass ms (Table 2-1)"),
    Parameter("wheel_mass_kg", 37.5, "kg", "design model unsprung mass mu (Table 2-1)"),
    Parameter("tire_stiffness_n_per_m", 210000.0, "N/m", "design model tire stiffness kt"),
    Parameter("nominal_damping_n_s_per_m", 1500.0, "N s/m",
              "passive damping bs (Table 2-1): the unmodulated value and the fallback"),
    Parameter("nominal_stiffness_n_per_m", 29500.0, "N/m",
              "passive stiffness ks (Table 2-1): the unmodulated value and the fallback"),
    Parameter("min_damping_n_s_per_m", 900.0, "N s/m", "lower bound of the damping (sec. 2.5)"),
    Parameter("max_damping_n_s_per_m", 1670.0, "N s/m", "upper bound of the damping (sec. 2.5)"),
    Parameter("min_stiffness_n_per_m", 17000.0, "N/m", "lower bound of the stiffness (sec. 2.5)"),
    Parameter("max_stiffness_n_per_m", 30600.0, "N/m", "upper bound of the stiffness (sec. 2.5)"),
    Parameter("rho1_per_s2", 1.0, "1/s^2", "weight of the suspension deflection in J (2-3)"),
    Parameter("rho2_per_s2", 1.0, "1/s^2", "weight of the tire deflection in J (2-3)"),
)


class _OptimalModulation(Controller):
    """Common part of the four laws: parameters, design, measurement checks, commands.

    Every update's diagnostics hold: ``fallback_nominal`` (1.0 when a measurement was not
    finite and the nominal coefficients were commanded, else 0.0); the unclipped total
    coefficient(s) of the modulated element(s) (``unclipped_damping_n_s_per_m``,
    ``unclipped_stiffness_n_per_m``; the lower bound when the element does not move, the
    nominal value on fallback); ``optimal_body_force_n``, the unconstrained optimal (active)
    suspension force on the body, and ``applied_body_force_n``, the force the commanded
    coefficients give on the design model, both N, up positive (0.0 on fallback).
    """

    _diagnostic_keys: tuple[str, ...] = ()

    required_measurements = _MEASUREMENTS
    produced_commands = ("setpoint.modulation",)
    parameters = _PARAMETERS

    def __init__(self, *, body_mass_kg: float = 315.0, wheel_mass_kg: float = 37.5,
                 tire_stiffness_n_per_m: float = 210000.0,
                 nominal_damping_n_s_per_m: float = 1500.0,
                 nominal_stiffness_n_per_m: float = 29500.0,
                 min_damping_n_s_per_m: float = 900.0, max_damping_n_s_per_m: float = 1670.0,
                 min_stiffness_n_per_m: float = 17000.0,
                 max_stiffness_n_per_m: float = 30600.0,
                 rho1_per_s2: float = 1.0, rho2_per_s2: float = 1.0):
        values = dict(body_mass_kg=body_mass_kg, wheel_mass_kg=wheel_mass_kg,
                      tire_stiffness_n_per_m=tire_stiffness_n_per_m,
                      nominal_damping_n_s_per_m=nominal_damping_n_s_per_m,
                      nominal_stiffness_n_per_m=nominal_stiffness_n_per_m,
                      min_damping_n_s_per_m=min_damping_n_s_per_m,
                      max_damping_n_s_per_m=max_damping_n_s_per_m,
                      min_stiffness_n_per_m=min_stiffness_n_per_m,
                      max_stiffness_n_per_m=max_stiffness_n_per_m,
                      rho1_per_s2=rho1_per_s2, rho2_per_s2=rho2_per_s2)
        positive = ("body_mass_kg", "wheel_mass_kg", "tire_stiffness_n_per_m", "rho1_per_s2",
                    "rho2_per_s2")
        for name, value in values.items():
            if not (isinstance(value, numbers.Real) and not isinstance(value, bool)
                    and math.isfinite(value) and (value > 0 if name in positive else value >= 0)):
                bound = "> 0" if name in positive else ">= 0"
                raise ValueError(f"{name} must be a finite number {bound}, got {value!r}")
        for kind, unit in (("damping", "n_s_per_m"), ("stiffness", "n_per_m")):
            lo = values[f"min_{kind}_{unit}"]
            hi = values[f"max_{kind}_{unit}"]
            nominal = values[f"nominal_{kind}_{unit}"]
            if not lo < hi:
                raise ValueError(f"min_{kind}_{unit} must be below max_{kind}_{unit}, got "
                                 f"{lo!r} >= {hi!r}")
            if not lo <= nominal <= hi:
                raise ValueError(f"nominal_{kind}_{unit} must lie in [{lo}, {hi}], got "
                                 f"{nominal!r}")
        self.settings = {k: float(v) for k, v in values.items()}
        s = self.settings
        self.car = QuarterCar2Dof(body_mass_kg=s["body_mass_kg"],
                                  wheel_mass_kg=s["wheel_mass_kg"],
                                  damping_n_s_per_m=s["nominal_damping_n_s_per_m"],
                                  stiffness_n_per_m=s["nominal_stiffness_n_per_m"],
                                  tire_stiffness_n_per_m=s["tire_stiffness_n_per_m"])
        self.riccati = solve_active_riccati(self.car, s["rho1_per_s2"], s["rho2_per_s2"])
        self._nominal = ModulationCommand(s["nominal_damping_n_s_per_m"],
                                          s["nominal_stiffness_n_per_m"])
        self._nominal_gain = optimal_force_gain(self.car, self.riccati)
        self._design()
        self.reset()

    def _design(self) -> None:
        raise NotImplementedError

    def _law(self, x: np.ndarray) -> tuple[float, float, dict[str, float]]:
        """Total damping (N s/m), total stiffness (N/m) and diagnostics for a finite state."""
        raise NotImplementedError

    def _fixed(self, damping_n_s_per_m: float, stiffness_n_per_m: float):
        car = self.car.with_coefficients(damping_n_s_per_m, stiffness_n_per_m)
        return car, optimal_force_gain(car, self.riccati)

    def reset(self) -> None:
        pass

    def _fallback(self) -> Commands:
        diagnostics = dict.fromkeys(self._diagnostic_keys, 0.0)
        diagnostics.update({"fallback_nominal": 1.0,
                            "unclipped_damping_n_s_per_m": self._nominal.damping_n_s_per_m,
                            "unclipped_stiffness_n_per_m": self._nominal.stiffness_n_per_m})
        return Commands(setpoint=self._nominal,
                        diagnostics={k: diagnostics[k] for k in self._diagnostic_keys})

    def update(self, time_s: float, period_s: float, measurements: Mapping[str, float]) -> Commands:
        x = np.array([measurements["suspension_deflection_m"], measurements["body_velocity_mps"],
                      measurements["tire_deflection_m"], measurements["wheel_velocity_mps"]],
                     dtype=float)
        if not np.all(np.isfinite(x)):
            return self._fallback()
        s = self.settings
        with np.errstate(over="ignore", invalid="ignore"):
            damping, stiffness, diagnostics = self._law(x)
            optimal_total_n = (s["nominal_damping_n_s_per_m"] * (x[1] - x[3])
                               + s["nominal_stiffness_n_per_m"] * x[0]
                               + self._nominal_gain @ x)
            applied_n = damping * (x[1] - x[3]) + stiffness * x[0]
        diagnostics.update({
            "fallback_nominal": 0.0,
            # forces on the body, up positive (the model's u pulls the body down)
            "optimal_body_force_n": -optimal_total_n,
            "applied_body_force_n": -applied_n,
        })
        diagnostics = {k: float(diagnostics[k]) for k in self._diagnostic_keys}
        if not (math.isfinite(damping) and math.isfinite(stiffness)
                and all(math.isfinite(v) for v in diagnostics.values())):
            # finite but huge measurements can overflow the law (inf / inf)
            return self._fallback()
        return Commands(setpoint=ModulationCommand(float(damping), float(stiffness)),
                        diagnostics=diagnostics)


class OptimalDamperController(_OptimalModulation):
    """Clipped-optimal modulation of the damper (Theorems 2.1, 2.2); stiffness at nominal.

    Parameters
    ----------
    See :attr:`parameters` (all keyword-only, units in the names; ``rho`` in 1/s^2).

    Raises
    ------
    ValueError
        On a negative or non-finite parameter, ``min >= max`` or a nominal value outside its
        bounds.
    """

    name = "optimal-damper"
    _diagnostic_keys = ("fallback_nominal", "unclipped_damping_n_s_per_m",
                        "optimal_body_force_n", "applied_body_force_n")
    description = ("clipped-optimal semi-active damping (Theorem 2.2), damping in its bounds, "
                   "stiffness at its nominal value")

    def _design(self) -> None:
        s = self.settings
        _, self._gain = self._fixed(s["min_damping_n_s_per_m"], s["nominal_stiffness_n_per_m"])
        self._max = s["max_damping_n_s_per_m"] - s["min_damping_n_s_per_m"]

    def _law(self, x):
        s = self.settings
        v = single_modulation(x, self._gain, "damper", self._max)
        lo = s["min_damping_n_s_per_m"]
        return (lo + v.added_coefficient, s["nominal_stiffness_n_per_m"],
                {"unclipped_damping_n_s_per_m": lo + v.unclipped_coefficient})


class OptimalSpringController(_OptimalModulation):
    """Clipped-optimal modulation of the spring (Theorems 2.1, 2.2); damping at nominal.

    Parameters
    ----------
    See :attr:`parameters` (all keyword-only, units in the names; ``rho`` in 1/s^2).

    Raises
    ------
    ValueError
        As :class:`OptimalDamperController`.
    """

    name = "optimal-spring"
    _diagnostic_keys = ("fallback_nominal", "unclipped_stiffness_n_per_m",
                        "optimal_body_force_n", "applied_body_force_n")
    description = ("clipped-optimal semi-active stiffness (Theorem 2.2), stiffness in its "
                   "bounds, damping at its nominal value")

    def _design(self) -> None:
        s = self.settings
        _, self._gain = self._fixed(s["nominal_damping_n_s_per_m"], s["min_stiffness_n_per_m"])
        self._max = s["max_stiffness_n_per_m"] - s["min_stiffness_n_per_m"]

    def _law(self, x):
        s = self.settings
        v = single_modulation(x, self._gain, "spring", self._max)
        lo = s["min_stiffness_n_per_m"]
        return (s["nominal_damping_n_s_per_m"], lo + v.added_coefficient,
                {"unclipped_stiffness_n_per_m": lo + v.unclipped_coefficient})


class _DoubleModulation(_OptimalModulation):
    _diagnostic_keys = ("fallback_nominal", "unclipped_damping_n_s_per_m",
                        "unclipped_stiffness_n_per_m", "optimal_body_force_n",
                        "applied_body_force_n")

    def _design(self) -> None:
        s = self.settings
        self._fixed_car, self._gain = self._fixed(s["min_damping_n_s_per_m"],
                                                  s["min_stiffness_n_per_m"])
        self._max_d = s["max_damping_n_s_per_m"] - s["min_damping_n_s_per_m"]
        self._max_s = s["max_stiffness_n_per_m"] - s["min_stiffness_n_per_m"]

    def _double(self, x) -> DoubleModulation:
        raise NotImplementedError

    def _law(self, x):
        s = self.settings
        v = self._double(x)
        lo_d, lo_s = s["min_damping_n_s_per_m"], s["min_stiffness_n_per_m"]
        return (lo_d + v.added_damping_n_s_per_m, lo_s + v.added_stiffness_n_per_m,
                {"unclipped_damping_n_s_per_m": lo_d + v.unclipped_damping_n_s_per_m,
                 "unclipped_stiffness_n_per_m": lo_s + v.unclipped_stiffness_n_per_m})


class OptimalSequentialController(_DoubleModulation):
    """Sequential double modulation of damper and spring (Theorem 2.4, causal form).

    Parameters
    ----------
    first_element : {"damper", "spring"}
        The element modulated first (default ``"damper"``). Not in :attr:`parameters`
        (which lists numbers only).
    **kwargs
        See :attr:`parameters` (all keyword-only, units in the names; ``rho`` in 1/s^2).

    Raises
    ------
    ValueError
        As :class:`OptimalDamperController`, or on an unknown ``first_element``.
    """

    name = "optimal-sequential"
    description = ("sequential double modulation (Theorem 2.4): the first element clipped-"
                   "optimal, the second takes the residual force")

    def __init__(self, *, first_element: str = "damper", **kwargs):
        self.first_element = _check_element(first_element)
        super().__init__(**kwargs)

    def _double(self, x):
        return sequential_modulation(x, self._gain, self.first_element, self._max_d, self._max_s)


class OptimalSimultaneousController(_DoubleModulation):
    """Simultaneous double modulation of damper and spring (Theorem 2.5).

    Parameters
    ----------
    See :attr:`parameters` (all keyword-only, units in the names; ``rho`` in 1/s^2).

    Raises
    ------
    ValueError
        As :class:`OptimalDamperController`.
    """

    name = "optimal-simultaneous"
    description = ("simultaneous double modulation (Theorem 2.5): each element clipped "
                   "towards half of the optimal force")

    def _design(self) -> None:
        super()._design()
        s = self.settings
        p = solve_simultaneous_riccati(self._fixed_car, s["rho1_per_s2"], s["rho2_per_s2"])
        self._gains = simultaneous_force_gains(self._fixed_car, p)

    def _double(self, x):
        return simultaneous_modulation(x, self._gains, self._max_d, self._max_s)
