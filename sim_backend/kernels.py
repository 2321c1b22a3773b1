"""The compiled kernels of the simulated backend's plants: the substep loops and the road.

- :func:`integrate_rig`: the 1:10 rig of :class:`sim_backend.plant.RigPlant` (the equations in
  that module's notes and ``docs/physics-model.md``);
- :func:`integrate_full_scale`, :func:`integrate_two_dof`: the full-scale three-DOF car and the
  linear two-DOF car of :class:`sim_backend.vehicle.VehiclePlant` (``docs/vehicle-models.md``);
- :func:`road_kinematics`: a road profile's height, velocity and acceleration
  (:meth:`sim_backend.roads.RoadProfile.kernel_array`);
- :func:`daq_volts`: the simulated DAQ's sensor, noise and ADC arithmetic in one pass
  (:meth:`sim_backend.daq.SimulatedDaq.append_accel_g`);
- :func:`rig_daq_tick`: one control tick of the simulated rig in one call, :func:`integrate_rig`
  then :func:`daq_volts` on the rows the DAQ samples, divided by g
  (:meth:`sim_backend.plant.RigPlant.advance_sampled`).

Each kernel works in place on one float64 vector per plant (state, outputs of the last
substep, commands, time: the layouts below), so a call marshals few arguments, and takes the
plant's constants as an array in the order of ``RIG_CONSTANTS`` / ``FULL_SCALE_CONSTANTS`` /
``TWO_DOF_CONSTANTS``: every plant of any parameters shares one compiled kernel. Nothing is
random and nothing reads a clock.

The kernels are compiled with numba and cached on disk (:func:`sim_backend.jit.compiled`). The
vehicle kernels call the compiled functions of :mod:`sim_backend.actuators`; numba's cache does
not notice edits to another file, so after changing ``actuators.py`` delete
``sim_backend/__pycache__/kernels.*.nb[ci]`` (or touch this file).
"""

from __future__ import annotations

import math

import numpy as np

from sim_backend.actuators import (drive_torque_nm, hydraulic_pressure_step,
                                   mr_filter_rate_1_per_s, mr_force_step, spool_step)
from sim_backend.jit import compiled

TWO_PI = 2.0 * math.pi


# ====================================================================== the road
@compiled
def road_kinematics(t, road):
    """Road height, velocity and acceleration at time ``t`` for the array of
    :meth:`sim_backend.roads.RoadProfile.kernel_array` (code 0 flat, 1 bump, 2 hump, 3 sine,
    4 random)."""
    code = road[0]
    tau = t - road[1]
    if code == 0.0 or tau < 0.0:
        return 0.0, 0.0, 0.0
    if code == 4.0:
        return _random_road_kinematics(tau, road)
    if code == 1.0:
        if tau > road[4]:
            return 0.0, 0.0, 0.0
        half, w = 0.5 * road[2], road[3]
        return (half * (1.0 - math.cos(w * tau)), half * w * math.sin(w * tau),
                half * w * w * math.cos(w * tau))
    if code == 2.0:
        sig = road[4]
        u = (tau - road[3]) / sig
        e = road[2] * math.exp(-0.5 * u * u)
        return e, -e * u / sig, e * (u * u - 1.0) / (sig * sig)
    amp, w = road[2], road[3]
    return amp * math.sin(w * tau), amp * w * math.cos(w * tau), -amp * w * w * math.sin(w * tau)


@compiled
def _random_road_kinematics(tau, road):
    """Code 4, an ISO 8608 random road (:class:`sim_backend.roads.RoadProfile` kind ``random``):
    ``[4, t0, v, m, fade_s, n_1..n_m, a_1..a_m, phi_1..phi_m]``, the sum of ``m`` sinusoids
    ``a_k sin(2 pi n_k x + phi_k)`` at ``x = v tau`` (n in cycles/m, a in m), faded in by
    ``(1 - cos(pi tau / fade_s)) / 2`` over the first ``fade_s`` seconds."""
    v = road[2]
    m = int(road[3])
    fade = road[4]
    x = v * tau
    s = sd = sdd = 0.0
    for k in range(m):
        n = road[5 + k]
        a = road[5 + m + k]
        w = TWO_PI * n * v
        ph = TWO_PI * n * x + road[5 + 2 * m + k]
        sn = math.sin(ph)
        s += a * sn
        sd += a * w * math.cos(ph)
        sdd -= a * w * w * sn
    if tau >= fade:
        return s, sd, sdd
    q = math.pi / fade
    g = 0.5 * (1.0 - math.cos(q * tau))
    gd = 0.5 * q * math.sin(q * tau)
    gdd = 0.5 * q * q * math.cos(q * tau)
    return g * s, gd * s + g * sd, gdd * s + 2.0 * gd * sd + g * sdd


