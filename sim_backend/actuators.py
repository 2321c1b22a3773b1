"""Force elements of the plants: the rig's road-generator drive, the full-scale vehicle's
hydraulic actuator and MR damper.

Road-generator drive of the 1:10 rig (SmartMotor SM3440D in torque mode, 49:1 gearhead;
``docs/physics-model.md`` section 12): :func:`drive_torque_nm`, called by the rig kernel
(:func:`sim_backend.kernels.integrate_rig`) every substep, turns the torque command and the
motor speed into the shaft torque the motor delivers. Its interface is the motor model's: torque
command (N m, motor shaft) and motor speed (rad/s) in, delivered torque out; the current is
``torque / Kt`` (:attr:`sim_backend.plant.RigPlant.motor_current_a`), the speed and angle are
the crank's times the gear ratio. Two laws (``motor_drive_model``, :data:`sim_backend.params.DRIVE_MODELS`):

- ``current_loop`` (0, the default): the drive's current loop makes the commanded torque
  whatever the speed, up to the peak current, until the bus voltage cannot drive that current
  against the back-EMF: ``-Kt (V + Ke w) / R <= T <= Kt (V - Ke w) / R``;
- ``back_emf_limited`` (1): the command sets the winding voltage (PWM duty, Animatics' "open
  loop control of power to the windings"), scaled so that the stall torque equals the command;
  the back-EMF lowers the torque at every speed: ``T = T_cmd - (Kt Ke / R) w``, then the same
  current and voltage limits.

Scalar functions compiled with numba (through :func:`sim_backend.jit.compiled`) that the
vehicle kernel (:func:`sim_backend.kernels.integrate_full_scale`) calls inside its substep loop,
and two thin Python classes, :class:`HydraulicActuator` and :class:`MRDamper`, that integrate one element alone
(tests, design checks).

Hydraulic actuator (section 5.2.1, equations 5-4..5-6, Table 5-2)::

    PL' = -alpha A vp - beta PL + gamma xv sqrt(Ps - sgn(xv) PL)      (5-4)
    xv' = -xv / tau + (K / tau) u                                      (5-5)
    F   = A PL                                                         (5-6)

``PL`` load pressure (Pa), ``xv`` spool position (m), ``u`` valve current (A), ``vp`` piston
velocity (m/s, positive in the direction ``F`` pushes), ``F`` force (N). The valve's DC gain
``K`` is not in Table 5-2: ``valve_gain_m_per_a`` (1 mm/A) is an assumption. Where the orifice
pressure drop ``Ps - sgn(xv) PL`` turns negative (a moving piston can drive ``|PL|`` past the
supply pressure) the flow reverses: the root is taken as ``sgn(D) sqrt(|D|)``, identical to 5-4
for ``D >= 0``. The pressure equation is stiff near ``|PL| = Ps`` (its local rate
``gamma |xv| / (2 sqrt(D))`` reaches 1e5 1/s at the blocked steady state of 1 A), so the
kernel advances it by backward Euler, solved in closed form (:func:`hydraulic_pressure_step`);
the spool's linear lag is advanced exactly (:func:`spool_step`).

MR damper, non-parametric model of Song et al. (section 5.3.1, equations 5-39..5-47,
Table 5-4)::

    P2(i) = A0 + A1 i + A2 i^2 + A3 i^3 + A4 i^4                       (5-39)
    Sb(v) = ((b0 + b1 |vr|)^(b2 vr) - (b0 + b1 |vr|)^(-b2 vr))
            / (b0^(b2 vr) + b0^(-b2 vr)),      vr = v - v0            (5-40, 5-41)
    P1(i) = h0 + h1 i + h2 i^2 > 0                                     (5-43, 5-44)
    Fh'   = -P1(i) Fh + P1(i) Sb(v) P2(i)                              (5-46)
    F     = Fh + Fbias                                                 (5-47)

``v`` is the damper's extension velocity (m/s), ``i`` the coil current (A, clamped to
``[0, imax]``), ``F`` the damper force (N) with the sign of the steady force ``Sb(v) P2(i)``:
positive resists extension. Table 5-4 gives no units. ``P2`` is read in N (``mr_force_unit_n``
= 1: 1715 N at 1 A, 2147 N at 2 A, an automotive damper's range). The velocity in Sb cannot be
m/s: with v0 = 0.6248 m/s the damper would push against the motion below 0.62 m/s. It is read in
inches per second (``mr_velocity_unit_m_per_s`` = 0.0254, Song et al. worked at Virginia Tech):
v0 = 1.6 cm/s, Sb = 1.10 at 0.5 m/s (1.88 kN at 1 A) and 1.47 at 1 m/s. The constants below are
those of Table 5-4 converted to SI once (``b1``, ``b2`` per m/s, ``v0`` in m/s), so the formula
itself is exactly 5-40 with ``v`` in m/s. Note ``Sb(0) = -0.273``: Table 5-4's offset v0 makes
the damper push with ``-0.273 P2(i)`` at rest (5-51 treats passivity with respect to ``vr``).
The filter rate ``P1`` reaches 2143 1/s at 2 A; the kernel advances ``Fh`` exactly for the
velocity and current of the substep (:func:`mr_force_step`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from sim_backend.jit import compiled
from sim_backend.vehicle_params import hydraulic_constants, load_vehicle_params, mr_constants


# ---------------------------------------------------------------- road-generator drive
@compiled
def drive_torque_nm(torque_cmd_nm, motor_speed_rad_s, kt_nm_per_a, resistance_ohm, bus_voltage_v,
                    peak_torque_nm, drive_model):
    """Shaft torque the SmartMotor delivers for a command at a speed, N m.

    Parameters
    ----------
    torque_cmd_nm : float
        Commanded shaft torque, N m, already limited to ``+-peak_torque_nm`` (the rig kernel
        clips it once per step).
    motor_speed_rad_s : float
        Motor shaft speed, rad/s (the crank's times the gear ratio).
    kt_nm_per_a : float
        Torque constant Kt = back-EMF constant Ke (SI), N m/A.
    resistance_ohm : float
        Winding resistance R, ohm.
    bus_voltage_v : float
        Bus voltage V = Kt x no-load speed, V.
    peak_torque_nm : float
        Peak (current-limited) torque, N m.
    drive_model : float
        :data:`sim_backend.params.DRIVE_MODELS` code: 0 ``current_loop``, 1 ``back_emf_limited``.

    Returns
    -------
    float
        ``current_loop``: the command clipped to ``[-Kt (V + Ke w) / R, Kt (V - Ke w) / R]``.
        ``back_emf_limited``: ``T_cmd - Kt^2 w / R`` clipped to ``+-peak_torque_nm`` and to the
        same voltage limits.
    """
    tcmd = torque_cmd_nm
    if drive_model == 1.0:
        tcmd = tcmd - kt_nm_per_a * kt_nm_per_a * motor_speed_rad_s / resistance_ohm
        if tcmd > peak_torque_nm:
            tcmd = peak_torque_nm
        elif tcmd < -peak_torque_nm:
            tcmd = -peak_torque_nm
    tmax = kt_nm_per_a * (bus_voltage_v - kt_nm_per_a * motor_speed_rad_s) / resistance_ohm
    tmin = -kt_nm_per_a * (bus_voltage_v + kt_nm_per_a * motor_speed_rad_s) / resistance_ohm
    return tmax if tcmd > tmax else (tmin if tcmd < tmin else tcmd)


# ---------------------------------------------------------------- hydraulic actuator
@compiled
def hydraulic_pressure_rate(pl, xv, vp, hyd):
    """Right-hand side of 5-4: the load pressure rate, Pa/s.

    Parameters
    ----------
    pl : float
        Load pressure PL, Pa.
    xv : float
        Spool position, m.
    vp : float
        Piston velocity, m/s (positive in the direction of the actuator force).
    hyd : numpy.ndarray
        Constants in the order of :data:`~sim_backend.vehicle_params.HYDRAULIC_CONSTANTS` (SI).

    Returns
    -------
    float
        ``-alpha A vp - beta PL + gamma xv sgn(D) sqrt(|D|)``, ``D = Ps - sgn(xv) PL``, Pa/s.
    """
    alpha, beta, gamma, ps, area = hyd[0], hyd[1], hyd[2], hyd[4], hyd[5]
    flow = 0.0
    if xv != 0.0:
        drop = ps - pl if xv > 0.0 else ps + pl
        root = math.sqrt(abs(drop))
        flow = gamma * xv * (root if drop >= 0.0 else -root)
    return -alpha * area * vp - beta * pl + flow


@compiled
def spool_rate(xv, current_a, hyd):
    """Right-hand side of 5-5: the spool velocity, m/s.

    Parameters
    ----------
    xv : float
        Spool position, m.
    current_a : float
        Valve current u, A.
    hyd : numpy.ndarray
        Constants (:data:`~sim_backend.vehicle_params.HYDRAULIC_CONSTANTS`).

    Returns
    -------
    float
        ``(K u - xv) / tau``, m/s.
    """
    return (hyd[6] * current_a - xv) / hyd[3]


@compiled
def spool_step(xv, current_a, decay, hyd):
    """Advance 5-5 exactly over one step at constant current.

    Parameters
    ----------
    xv : float
        Spool position at the start of the step, m.
    current_a : float
        Valve current, A.
    decay : float
        ``exp(-h / tau)`` for the step length h.
    hyd : numpy.ndarray
        Constants (:data:`~sim_backend.vehicle_params.HYDRAULIC_CONSTANTS`).

    Returns
    -------
    float
        Spool position at the end of the step, m.
    """
    target = hyd[6] * current_a
    return target + (xv - target) * decay


@compiled
def hydraulic_pressure_step(pl, xv, vp, h, hyd):
    """Advance 5-4 by one backward-Euler step of ``h`` s (``xv`` and ``vp`` held), in closed form.

    Solves ``PL1 = PL0 + h rate(PL1)`` (:func:`hydraulic_pressure_rate`), then limits the result
    to ``+-relief`` (the relief valves, an addition to 5-4). With ``s = sgn(xv)``,
    ``w = sgn(D1) sqrt(|D1|)`` and ``D1 = Ps - s PL1`` the equation is
    ``(1 + h beta) w |w| + h gamma |xv| w = (1 + h beta) Ps - s (PL0 - h alpha A vp)``, monotonic
    in ``w``, whose root is ``w = 2 R / (h G + sqrt((h G)^2 + 4 (1 + h beta) |R|))``.
    Unconditionally stable; its fixed point is the steady state of 5-4.

    Parameters
    ----------
    pl : float
        Load pressure at the start of the step, Pa.
    xv : float
        Spool position, m.
    vp : float
        Piston velocity, m/s.
    h : float
        Step length, s.
    hyd : numpy.ndarray
        Constants (:data:`~sim_backend.vehicle_params.HYDRAULIC_CONSTANTS`).

    Returns
    -------
    float
        Load pressure at the end of the step, Pa, limited to ``+-relief``.
    """
    alpha, beta, gamma, ps, area, relief = hyd[0], hyd[1], hyd[2], hyd[4], hyd[5], hyd[7]
    a = 1.0 + h * beta
    q = pl - h * alpha * area * vp
    if xv == 0.0:
        out = q / a
    else:
        s = 1.0 if xv > 0.0 else -1.0
        hg = h * gamma * abs(xv)
        r = a * ps - s * q
        w = 2.0 * r / (hg + math.sqrt(hg * hg + 4.0 * a * abs(r)))
        out = s * (ps - w * abs(w))
    if out > relief:
        return relief
    if out < -relief:
        return -relief
    return out


def hydraulic_steady_pressure_pa(current_a: float, hyd: np.ndarray) -> float:
    """Blocked-piston (vp = 0) steady load pressure of 5-4 at constant valve current, Pa.

    With ``xv = K u`` and ``s = sgn(u)``, ``beta PL = gamma xv sqrt(Ps - s PL)`` gives
    ``sqrt(Ps - s PL) = (-g + sqrt(g^2 + 4 beta^2 Ps)) / (2 beta)``, ``g = gamma K |u|``.

    Parameters
    ----------
    current_a : float
        Valve current, A.
    hyd : numpy.ndarray
        Constants (:data:`~sim_backend.vehicle_params.HYDRAULIC_CONSTANTS`).

    Returns
    -------
    float
        Steady load pressure, Pa (0 at zero current).
    """
    beta, gamma, ps, gain = float(hyd[1]), float(hyd[2]), float(hyd[4]), float(hyd[6])
    if current_a == 0.0:
        return 0.0
    g = gamma * gain * abs(current_a)
    root = (-g + math.sqrt(g * g + 4.0 * beta * beta * ps)) / (2.0 * beta)
    return math.copysign(ps - root * root, current_a)


# ---------------------------------------------------------------- MR damper
@compiled
def mr_max_force_n(current_a, mr):
    """P2(i) of 5-39, N.

    Parameters
    ----------
    current_a : float
        Coil current i, A (used as given; callers clamp it to ``[0, imax]``).
    mr : numpy.ndarray
        Constants in the order of :data:`~sim_backend.vehicle_params.MR_CONSTANTS` (SI).

    Returns
    -------
    float
        ``A0 + A1 i + A2 i^2 + A3 i^3 + A4 i^4``, N.
    """
    i = current_a
    return mr[0] + i * (mr[1] + i * (mr[2] + i * (mr[3] + i * mr[4])))


@compiled
def mr_shape(velocity_mps, mr):
    """Shape function Sb(v) of 5-40, 5-41 (dimensionless).

    Evaluated as ``sinh(b2 vr ln(b0 + b1 |vr|)) / cosh(b2 vr ln b0)``, which is 5-40 exactly
    (``x^a - x^-a = 2 sinh(a ln x)``) without overflowing powers.

    Parameters
    ----------
    velocity_mps : float
        Damper extension velocity v, m/s.
    mr : numpy.ndarray
        Constants (:data:`~sim_backend.vehicle_params.MR_CONSTANTS`, ``b1``, ``b2`` in s/m,
        ``v0`` in m/s).

    Returns
    -------
    float
        Sb(v); zero at ``v = v0``, its sign that of ``v - v0``.
    """
    b0, b1, b2, v0 = mr[5], mr[6], mr[7], mr[8]
    vr = velocity_mps - v0
    a = b2 * vr
    return math.sinh(a * math.log(b0 + b1 * abs(vr))) / math.cosh(a * math.log(b0))


@compiled
def mr_filter_rate_1_per_s(current_a, mr):
    """P1(i) of 5-43, 1/s (positive over ``[0, imax]`` for Table 5-4, condition 5-44).

    Parameters
    ----------
    current_a : float
        Coil current, A.
    mr : numpy.ndarray
        Constants (:data:`~sim_backend.vehicle_params.MR_CONSTANTS`).

    Returns
    -------
    float
        ``h0 + h1 i + h2 i^2``, 1/s.
    """
    i = current_a
    return mr[9] + i * (mr[10] + i * mr[11])


@compiled
def mr_force_rate(hysteretic_force_n, velocity_mps, current_a, mr):
    """Right-hand side of 5-46: the rate of the hysteretic force Fh, N/s.

    Parameters
    ----------
    hysteretic_force_n : float
        Fh, N.
    velocity_mps : float
        Damper extension velocity, m/s.
    current_a : float
        Coil current, A.
    mr : numpy.ndarray
        Constants (:data:`~sim_backend.vehicle_params.MR_CONSTANTS`).

    Returns
    -------
    float
        ``P1(i) (Sb(v) P2(i) - Fh)``, N/s.
    """
    p1 = mr_filter_rate_1_per_s(current_a, mr)
    return p1 * (mr_shape(velocity_mps, mr) * mr_max_force_n(current_a, mr) - hysteretic_force_n)


@compiled
def mr_force_step(hysteretic_force_n, velocity_mps, current_a, decay, mr):
    """Advance 5-46 exactly over one step at constant velocity and current.

    Parameters
    ----------
    hysteretic_force_n : float
        Fh at the start of the step, N.
    velocity_mps : float
        Damper extension velocity over the step, m/s.
    current_a : float
        Coil current, A.
    decay : float
        ``exp(-P1(i) h)`` for the step length h.
    mr : numpy.ndarray
        Constants (:data:`~sim_backend.vehicle_params.MR_CONSTANTS`).

    Returns
    -------
    float
        Fh at the end of the step, N.
    """
    target = mr_shape(velocity_mps, mr) * mr_max_force_n(current_a, mr)
    return target + (hysteretic_force_n - target) * decay


def mr_steady_force_n(velocity_mps: float, current_a: float, mr: np.ndarray) -> float:
    """Steady damper force at constant velocity and current (5-50 plus Fbias), N.

    Parameters
    ----------
    velocity_mps : float
        Damper extension velocity, m/s.
    current_a : float
        Coil current, A (clamped to ``[0, imax]``).
    mr : numpy.ndarray
        Constants (:data:`~sim_backend.vehicle_params.MR_CONSTANTS`).

    Returns
    -------
    float
        ``Sb(v) P2(i) + Fbias``, N.
    """
    i = min(max(float(current_a), 0.0), float(mr[13]))
    return float(mr_shape(float(velocity_mps), mr) * mr_max_force_n(i, mr) + mr[12])


# ---------------------------------------------------------------- one element alone
class HydraulicActuator:
    """One hydraulic actuator (5-4..5-6) integrated on its own.

    Parameters
    ----------
    params : VehicleParams, optional
        Parameter set (default: :func:`sim_backend.vehicle_params.load_vehicle_params`).

    Notes
    -----
    State: load pressure ``pressure_pa`` and spool position ``spool_m``, both 0 at start.
    :meth:`step` advances the spool exactly and the pressure by backward Euler, as the vehicle
    kernel does.
    """

    def __init__(self, params: Any = None):
        if params is None:
            params = load_vehicle_params()
        self.constants = hydraulic_constants(params)
        self.pressure_pa = 0.0
        self.spool_m = 0.0

    @property
    def force_n(self) -> float:
        """Actuator force ``A PL`` (5-6), N."""
        return float(self.constants[5] * self.pressure_pa)

    def step(self, dt_s: float, valve_current_a: float, piston_velocity_mps: float = 0.0) -> float:
        """Advance by ``dt_s`` at constant valve current and piston velocity.

        Parameters
        ----------
        dt_s : float
            Step, s (> 0).
        valve_current_a : float
            Valve current u, A.
        piston_velocity_mps : float
            Piston velocity vp, m/s (0: blocked piston).

        Returns
        -------
        float
            The force after the step, N.
        """
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        c = self.constants
        self.spool_m = float(spool_step(self.spool_m, float(valve_current_a),
                                        math.exp(-dt_s / c[3]), c))
        self.pressure_pa = float(hydraulic_pressure_step(self.pressure_pa, self.spool_m,
                                                         float(piston_velocity_mps), dt_s, c))
        return self.force_n


class MRDamper:
    """One MR damper (5-39..5-47) integrated on its own.

    Parameters
    ----------
    params : VehicleParams, optional
        Parameter set (default: :func:`sim_backend.vehicle_params.load_vehicle_params`).

    Notes
    -----
    State: the hysteretic force ``hysteretic_force_n`` (0 at start). :meth:`step` advances it
    exactly for the step's velocity and current, as the vehicle kernel does.
    """

    def __init__(self, params: Any = None):
        if params is None:
            params = load_vehicle_params()
        self.constants = mr_constants(params)
        self.max_current_a = float(self.constants[13])
        self.hysteretic_force_n = 0.0

    @property
    def force_n(self) -> float:
        """Damper force ``Fh + Fbias`` (5-47), N (positive resists extension)."""
        return float(self.hysteretic_force_n + self.constants[12])

    def step(self, dt_s: float, velocity_mps: float, current_a: float) -> float:
        """Advance by ``dt_s`` at constant extension velocity and coil current.

        Parameters
        ----------
        dt_s : float
            Step, s (> 0).
        velocity_mps : float
            Extension velocity v, m/s.
        current_a : float
            Coil current, A (clamped to ``[0, imax]``).

        Returns
        -------
        float
            The force after the step, N.
        """
        if not dt_s > 0.0:
            raise ValueError(f"dt_s must be > 0, got {dt_s}")
        c = self.constants
        i = min(max(float(current_a), 0.0), self.max_current_a)
        decay = math.exp(-float(mr_filter_rate_1_per_s(i, c)) * dt_s)
        self.hysteretic_force_n = float(mr_force_step(self.hysteretic_force_n,
                                                      float(velocity_mps), i, decay, c))
        return self.force_n
