"""Physics of the simulated 1:10 variable-stiffness quarter-car rig.

Three-DOF quarter car of section 4.1.3 (q = [ys, theta, d]) with a unilateral tire, standing on
a compliant road platform driven by a slider-crank, the crank driven in torque mode by a geared
servo motor; plus the drop-test fixture and the strut lock. The equations, the parameters and
their provenance are in ``docs/physics-model.md`` and ``sim_backend/rig_params.yaml``.

Coordinates (all vertical positions up positive, absolute, m):

- ``ys``: height of the body's wishbone pivot O minus the tire's free radius, so that the tire
  bottom (undeformed) is at ``ys + lD sin(theta)``;
- ``theta``: lower-wishbone angle, wheel up positive, 0 = horizontal;
- ``d``: horizontal distance of the strut top mount B from O;
- ``yp``: height of the road platform surface the tire stands on;
- ``phi``: crank angle, 0 = top dead centre (kinematic slider height
  ``r = rc cos(phi) + sqrt(lc^2 - rc^2 sin^2(phi)) - lc``, +rc at top and -rc at bottom dead
  centre).

Only the simulated ECUs and DAQ read this object's true state. Nothing here is random and
nothing reads a clock: two plants built from equal parameters and driven alike are bit-identical.

The substep kernel :func:`sim_backend.kernels.integrate_rig` is the one implementation of the
equations; it is compiled with numba (cached on disk, see :func:`sim_backend.jit.compiled`) and
takes the parameters as an array, so every plant of any parameters shares one compiled kernel.
"""

from __future__ import annotations

import math

import numpy as np

from sim_backend.kernels import (RIG_CONSTANTS, RIG_HOLD, RIG_LIFT_M, RIG_LIFTED, RIG_LOCK_M,
                                 RIG_LOCKED, RIG_OUTPUTS, RIG_STATE, RIG_TIME, RIG_TORQUE,
                                 RIG_VECTOR_LEN, TWO_PI, integrate_rig, rig_daq_tick)
from sim_backend.params import RigParams, load_rig_params
from sim_backend.plant_base import SteppedPlant


def slider_height_m(crank_angle_rad: float, crank_radius_m: float, rod_length_m: float) -> float:
    """Kinematic slider height of the slider-crank, relative to mid-stroke.

    Parameters
    ----------
    crank_angle_rad : float
        Crank angle phi, rad (0 = top dead centre).
    crank_radius_m, rod_length_m : float
        Crank radius rc and connecting-rod length lc, m.

    Returns
    -------
    float
        ``rc cos(phi) + sqrt(lc^2 - rc^2 sin^2(phi)) - lc``, m (``+rc`` at top dead centre).
    """
    s = math.sin(crank_angle_rad)
    return (crank_radius_m * math.cos(crank_angle_rad)
            + math.sqrt(rod_length_m ** 2 - (crank_radius_m * s) ** 2) - rod_length_m)


def slider_height_slope_m_per_rad(crank_angle_rad: float, crank_radius_m: float,
                                  rod_length_m: float) -> float:
    """Derivative dr/dphi of :func:`slider_height_m`, m/rad.

    Returns
    -------
    float
        ``-rc sin(phi) (1 + rc cos(phi) / sqrt(lc^2 - rc^2 sin^2(phi)))``, m/rad.
    """
    s = math.sin(crank_angle_rad)
    root = math.sqrt(rod_length_m ** 2 - (crank_radius_m * s) ** 2)
    return -crank_radius_m * s * (1.0 + crank_radius_m * math.cos(crank_angle_rad) / root)