# ====================================================================== the vehicle plants
# full-scale vector: state, outputs of the last substep, commands, time
#: ys, ys', theta, theta', d, d', e0, e1, e2, e3 (e*: the force elements' states)
FULL_STATE = slice(0, 10)
#: body, wheel, road accel; tire force; strut tension; vertical element force; horizontal
#: element force; horizontal strut / lock force; ls'
FULL_OUTPUTS = slice(10, 19)
FULL_LOCKED, FULL_LOCK_M, FULL_CURRENT_V, FULL_CURRENT_H, FULL_TIME = range(19, 24)
FULL_VECTOR_LEN = 24
# two-DOF vector
TWO_DOF_STATE = slice(0, 4)      # zs, zs', zu, zu'
#: body, wheel, road accel; suspension force (from static); tire force
TWO_DOF_OUTPUTS = slice(4, 9)
TWO_DOF_DAMPING, TWO_DOF_STIFFNESS, TWO_DOF_TIME = range(9, 12)
TWO_DOF_VECTOR_LEN = 12

#: The full-scale kernel's code (``elem``) of each force-element variant.
ELEMENT_CODES = {"none": 0.0, "hydraulic": 1.0, "hydraulic_vertical": 1.0,
                 "hydraulic_horizontal": 1.0, "mr": 2.0}

#: Order of the full-scale kernel's constants (must match its unpacking line).
FULL_SCALE_CONSTANTS = ("g", "mt", "md", "ld", "la", "hh", "ic", "mld", "ks", "bs", "l0s",
                        "z_bump", "z_rebound", "kstop", "ku", "bu", "l0d", "kt", "bt", "k_servo",
                        "v_lock", "elem")
#: Order of the two-DOF kernel's constants (must match its unpacking line).
TWO_DOF_CONSTANTS = ("ms", "mu", "kt", "bt", "x1s", "g")


@compiled
def integrate_full_scale(n, dt, each, v, prm, road, hyd, mr, accel):
    """Run ``n`` semi-implicit Euler substeps of the three-DOF car on the vector ``v`` (in place).

    ``v``: layout ``FULL_STATE``, ``FULL_OUTPUTS``, commands, time; ``prm``:
    ``FULL_SCALE_CONSTANTS``; ``road``: :meth:`sim_backend.roads.RoadProfile.kernel_array`;
    ``hyd``, ``mr``: the actuator constants (:mod:`sim_backend.vehicle_params`). ``each`` false:
    substeps of ``dt / n`` and the time advanced by ``dt`` at the end (one ``step(dt)``); true:
    substeps of ``dt``, the time advanced by ``dt`` after each and the body, wheel and road
    accelerations of substep ``i`` written to column ``i`` of ``accel``.
    """
    (g, mt, md, ld, la, hh, ic, mld, ks, bs, l0s, z_bump, z_rebound, kstop, ku, bu, l0d, kt, bt,
     k_servo, v_lock, elem) = prm
    sin, cos, sqrt = math.sin, math.cos, math.sqrt
    ys, vys, th, vth, d, vd, e0, e1, e2, e3 = (v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7],
                                               v[8], v[9])
    locked = v[FULL_LOCKED] != 0.0
    target = v[FULL_LOCK_M]
    cur_v = v[FULL_CURRENT_V]
    cur_h = v[FULL_CURRENT_H]
    t = v[FULL_TIME]
    h = dt if each else dt / n
    tr = t
    hydraulic = elem == 1.0
    damper = elem == 2.0
    decay_v = decay_h = 0.0
    if hydraulic:
        decay_v = math.exp(-h / hyd[3])
        decay_h = decay_v
    elif damper:
        decay_v = math.exp(-mr_filter_rate_1_per_s(cur_v, mr) * h)
        decay_h = math.exp(-mr_filter_rate_1_per_s(cur_h, mr) * h)
    fbias = mr[12]
    area = hyd[5]
    ays = ath = ad = ft = ten = fv = fh = fu = lsdot = rdd = 0.0
    s = sin(th)
    c = cos(th)
    for i in range(n):
        r, rd, rdd = road_kinematics(tr, road)
        # vertical strut A-B
        dx = d - la * c
        dy = hh - la * s
        ls = sqrt(dx * dx + dy * dy)
        lsth = la * (d * s - hh * c) / ls
        lsd = dx / ls
        lsdot = lsth * vth + lsd * vd
        # force elements: fv extends the strut, fh pushes the control mass towards +d
        if hydraulic:
            fv = area * e0
            fh = area * e2
        elif damper:
            fv = -(e0 + fbias)
            fh = -(e2 + fbias)
        ten = ks * (ls - l0s) + bs * lsdot
        tnet = ten - fv
        # bump / rebound stop between wishbone and body: force on the wheel, up positive
        zrel = ld * s
        fstop = 0.0
        if zrel > z_bump:
            fstop = -kstop * (zrel - z_bump)
        elif zrel < -z_rebound:
            fstop = -kstop * (zrel + z_rebound)
        # linear tire
        ft = kt * (r - ys - ld * s) + bt * (rd - vys - ld * c * vth)
        # control mass
        if locked:
            vnew = k_servo * (target - d)
            if vnew > v_lock:
                vnew = v_lock
            elif vnew < -v_lock:
                vnew = -v_lock
            ad = (vnew - vd) / h
            fu = md * ad + tnet * lsd - fh
        else:
            fu = -bu * vd - ku * (d - l0d)
            ad = (fu + fh - tnet * lsd) / md
        # body and wishbone: M(theta) [ys'', theta''] = [f1, f2]  (4-2)
        mc = mld * c
        jth = ic + mld * ld * c * c
        w2 = vth * vth
        f1 = ft - mt * g + mld * s * w2
        f2 = ld * c * (ft + fstop) - mc * g + mld * ld * c * s * w2 - tnet * lsth
        det = mt * jth - mc * mc
        ays = (jth * f1 - mc * f2) / det
        ath = (mt * f2 - mc * f1) / det
        awh = ays + ld * (c * ath - s * w2)
        # semi-implicit Euler: velocities, then the elements with the new velocities, positions
        vys += ays * h
        vth += ath * h
        vd += ad * h
        if hydraulic:
            if hyd[8] != 0.0:
                e1 = spool_step(e1, cur_v, decay_v, hyd)
                e0 = hydraulic_pressure_step(e0, e1, lsth * vth + lsd * vd, h, hyd)
            if hyd[9] != 0.0:
                e3 = spool_step(e3, cur_h, decay_h, hyd)
                e2 = hydraulic_pressure_step(e2, e3, vd, h, hyd)
        elif damper:
            e0 = mr_force_step(e0, lsth * vth + lsd * vd, cur_v, decay_v, mr)
            e2 = mr_force_step(e2, vd, cur_h, decay_h, mr)
        ys += vys * h
        th += vth * h
        d += vd * h
        s = sin(th)
        c = cos(th)
        if each:
            t += dt
            tr = t
            accel[0, i] = ays
            accel[1, i] = awh
            accel[2, i] = rdd
        else:
            tr += h
        if i == n - 1:
            v[11] = awh
    if not each:
        t += dt
    v[0] = ys
    v[1] = vys
    v[2] = th
    v[3] = vth
    v[4] = d
    v[5] = vd
    v[6] = e0
    v[7] = e1
    v[8] = e2
    v[9] = e3
    v[10] = ays
    v[12] = rdd
    v[13] = ft
    v[14] = ten
    v[15] = fv
    v[16] = fh
    v[17] = fu
    v[18] = lsdot
    v[FULL_TIME] = t