class RigPlant(SteppedPlant):
    """The simulated rig's mechanics, advanced in fixed steps.

    Parameters
    ----------
    params : RigParams, optional
        Rig parameters (default: :func:`~sim_backend.params.load_rig_params` without overrides).

    Notes
    -----
    Start state: the unexcited passive equilibrium (:meth:`passive_equilibrium`), the crank at
    rest at ``crank_rest_angle_rad`` (bottom dead centre) and held (drive disabled), the strut
    released, the drop fixture not engaged, ``time_s = 0``.

    Integration: semi-implicit (symplectic) Euler at ``integration_rate_hz``; ``step(dt_s)``
    takes ``round(dt_s * integration_rate_hz)`` (at least one) equal substeps. Accelerations
    reported after a step are those of the last substep. :meth:`advance` runs many substeps of
    ``1 / integration_rate_hz`` in one kernel call and returns the accelerations of each.
    """

    def __init__(self, params: RigParams | None = None):
        self.params = params if params is not None else load_rig_params()
        p = self.params
        super().__init__(p.integration_rate_hz, RIG_VECTOR_LEN, RIG_TIME)
        self._derived = p.derived()
        self._prm = self._kernel_constants()
        self._x = self._v[RIG_STATE]        # views of the vector the kernel works on
        self._out = self._v[RIG_OUTPUTS]
        self._eq = self._solve_passive_equilibrium()
        self.reset_to_equilibrium()
        self._load_kernel()

    def _run_kernel(self, n: int, dt_s: float, each: bool, v: np.ndarray,
                    accel: np.ndarray) -> None:
        integrate_rig(n, dt_s, each, v, self._prm, accel)

    def advance(self, n_substeps: int, out: np.ndarray | None = None) -> np.ndarray:
        """Run ``n_substeps`` substeps of ``1 / integration_rate_hz`` s in one call, as
        :meth:`sim_backend.plant_base.SteppedPlant.advance` (the same kernel call, the same
        result and errors); the simulated rig's call, a positive ``int`` count and no ``out``,
        goes to the kernel without the checks' calls (once per control tick).

        Parameters
        ----------
        n_substeps : int
            Number of substeps (>= 1).
        out : numpy.ndarray, optional
            float64 array of shape (3, >= n_substeps) to write into.

        Returns
        -------
        numpy.ndarray
            Rows body, wheel and road vertical acceleration without gravity, m/s^2, one column
            after each substep.
        """
        if out is None and type(n_substeps) is int and n_substeps >= 1:
            out = np.empty((3, n_substeps))
            integrate_rig(n_substeps, self._substep_s, True, self._v, self._prm, out)
            return out
        return super().advance(n_substeps, out)

    def _load_kernel(self) -> None:
        """Compile or load the kernels now (the substep loop and :meth:`advance_sampled`'s),
        on scratch copies: the state is not touched."""
        super()._load_kernel()
        out = np.empty((1, 1))
        rig_daq_tick(1, self._substep_s, self._v.copy(), self._prm, np.zeros(1, dtype=np.int64), 1.0,
                     np.ones((3, 1)), np.empty((0, 1)), 1.0, -1.0, 1.0, out)

    def advance_sampled(self, n_substeps: int, daq, rows: np.ndarray, g_mps2: float) -> None:
        """Run ``n_substeps`` substeps as :meth:`advance` does and hand the simulated DAQ the
        accelerations after each, in one compiled call: bit for bit
        ``daq.append_accel_g(self.advance(n_substeps)[rows] / g_mps2)`` (the simulated rig's
        tick when the DAQ samples at the integration rate). An ``advance`` replaced on the
        instance is called, and its result handed to ``daq.append_accel_g``, instead.

        Parameters
        ----------
        n_substeps : int
            Number of substeps (>= 1), one DAQ sample each.
        daq : sim_backend.daq.SimulatedDaq
            The DAQ device (:meth:`~sim_backend.daq.SimulatedDaq.append_rig_substeps`).
        rows : numpy.ndarray
            int64 row of :meth:`advance`'s result (body, wheel, road) each DAQ channel samples.
        g_mps2 : float
            Standard gravity, m/s^2.
        """
        if "advance" in self.__dict__:  # replaced on the instance (a test's probe): through it
            daq.append_accel_g(self.advance(n_substeps)[rows] / g_mps2)
            return
        daq.append_rig_substeps(n_substeps, self._substep_s, self._v, self._prm, rows, g_mps2)

    # ------------------------------------------------------------------ commands
    def set_motor_torque(self, torque_nm: float) -> None:
        """Command the motor shaft torque (before the gearhead), N m.

        The drive's law (``motor_drive_model``: :func:`sim_backend.actuators.drive_torque_nm`),
        its current limit (``motor_peak_torque_nm``) and the back-EMF voltage limit apply; while
        the crank is held (:meth:`set_crank_hold`) the command is stored but the
        drive delivers no torque.
        """
        torque_nm = float(torque_nm)
        if not math.isfinite(torque_nm):
            raise ValueError(f"motor torque must be finite, got {torque_nm}")
        self._v[RIG_TORQUE] = torque_nm

    def set_crank_hold(self, hold: bool) -> None:
        """Disable the drive and hold the crank stationary (True), or enable torque mode (False).

        A 49:1 planetary gearhead with the motor's holding brake / position hold is modelled as
        not back-drivable: while held the crank speed is exactly zero whatever the tire load.
        """
        self._v[RIG_HOLD] = 1.0 if hold else 0.0
        if hold:
            self._x[9] = 0.0

    def set_strut_lock(self, position_m: float | None) -> None:
        """Lock the control mass at ``position_m`` (m, the strut coordinate d), or release it (None).

        Locked: a position servo moves d towards the target at most ``strut_lock_speed_m_per_s``
        (velocity ``clip(servo_gain * error, +-speed)``), then holds it rigidly; the horizontal
        strut is bypassed and the lock carries the whole horizontal force. Released: the
        passive spring-damper u = -bu d' - ku (d - l0d) of (4-66) plus carriage friction.
        """
        if position_m is None:
            self._v[RIG_LOCKED] = 0.0
            return
        position_m = float(position_m)
        if not math.isfinite(position_m):
            raise ValueError(f"strut lock position must be finite, got {position_m}")
        self._v[RIG_LOCKED] = 1.0
        self._v[RIG_LOCK_M] = position_m

    def hold_lifted(self, height_m: float) -> None:
        """Engage the drop fixture: lift the body until the tire hangs ``height_m`` above the road.

        The fixture moves the body vertically with a position servo (at most
        ``lift_speed_m_per_s``) towards the height at which the undeformed tire bottom is
        ``height_m`` above the platform surface, tracking the hanging wheel as it settles, then
        holds it. Wishbone and control mass stay free.
        """
        height_m = float(height_m)
        if not (math.isfinite(height_m) and height_m >= 0.0):
            raise ValueError(f"lift height must be finite and >= 0, got {height_m}")
        self._v[RIG_LIFTED] = 1.0
        self._v[RIG_LIFT_M] = height_m

    def release(self) -> None:
        """Release the drop fixture: the body falls freely (on its guides) from where it is held."""
        self._v[RIG_LIFTED] = 0.0

    def reset_to_equilibrium(self) -> None:
        """Put the rig in its start state (see the class notes); ``time_s`` keeps running."""
        eq = self._eq
        self._x[:] = [eq["body_position_m"], 0.0, eq["theta_rad"], 0.0, eq["strut_position_m"],
                      0.0, eq["road_position_m"], 0.0, eq["crank_angle_rad"], 0.0]
        self.set_motor_torque(0.0)
        self.set_crank_hold(True)
        self.set_strut_lock(None)
        self.release()
        self._out[:] = [0.0, 0.0, 0.0, eq["tire_force_n"], 0.0,
                        eq["strut_force_n"], 0.0]

    # ------------------------------------------------------------------ readouts
    @property
    def crank_angle_rad(self) -> float:
        """Crank angle, rad, wrapped to [0, 2 pi) (0 = top dead centre)."""
        return float(self._x[8]) % TWO_PI

    @property
    def crank_speed_rad_s(self) -> float:
        """Crank (gearhead output) speed, rad/s."""
        return float(self._x[9])

    @property
    def motor_torque_nm(self) -> float:
        """Torque the motor delivers at its shaft after current and voltage limits, N m."""
        return float(self._out[6])

    @property
    def motor_current_a(self) -> float:
        """Motor current, A (delivered torque / torque constant)."""
        return float(self._out[6]) / self.params.motor_torque_constant_nm_per_a

    @property
    def strut_position_m(self) -> float:
        """Control mass position d, m."""
        return float(self._x[4])

    @property
    def strut_velocity_mps(self) -> float:
        """Control mass velocity d', m/s."""
        return float(self._x[5])

    @property
    def strut_force_n(self) -> float:
        """Horizontal force on the control mass from the horizontal strut (released) or the lock, N."""
        return float(self._out[5])

    @property
    def body_accel_mps2(self) -> float:
        """Body vertical acceleration without gravity, m/s^2 (what the body accelerometer sees)."""
        return float(self._out[0])

    @property
    def wheel_accel_mps2(self) -> float:
        """Wheel hub vertical acceleration without gravity, m/s^2."""
        return float(self._out[1])

    @property
    def road_accel_mps2(self) -> float:
        """Road platform vertical acceleration without gravity, m/s^2."""
        return float(self._out[2])

    @property
    def body_position_m(self) -> float:
        """Body coordinate ys, m (see the module notes)."""
        return float(self._x[0])

    @property
    def theta_rad(self) -> float:
        """Lower-wishbone angle theta, rad (wheel up positive)."""
        return float(self._x[2])

    @property
    def wheel_position_m(self) -> float:
        """Height of the undeformed tire bottom ``ys + lD sin(theta)``, m."""
        x = self._x
        return float(x[0]) + self.params.arm_wheel_length_m * math.sin(float(x[2]))

    @property
    def road_position_m(self) -> float:
        """Road platform surface height yp, m."""
        return float(self._x[6])

    @property
    def tire_force_n(self) -> float:
        """Tire contact force, N (>= 0: the tire cannot pull)."""
        return float(self._out[3])

    @property
    def platform_drive_force_n(self) -> float:
        """Force of the slider-crank on the platform, N (0 inside the pin clearance)."""
        return float(self._out[4])

    @property
    def crank_held(self) -> bool:
        """True while the drive is disabled and the crank held."""
        return bool(self._v[RIG_HOLD])

    def state(self) -> dict[str, float]:
        """The full mechanical state (for tests and the fit), SI units."""
        x = self._x.tolist()
        return {"body_position_m": x[0], "body_velocity_mps": x[1], "theta_rad": x[2],
                "theta_rate_rad_s": x[3], "strut_position_m": x[4], "strut_velocity_mps": x[5],
                "road_position_m": x[6], "road_velocity_mps": x[7],
                "crank_angle_rad": x[8] % TWO_PI, "crank_speed_rad_s": x[9]}

    def set_state(self, **state: float) -> None:
        """Overwrite parts of the mechanical state (tests, the fit); keys as in :meth:`state`.

        Raises
        ------
        KeyError
            For a name that is not a state variable.
        """
        index = {"body_position_m": 0, "body_velocity_mps": 1, "theta_rad": 2,
                 "theta_rate_rad_s": 3, "strut_position_m": 4, "strut_velocity_mps": 5,
                 "road_position_m": 6, "road_velocity_mps": 7, "crank_angle_rad": 8,
                 "crank_speed_rad_s": 9}
        for name, value in state.items():
            if name not in index:
                raise KeyError(f"unknown state variable {name!r}; known: {', '.join(index)}")
            self._x[index[name]] = float(value)

    # ------------------------------------------------------------------ statics
    def passive_equilibrium(self) -> dict[str, float]:
        """The unexcited passive static equilibrium, computed from the static equations.

        Returns
        -------
        dict
            ``strut_position_m`` (d0), ``theta_rad``, ``body_position_m`` (ys),
            ``wheel_position_m``, ``road_position_m``, ``crank_angle_rad`` (the rest angle),
            ``tire_force_n`` and ``strut_force_n`` (horizontal strut force on the control
            mass), SI units.
        """
        return dict(self._eq)

    def _static_residuals(self, theta: float, d: float) -> tuple[float, float, float]:
        p, dv = self.params, self._derived
        g = p.gravity_m_per_s2
        la, ld, h = p.arm_strut_length_m, p.arm_wheel_length_m, p.strut_mount_height_m
        s, c = math.sin(theta), math.cos(theta)
        dx, dy = d - la * c, h - la * s
        ls = math.hypot(dx, dy)
        tension = p.strut_stiffness_n_per_m * (ls - dv["strut_free_length_m"])
        ls_max = dv["strut_static_length_m"] + p.strut_topout_extension_m
        ls_min = dv["strut_static_length_m"] - p.strut_bumpstop_compression_m
        if ls > ls_max:
            tension += p.strut_stop_stiffness_n_per_m * (ls - ls_max)
        elif ls < ls_min:
            tension += p.strut_stop_stiffness_n_per_m * (ls - ls_min)
        weight = dv["static_tire_force_n"]
        u = -p.horizontal_strut_stiffness_n_per_m * (d - dv["horizontal_free_position_m"])
        r2 = ld * c * weight - p.wheel_mass_kg * g * ld * c - tension * la * (d * s - h * c) / ls
        r3 = -tension * dx / ls + u
        return r2, r3, u

    def _solve_passive_equilibrium(self) -> dict[str, float]:
        p, dv = self.params, self._derived
        theta, d = 0.05, p.design_control_position_m + 0.01   # deliberately off the design point
        for _ in range(50):
            r2, r3, _u = self._static_residuals(theta, d)
            eps = 1e-7
            a2, a3, _ = self._static_residuals(theta + eps, d)
            b2, b3, _ = self._static_residuals(theta, d + eps)
            j11, j12, j21, j22 = (a2 - r2) / eps, (b2 - r2) / eps, (a3 - r3) / eps, (b3 - r3) / eps
            det = j11 * j22 - j12 * j21
            dth = (r2 * j22 - r3 * j12) / det
            dd = (j11 * r3 - j21 * r2) / det
            theta, d = theta - dth, d - dd
            if abs(dth) < 1e-13 and abs(dd) < 1e-13:
                break
        r2, r3, u = self._static_residuals(theta, d)
        weight = dv["static_tire_force_n"]
        g = p.gravity_m_per_s2
        phi0 = p.crank_rest_angle_rad
        r0 = slider_height_m(phi0, p.crank_radius_m, p.rod_length_m)
        yp = r0 - p.platform_pin_clearance_m - (weight + p.platform_mass_kg * g) / p.platform_stiffness_n_per_m
        wheel = yp - weight / p.tire_stiffness_n_per_m
        ys = wheel - p.arm_wheel_length_m * math.sin(theta)
        return {"strut_position_m": d, "theta_rad": theta, "body_position_m": ys,
                "wheel_position_m": wheel, "road_position_m": yp, "crank_angle_rad": phi0 % TWO_PI,
                "tire_force_n": weight, "strut_force_n": u,
                "static_residual_moment_nm": r2, "static_residual_force_n": r3}

    # ------------------------------------------------------------------ the inner loop
    def _kernel_constants(self) -> np.ndarray:
        """The constants of :func:`sim_backend.kernels.integrate_rig` in its unpacking order
        (``RIG_CONSTANTS``)."""
        p, dv = self.params, self._derived
        g = p.gravity_m_per_s2
        ms, mu, md, mp = p.body_mass_kg, p.wheel_mass_kg, p.control_mass_kg, p.platform_mass_kg
        ld = p.arm_wheel_length_m
        rc, lc = p.crank_radius_m, p.rod_length_m
        kt_m = p.motor_torque_constant_nm_per_a
        vs = p.friction_smoothing_speed_m_per_s
        z_mesh = float(round(p.gear_mesh_order))   # integer: sin(z phi) continuous at the wrap
        te_amp = p.gear_transmission_error_rad
        values = {
            "g": g, "md": md, "mp": mp, "mt": ms + mu + md, "ld": ld,
            "la": p.arm_strut_length_m, "hh": p.strut_mount_height_m,
            "mld": mu * ld, "jarm": p.arm_inertia_kg_m2 + mu * ld * ld,
            "ks": p.strut_stiffness_n_per_m, "bs": p.strut_damping_n_s_per_m,
            "l0s": dv["strut_free_length_m"],
            "ls_max": dv["strut_static_length_m"] + p.strut_topout_extension_m,
            "ls_min": dv["strut_static_length_m"] - p.strut_bumpstop_compression_m,
            "kstop": p.strut_stop_stiffness_n_per_m,
            "ku": p.horizontal_strut_stiffness_n_per_m, "bu": p.horizontal_strut_damping_n_s_per_m,
            "l0d": dv["horizontal_free_position_m"],
            "f_cm": p.control_mass_friction_n, "f_bg": p.body_guide_friction_n,
            "f_pg": p.platform_guide_friction_n, "vs": vs, "ws": vs / 0.01,
            "kt": p.tire_stiffness_n_per_m, "bt": p.tire_damping_n_s_per_m,
            "rc": rc, "lc": lc, "rc2": rc * rc, "lc2": lc * lc,
            "kp": p.platform_stiffness_n_per_m, "bp": p.platform_damping_n_s_per_m,
            "gap": p.platform_pin_clearance_m, "mpg": mp * g,
            "ngear": p.gear_ratio, "eta": p.gear_efficiency,
            "jeq": dv["crank_equivalent_inertia_kg_m2"],
            "kt_m": kt_m, "r_w": p.motor_winding_resistance_ohm,
            "v_bus": kt_m * p.motor_no_load_speed_rad_s, "t_peak": p.motor_peak_torque_nm,
            "bc": p.crank_viscous_friction_nm_s_per_rad, "tcc": p.crank_coulomb_friction_nm,
            "k_servo": p.servo_gain_1_per_s,
            "v_lock": p.strut_lock_speed_m_per_s, "v_lift": p.lift_speed_m_per_s,
            "z_mesh": z_mesh, "te_amp": te_amp, "te_z": te_amp * z_mesh,
            "drive": p.motor_drive_model,
        }
        return np.array([float(values[name]) for name in RIG_CONSTANTS], dtype=np.float64)