@compiled
def integrate_two_dof(n, dt, each, v, prm, road, accel):
    """Run ``n`` semi-implicit Euler substeps of the two-DOF car on ``v`` (layout ``TWO_DOF_*``);
    ``each`` as in :func:`integrate_full_scale`."""
    ms, mu, kt, bt, x1s, g = prm
    zs, vzs, zu, vzu = v[0], v[1], v[2], v[3]
    cdamp = v[TWO_DOF_DAMPING]
    kspring = v[TWO_DOF_STIFFNESS]
    t = v[TWO_DOF_TIME]
    h = dt if each else dt / n
    tr = t
    azs = azu = rdd = fs = ft = 0.0
    for i in range(n):
        r, rd, rdd = road_kinematics(tr, road)
        fs = -kspring * (zs - zu - x1s) - cdamp * (vzs - vzu)
        ft = kt * (r - zu) + bt * (rd - vzu)
        azs = fs / ms
        azu = (ft - ms * g - fs - mu * g) / mu
        vzs += azs * h
        vzu += azu * h
        zs += vzs * h
        zu += vzu * h
        if each:
            t += dt
            tr = t
            accel[0, i] = azs
            accel[1, i] = azu
            accel[2, i] = rdd
        else:
            tr += h
    if not each:
        t += dt
    v[0] = zs
    v[1] = vzs
    v[2] = zu
    v[3] = vzu
    v[4] = azs
    v[5] = azu
    v[6] = rdd
    v[7] = fs
    v[8] = ft
    v[TWO_DOF_TIME] = t



# ====================================================================== the 1:10 rig
# layout of the plant's float64 vector (one array, so a kernel call marshals few arguments)
RIG_STATE = slice(0, 10)        # ys, ys', theta, theta', d, d', yp, yp', phi, phi'
RIG_OUTPUTS = slice(10, 17)     # body, wheel, road accel; tire, drive, strut force; motor torque
RIG_HOLD, RIG_TORQUE, RIG_LOCKED, RIG_LOCK_M, RIG_LIFTED, RIG_LIFT_M, RIG_TIME = range(17, 24)
RIG_VECTOR_LEN = 24

#: Order of the constants array of :func:`integrate_rig` (must match its unpacking line).
RIG_CONSTANTS = (
    "g", "md", "mp", "mt", "ld", "la", "hh", "mld", "jarm", "ks", "bs", "l0s", "ls_max", "ls_min",
    "kstop", "ku", "bu", "l0d", "f_cm", "f_bg", "f_pg", "vs", "ws", "kt", "bt", "rc", "lc", "rc2",
    "lc2", "kp", "bp", "gap", "mpg", "ngear", "eta", "jeq", "kt_m", "r_w", "v_bus", "t_peak", "bc",
    "tcc", "k_servo", "v_lock", "v_lift", "z_mesh", "te_amp", "te_z", "drive",
)


@compiled
def integrate_rig(n, dt, each, v, prm, accel):
    """Run ``n`` semi-implicit Euler substeps on the plant vector ``v`` (in place).

    ``v`` holds the state, the outputs of the last substep, the commands and the time (layout
    ``RIG_STATE``, ``RIG_OUTPUTS``, ``RIG_HOLD`` ...); ``prm`` the constants (``RIG_CONSTANTS``).
    With ``each`` false: substeps of ``dt / n``, the crank angle wrapped once at the end, the
    time advanced by ``dt``, ``accel`` not touched (one ``step(dt)``). With ``each`` true:
    substeps of ``dt``, the angle wrapped and the time advanced by ``dt`` after every substep,
    and columns ``0 .. n - 1`` of the (3, >= n) array ``accel`` receive the body, wheel and road
    accelerations after each substep (exactly ``n`` calls of ``step(dt)``).
    """
    (g, md, mp, mt, ld, la, hh, mld, jarm, ks, bs, l0s, ls_max, ls_min, kstop, ku, bu, l0d, f_cm,
     f_bg, f_pg, vs, ws, kt, bt, rc, lc, rc2, lc2, kp, bp, gap, mpg, ngear, eta, jeq, kt_m, r_w,
     v_bus, t_peak, bc, tcc, k_servo, v_lock, v_lift, z_mesh, te_amp, te_z, drive) = prm
    sin, cos, sqrt = math.sin, math.cos, math.sqrt
    ys, vys, th, vth, d, vd, yp, vyp, phi, om = (v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7],
                                                 v[8], v[9])
    hold = v[RIG_HOLD] != 0.0
    torque_cmd = v[RIG_TORQUE]
    locked = v[RIG_LOCKED] != 0.0
    lock_target = v[RIG_LOCK_M]
    lifted = v[RIG_LIFTED] != 0.0
    lift_height = v[RIG_LIFT_M]
    t = v[RIG_TIME]
    h = dt if each else dt / n
    ays = ath = ap = ft = fc = fu = tm = 0.0
    # sin and cos of the wishbone angle, carried from the end of one substep to the next
    s = sin(th)
    c = cos(th)
    # the motor torque (without the speed-dependent limit) is constant over the step
    if hold:
        om = 0.0
        tcmd = 0.0
    else:
        tcmd = t_peak if torque_cmd > t_peak else (-t_peak if torque_cmd < -t_peak else torque_cmd)
    for i in range(n):
        # vertical strut A-B: length, its partial derivatives, tension (positive pulls)
        dx = d - la * c
        dy = hh - la * s
        ls = sqrt(dx * dx + dy * dy)
        lsth = la * (d * s - hh * c) / ls
        lsd = dx / ls
        ten = ks * (ls - l0s) + bs * (lsth * vth + lsd * vd)
        if ls > ls_max:
            ten += kstop * (ls - ls_max)
        elif ls < ls_min:
            ten += kstop * (ls - ls_min)
        # unilateral tire between the wheel and the platform
        delta = yp - ys - ld * s
        if delta > 0.0:
            ft = kt * delta + bt * (vyp - vys - ld * c * vth)
            if ft < 0.0:
                ft = 0.0
        else:
            ft = 0.0
        # control mass
        if locked:
            err = lock_target - d
            vnew = k_servo * err
            if vnew > v_lock:
                vnew = v_lock
            elif vnew < -v_lock:
                vnew = -v_lock
            ad = (vnew - vd) / h
            fu = md * ad + ten * lsd
        else:
            fu = -bu * vd - ku * (d - l0d)
            # Coulomb friction as a velocity-dependent damper, implicit in d'
            vnew = (vd + h * (fu - ten * lsd) / md) / (1.0 + h * f_cm / ((abs(vd) + vs) * md))
            ad = (vnew - vd) / h
        # body and wishbone: M(theta) [ys'', theta''] = [f1, f2]
        mc = mld * c
        f2 = ld * c * ft - mc * g - ten * lsth
        if lifted:
            err = yp + lift_height - ld * s - ys
            vnew = k_servo * err
            if vnew > v_lift:
                vnew = v_lift
            elif vnew < -v_lift:
                vnew = -v_lift
            ays = (vnew - vys) / h
            ath = (f2 - mc * ays) / jarm
        else:
            f1 = ft - f_bg * vys / (abs(vys) + vs) - mt * g + mld * s * vth * vth
            det = mt * jarm - mc * mc
            ays = (jarm * f1 - mc * f2) / det
            ath = (mt * f2 - mc * f1) / det
        # slider-crank kinematics and the compliant, clearance-afflicted platform drive
        # psi = phi + te sin(z phi): the gearhead's transmission error at its output
        # mesh (z tooth meshes per crank revolution) shifts the effective crank angle
        zphi = z_mesh * phi
        psi = phi + te_amp * sin(zphi)
        dpsi = 1.0 + te_z * cos(zphi)
        sp = sin(psi)
        cp = cos(psi)
        root = sqrt(lc2 - rc2 * sp * sp)
        drdphi = -rc * sp * (1.0 + rc * cp / root) * dpsi
        e = rc * cp + root - lc - yp
        if e > gap:
            fc = kp * (e - gap) + bp * (drdphi * om - vyp)
        elif e < -gap:
            fc = kp * (e + gap) + bp * (drdphi * om - vyp)
        else:
            fc = 0.0
        vnew = (vyp + h * (fc - ft - mpg) / mp) / (1.0 + h * f_pg / ((abs(vyp) + vs) * mp))
        ap = (vnew - vyp) / h
        # crank: the drive's torque law (sim_backend.actuators), friction, the platform load
        if hold:
            aom = 0.0
            tm = 0.0
        else:
            tm = drive_torque_nm(tcmd, ngear * om, kt_m, r_w, v_bus, t_peak, drive)
            aom = (eta * ngear * tm - tcc * om / (abs(om) + ws) - bc * om - fc * drdphi) / jeq
        # semi-implicit Euler: velocities first, positions with the new velocities
        vys += ays * h
        ys += vys * h
        vth += ath * h
        th += vth * h
        vd += ad * h
        d += vd * h
        vyp += ap * h
        yp += vyp * h
        om += aom * h
        phi += om * h
        s = sin(th)
        c = cos(th)
        if each:
            if phi >= TWO_PI or phi < 0.0:
                phi %= TWO_PI
            t += dt
            accel[0, i] = ays
            accel[1, i] = ays + ld * (c * ath - s * vth * vth)
            accel[2, i] = ap
    if phi >= TWO_PI or phi < 0.0:
        phi %= TWO_PI
    if not each:
        t += dt
    v[0] = ys
    v[1] = vys
    v[2] = th
    v[3] = vth
    v[4] = d
    v[5] = vd
    v[6] = yp
    v[7] = vyp
    v[8] = phi
    v[9] = om
    v[10] = ays
    v[11] = ays + ld * (c * ath - s * vth * vth)
    v[12] = ap
    v[13] = ft
    v[14] = fc
    v[15] = fu
    v[16] = tm
    v[RIG_TIME] = t


# ====================================================================== the simulated DAQ

@compiled
def daq_volts(accel_g, gain_code, bias_code, noise, noise_code, lsb_v, code_min, code_max, out):
    """The DAQ's readings of one block of true accelerations, into ``out`` (volts).

    Per sample, in numpy's order of :meth:`sim_backend.daq.SimulatedDaq.append_accel_g` before
    this kernel (so bit for bit the same, IEEE double arithmetic without contraction):
    ``code = accel_g * gain_code + bias_code (+ noise * noise_code)``, rounded half to even,
    clipped to ``[code_min, code_max]``, times ``lsb_v``.

    Parameters
    ----------
    accel_g : numpy.ndarray
        True accelerations, g, shape (n_channels, n), C-contiguous.
    gain_code, bias_code, noise_code : numpy.ndarray
        Per channel: ADC codes per g, codes at zero acceleration, codes per unit of noise.
    noise : numpy.ndarray
        Standard normal draws, shape (n, n_channels) (sample-major, as drawn), or shape
        (0, n_channels) for no noise.
    lsb_v, code_min, code_max : float
        Volts per code and the code range.
    out : numpy.ndarray
        float64 array of shape (n_channels, n) written with the volts.

    Returns
    -------
    bool
        True if a code was NaN (``out`` is then incomplete): the caller raises.
    """
    n_channels, n = accel_g.shape
    with_noise = noise.shape[0] > 0
    for i in range(n_channels):
        gain = gain_code[i]
        bias = bias_code[i]
        scale = noise_code[i]
        for k in range(n):
            code = accel_g[i, k] * gain
            code = code + bias
            if with_noise:
                code = code + noise[k, i] * scale
            if code != code:
                return True
            code = np.rint(code)
            if code < code_min:
                code = code_min
            if code > code_max:
                code = code_max
            out[i, k] = code * lsb_v
    return False


@compiled
def rig_daq_tick(n, dt, v, prm, rows, g_mps2, codes, noise, lsb_v, code_min, code_max, out):
    """``n`` substeps of :func:`integrate_rig` (``each`` true) and the DAQ's readings of the
    accelerations after each, into ``out`` (volts): bit for bit what
    ``daq_volts(integrate_rig's accel[rows] / g_mps2, ...)`` gives (the same division, then the
    same per-sample arithmetic), without the arrays between the two calls.

    Parameters
    ----------
    n, dt, v, prm
        As :func:`integrate_rig` (``n`` substeps of ``dt`` s; the plant vector, in place; the
        constants).
    rows : numpy.ndarray
        int64 row of the plant's accelerations (0 body, 1 wheel, 2 road) each DAQ channel
        samples, in channel order.
    g_mps2 : float
        Standard gravity the accelerations (m/s^2) are divided by to give g.
    codes : numpy.ndarray
        Shape (3, n_channels): rows ``gain_code``, ``bias_code`` and ``noise_code`` of
        :func:`daq_volts` (one array: fewer arguments for the call to check).
    noise, lsb_v, code_min, code_max, out
        As :func:`daq_volts`; ``out`` of shape (len(rows), n).

    Returns
    -------
    bool
        True if a code was NaN (``out`` is then incomplete; the plant has advanced): the caller
        raises.
    """
    accel = np.empty((3, n))
    integrate_rig(n, dt, True, v, prm, accel)
    n_channels = rows.shape[0]
    accel_g = np.empty((n_channels, n))
    for i in range(n_channels):
        r = rows[i]
        for k in range(n):
            accel_g[i, k] = accel[r, k] / g_mps2
    return daq_volts(accel_g, codes[0], codes[1], noise, codes[2], lsb_v, code_min, code_max, out)
