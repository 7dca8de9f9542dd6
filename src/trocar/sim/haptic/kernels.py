"""The numba kernels of the haptic benches, in one file: numba's on-disk cache is keyed on each kernel's own
source file and compiles the kernels it calls into it, so kernels that call each other share a file (a kernel
cached in one file would keep another file's old kernel after an edit; ``tests/test_numba_cache.py``).

- The joint drives both benches share: :func:`backlash_cable_torque` (the cable transmission with its gap) and
  :func:`_encoder` (the quantised motor angles).
- The offset-circle tracking test (Sec. 2.4): the single-loop reference :func:`_simulate` and the two halves the
  block diagram calls once per control period, the PIDs (:func:`_pid_update`) and the plant
  (:func:`_plant_period`). The plant is the two-mass joint of :mod:`trocar.sim.haptic.tracking` (backlash,
  friction, the payload's gravity ``Q_g = m g dz_p/dq``) integrated by semi-implicit Euler.
- The 1 kHz virtual wall: the single-loop reference :func:`_simulate_wall` and the pieces the block diagram calls
  once per rendering period, the renderer (:func:`_render`) and the joints with the hand on the tip
  (:func:`_hand_plant_period`), plus the true penetration of the logged link-side rows
  (:func:`_true_penetration`).

The pieces repeat their reference's arithmetic in the same order, so the diagrams' series equal the references'
bitwise.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True)
def backlash_cable_torque(dx, dv, half_gap, k, d):
    """Torque of a cable transmission with a backlash gap ``2 half_gap`` (rad), stiffness ``k``
    (N*m/rad) and damping ``d`` (N*m*s/rad); ``dx``, ``dv`` = motor minus link angle and rate.
    Zero inside the gap; outside, spring-damper that can only pull (never pushes back through
    the gap)."""
    if dx > half_gap:
        t = k * (dx - half_gap) + d * dv
        return t if t > 0.0 else 0.0
    if dx < -half_gap:
        t = k * (dx + half_gap) + d * dv
        return t if t < 0.0 else 0.0
    return 0.0


@numba.njit(cache=True)
def _encoder_into(xm, zero_off, counts, out):
    """Encoder readings of the motor angles, ``floor((x_m + offset) / q) q`` with ``q = 2 pi / counts``, into
    ``out``."""
    for j in range(3):
        qz = 2.0 * np.pi / counts[j]
        out[j] = np.floor((xm[j] + zero_off[j]) / qz) * qz


@numba.njit(cache=True)
def _encoder(xm, zero_off, counts):
    """Encoder readings of the motor angles (:func:`_encoder_into`) as a new array."""
    out = np.empty(3)
    _encoder_into(xm, zero_off, counts, out)
    return out


@numba.njit(cache=True)
def _drive_state_into(xm, xl, zero_off, counts, xm_out, xl_out, enc_out):
    """The drives' state after a period, for a block's output record: copies of the motor and link angles and the
    encoder readings, each into a fresh array of the caller's (the record keeps them without copying)."""
    for j in range(3):
        xm_out[j] = xm[j]
        xl_out[j] = xl[j]
    _encoder_into(xm, zero_off, counts, enc_out)


# ---------------------------------------------------------------- offset-circle tracking


@numba.njit(cache=True)
def _u_and_dz(q1, q2):
    """Tool axis z-component and its derivatives d u_z / d q1, d u_z / d q2 (u from eq. (4))."""
    c1, s1, c2, s2 = np.cos(q1), np.sin(q1), np.cos(q2), np.sin(q2)
    e = c1 * c1 * s2 * s2 + c2 * c2
    rs = np.sqrt(e)
    nz = c1 * c2
    de1 = -2.0 * c1 * s1 * s2 * s2
    de2 = -2.0 * s1 * s1 * s2 * c2
    uz = nz / rs
    duz1 = -s1 * c2 / rs - nz * de1 / (2.0 * e * rs)
    duz2 = -c1 * s2 / rs - nz * de2 / (2.0 * e * rs)
    return uz, duz1, duz2


@numba.njit(cache=True)
def _simulate(q_des, x0, P, r, m_payload, dt_ctrl, substeps, counts, zero_off, tau_lim, gains, deriv_cut):
    """Integrate the three joints (pitch, yaw, insertion pinion) under PID control.

    P: (3, 10) rows of [J_m, J_l, k, d, delta, Fm, Fl, bm, bl, unused].
    Returns encoder readings, link positions, motor positions and commands at the control rate.
    """
    n = q_des.shape[0]
    xm = x0.copy()
    xl = x0.copy()
    vm = np.zeros(3)
    vl = np.zeros(3)
    integ = np.zeros(3)
    dfilt = np.zeros(3)
    prev_meas = np.zeros(3)
    enc = np.empty((n, 3))
    link = np.empty((n, 3))
    mot = np.empty((n, 3))
    u_log = np.empty((n, 3))
    h = dt_ctrl / substeps
    veps = 1e-3
    tau = np.zeros(3)
    for j in range(3):
        q = 2.0 * np.pi / counts[j]
        prev_meas[j] = np.floor((xm[j] + zero_off[j]) / q) * q
    for k in range(n):
        # --- sensor and controller (1 kHz)
        for j in range(3):
            qz = 2.0 * np.pi / counts[j]
            meas = np.floor((xm[j] + zero_off[j]) / qz) * qz
            enc[k, j] = meas
            e = q_des[k, j] - meas
            raw_d = -(meas - prev_meas[j]) / dt_ctrl  # derivative on measurement
            alpha_d = deriv_cut[j] * dt_ctrl / (1.0 + deriv_cut[j] * dt_ctrl)
            dfilt[j] = dfilt[j] + alpha_d * (raw_d - dfilt[j])
            prev_meas[j] = meas
            kp, ki, kd = gains[j, 0], gains[j, 1], gains[j, 2]
            u = kp * e + ki * integ[j] + kd * dfilt[j]
            if u > tau_lim[j]:
                u = tau_lim[j]
            elif u < -tau_lim[j]:
                u = -tau_lim[j]
            else:
                integ[j] += e * dt_ctrl  # conditional integration (anti-windup)
            tau[j] = u
            u_log[k, j] = u
            link[k, j] = xl[j]
            mot[k, j] = xm[j]
        # --- plant (substeps)
        for _ in range(substeps):
            l = r * xl[2]
            uz, duz1, duz2 = _u_and_dz(xl[0], xl[1])
            Qg0 = m_payload * 9.81 * l * duz1
            Qg1 = m_payload * 9.81 * l * duz2
            Qg2 = m_payload * 9.81 * r * uz
            Jpay0 = m_payload * l * l
            for j in range(3):
                Jm, Jl, kk, dd, delta = P[j, 0], P[j, 1], P[j, 2], P[j, 3], P[j, 4]
                Fm, Fl, bm, bl = P[j, 5], P[j, 6], P[j, 7], P[j, 8]
                if j == 0:
                    Qg = Qg0
                    Jl = Jl + Jpay0
                elif j == 1:
                    Qg = Qg1
                    Jl = Jl + Jpay0
                else:
                    Qg = Qg2
                    Jl = Jl + m_payload * r * r
                tt = backlash_cable_torque(xm[j] - xl[j], vm[j] - vl[j], 0.5 * delta, kk, dd)
                am = (tau[j] - tt - bm * vm[j] - Fm * np.tanh(vm[j] / veps)) / Jm
                al = (tt + Qg - bl * vl[j] - Fl * np.tanh(vl[j] / veps)) / Jl
                vm[j] += h * am
                vl[j] += h * al
                xm[j] += h * vm[j]
                xl[j] += h * vl[j]
    return enc, link, mot, u_log


@numba.njit(cache=True)
def _pid_update(q_des, meas, integ, dfilt, prev_meas, gains, tau_lim, deriv_cut, dt_ctrl, tau):
    """One period of the three independent-joint PIDs (the controller half of :func:`_simulate`):
    derivative on the measurement through a first-order filter, torque saturation, conditional
    integration (anti-windup). Updates ``integ``, ``dfilt``, ``prev_meas`` in place and writes the
    torques into ``tau``; if any setpoint or measurement is not finite, writes zero torques and changes
    nothing else."""
    for j in range(3):
        tau[j] = 0.0
    for j in range(3):
        if not (np.isfinite(q_des[j]) and np.isfinite(meas[j])):
            return
    for j in range(3):
        e = q_des[j] - meas[j]
        raw_d = -(meas[j] - prev_meas[j]) / dt_ctrl
        alpha_d = deriv_cut[j] * dt_ctrl / (1.0 + deriv_cut[j] * dt_ctrl)
        dfilt[j] = dfilt[j] + alpha_d * (raw_d - dfilt[j])
        prev_meas[j] = meas[j]
        kp, ki, kd = gains[j, 0], gains[j, 1], gains[j, 2]
        u = kp * e + ki * integ[j] + kd * dfilt[j]
        if u > tau_lim[j]:
            u = tau_lim[j]
        elif u < -tau_lim[j]:
            u = -tau_lim[j]
        else:
            integ[j] += e * dt_ctrl
        tau[j] = u


@numba.njit(cache=True)
def _plant_step(xm, xl, vm, vl, tau, P, r, m_payload, h, substeps, zero_off, counts, xm_out, xl_out, enc_out):
    """The plant block's whole step in one call: :func:`_plant_period`, then :func:`_drive_state_into`."""
    _plant_period(xm, xl, vm, vl, tau, P, r, m_payload, h, substeps)
    _drive_state_into(xm, xl, zero_off, counts, xm_out, xl_out, enc_out)


@numba.njit(cache=True)
def _plant_period(xm, xl, vm, vl, tau, P, r, m_payload, h, substeps):
    """One control period of the two-mass joints under the held torques ``tau`` (the plant half of
    :func:`_simulate`, semi-implicit Euler at ``h``): updates the state arrays in place."""
    veps = 1e-3
    for _ in range(substeps):
        l = r * xl[2]
        uz, duz1, duz2 = _u_and_dz(xl[0], xl[1])
        Qg0 = m_payload * 9.81 * l * duz1
        Qg1 = m_payload * 9.81 * l * duz2
        Qg2 = m_payload * 9.81 * r * uz
        Jpay0 = m_payload * l * l
        for j in range(3):
            Jm, Jl, kk, dd, delta = P[j, 0], P[j, 1], P[j, 2], P[j, 3], P[j, 4]
            Fm, Fl, bm, bl = P[j, 5], P[j, 6], P[j, 7], P[j, 8]
            if j == 0:
                Qg = Qg0
                Jl = Jl + Jpay0
            elif j == 1:
                Qg = Qg1
                Jl = Jl + Jpay0
            else:
                Qg = Qg2
                Jl = Jl + m_payload * r * r
            tt = backlash_cable_torque(xm[j] - xl[j], vm[j] - vl[j], 0.5 * delta, kk, dd)
            am = (tau[j] - tt - bm * vm[j] - Fm * np.tanh(vm[j] / veps)) / Jm
            al = (tt + Qg - bl * vl[j] - Fl * np.tanh(vl[j] / veps)) / Jl
            vm[j] += h * am
            vl[j] += h * al
            xm[j] += h * vm[j]
            xl[j] += h * vl[j]


# ---------------------------------------------------------------- virtual wall


@numba.njit(cache=True)
def _tip_and_jac(q1, q2, l, r):
    """The tip ``l u`` (u the tool axis of eq. (8), as corrected in ``docs/haptic.md``) and its position
    Jacobian, columns q1, q2 and the insertion pinion angle q4 (``l = r q4``)."""
    c1, s1, c2, s2 = np.cos(q1), np.sin(q1), np.cos(q2), np.sin(q2)
    e = c1 * c1 * s2 * s2 + c2 * c2
    rs = np.sqrt(e)
    n0, n1, n2 = c1 * s2, -s1 * c2, c1 * c2
    de1 = -2.0 * c1 * s1 * s2 * s2
    de2 = -2.0 * s1 * s1 * s2 * c2
    p = np.empty(3)
    Jp = np.empty((3, 3))  # columns: q1, q2, q4 (pinion angle)
    u = np.array([n0 / rs, n1 / rs, n2 / rs])
    d1 = np.array([-s1 * s2, -c1 * c2, -s1 * c2])
    d2 = np.array([c1 * c2, s1 * s2, -c1 * s2])
    nn = np.array([n0, n1, n2])
    for i in range(3):
        p[i] = l * u[i]
        Jp[i, 0] = l * (d1[i] / rs - nn[i] * de1 / (2.0 * e * rs))
        Jp[i, 1] = l * (d2[i] / rs - nn[i] * de2 / (2.0 * e * rs))
        Jp[i, 2] = r * u[i]
    return p, Jp


@numba.njit(cache=True)
def _simulate_wall(x0, P, r, K, nrm, dwall, ref, hand, dt, substeps, counts, tau_lim):
    n = ref.shape[0]
    xm = x0.copy()
    xl = x0.copy()
    vm = np.zeros(3)
    vl = np.zeros(3)
    tau = np.zeros(3)
    pen_log = np.empty(n)
    f_log = np.empty(n)
    w_log = np.empty(n)
    sat_log = np.zeros(n, dtype=np.bool_)
    eout_log = np.empty(n)
    work = 0.0
    eout = 0.0
    h = dt / substeps
    veps = 1e-3
    mh, kh, bh = hand[0], hand[1], hand[2]
    for k in range(n):
        # --- encoder, FK, wall force, J^T, saturation (1 kHz)
        qm = np.empty(3)
        for j in range(3):
            qz = 2.0 * np.pi / counts[j]
            qm[j] = np.floor(xm[j] / qz) * qz
        p, Jp = _tip_and_jac(qm[0], qm[1], r * qm[2], r)
        pen = dwall - (nrm[0] * p[0] + nrm[1] * p[1] + nrm[2] * p[2])
        fmag = K * pen if pen > 0.0 else 0.0
        worst = 1.0
        for j in range(3):
            tj = (Jp[0, j] * nrm[0] + Jp[1, j] * nrm[1] + Jp[2, j] * nrm[2]) * fmag
            tau[j] = tj
            ratio = abs(tj) / tau_lim[j]
            if ratio > worst:
                worst = ratio
        if worst > 1.0:
            sat_log[k] = True
            for j in range(3):
                tau[j] = tau[j] / worst
        # true penetration for the log
        pt, _ = _tip_and_jac(xl[0], xl[1], r * xl[2], r)
        pen_log[k] = dwall - (nrm[0] * pt[0] + nrm[1] * pt[1] + nrm[2] * pt[2])
        f_log[k] = fmag / worst
        # --- plant
        for _ in range(substeps):
            pt, Jt = _tip_and_jac(xl[0], xl[1], r * xl[2], r)
            vt = np.zeros(3)
            for i in range(3):
                for j in range(3):
                    vt[i] += Jt[i, j] * vl[j]
            Fh = np.empty(3)
            for i in range(3):
                Fh[i] = kh * (ref[k, i] - pt[i]) - bh * vt[i]
            work += h * (Fh[0] * vt[0] + Fh[1] * vt[1] + Fh[2] * vt[2])
            l = r * xl[2]
            for j in range(3):
                Jm, Jl, kk, dd, delta = P[j, 0], P[j, 1], P[j, 2], P[j, 3], P[j, 4]
                Fm, Fl, bm, bl = P[j, 5], P[j, 6], P[j, 7], P[j, 8]
                Qh = Jt[0, j] * Fh[0] + Jt[1, j] * Fh[1] + Jt[2, j] * Fh[2]
                Jl = Jl + mh * (l * l if j < 2 else r * r)
                tt = backlash_cable_torque(xm[j] - xl[j], vm[j] - vl[j], 0.5 * delta, kk, dd)
                am = (tau[j] - tt - bm * vm[j] - Fm * np.tanh(vm[j] / veps)) / Jm
                al = (tt + Qh - bl * vl[j] - Fl * np.tanh(vl[j] / veps)) / Jl
                vm[j] += h * am
                vl[j] += h * al
                eout += h * tau[j] * vm[j]
                xm[j] += h * vm[j]
                xl[j] += h * vl[j]
        w_log[k] = work
        eout_log[k] = eout
    return pen_log, f_log, w_log, sat_log, eout_log


@numba.njit(cache=True)
def _true_penetration(xl_rows, r, nrm, dwall):
    """True penetration ``d - n . p(x_l)`` of each link-side joint row (the log of :func:`_simulate_wall`)."""
    n = xl_rows.shape[0]
    out = np.empty(n)
    for k in range(n):
        pt, _ = _tip_and_jac(xl_rows[k, 0], xl_rows[k, 1], r * xl_rows[k, 2], r)
        out[k] = dwall - (nrm[0] * pt[0] + nrm[1] * pt[1] + nrm[2] * pt[2])
    return out


@numba.njit(cache=True)
def _render(qm, r, K, nrm, dwall, tau_lim, tau):
    """The wall at the encoder pose (the renderer half of :func:`_simulate_wall`): forward kinematics,
    penetration, ``F = K pen n``, ``tau = J^T F``, scaled as a whole to the torque limits. Writes the
    torques into ``tau`` and returns (commanded force magnitude, saturated); a non-finite reading gives
    zero torque."""
    for j in range(3):
        tau[j] = 0.0
    for j in range(3):
        if not np.isfinite(qm[j]):
            return 0.0, False
    p, Jp = _tip_and_jac(qm[0], qm[1], r * qm[2], r)
    pen = dwall - (nrm[0] * p[0] + nrm[1] * p[1] + nrm[2] * p[2])
    fmag = K * pen if pen > 0.0 else 0.0
    worst = 1.0
    for j in range(3):
        tj = (Jp[0, j] * nrm[0] + Jp[1, j] * nrm[1] + Jp[2, j] * nrm[2]) * fmag
        tau[j] = tj
        ratio = abs(tj) / tau_lim[j]
        if ratio > worst:
            worst = ratio
    sat = False
    if worst > 1.0:
        sat = True
        for j in range(3):
            tau[j] = tau[j] / worst
    return fmag / worst, sat


@numba.njit(cache=True)
def _hand_plant_step(xm, xl, vm, vl, tau, ref, P, r, hand, h, substeps, acc, zero_off, counts, xm_out, xl_out, enc_out):
    """The hand plant block's whole step in one call: :func:`_hand_plant_period`, then :func:`_drive_state_into`."""
    _hand_plant_period(xm, xl, vm, vl, tau, ref, P, r, hand, h, substeps, acc)
    _drive_state_into(xm, xl, zero_off, counts, xm_out, xl_out, enc_out)


@numba.njit(cache=True)
def _hand_plant_period(xm, xl, vm, vl, tau, ref, P, r, hand, h, substeps, acc):
    """One rendering period of the joints with the hand on the tip (the plant half of
    :func:`_simulate_wall`); updates the state and ``acc = [hand work, wall energy out]`` in place."""
    veps = 1e-3
    mh, kh, bh = hand[0], hand[1], hand[2]
    for _ in range(substeps):
        pt, Jt = _tip_and_jac(xl[0], xl[1], r * xl[2], r)
        vt = np.zeros(3)
        for i in range(3):
            for j in range(3):
                vt[i] += Jt[i, j] * vl[j]
        Fh = np.empty(3)
        for i in range(3):
            Fh[i] = kh * (ref[i] - pt[i]) - bh * vt[i]
        acc[0] += h * (Fh[0] * vt[0] + Fh[1] * vt[1] + Fh[2] * vt[2])
        l = r * xl[2]
        for j in range(3):
            Jm, Jl, kk, dd, delta = P[j, 0], P[j, 1], P[j, 2], P[j, 3], P[j, 4]
            Fm, Fl, bm, bl = P[j, 5], P[j, 6], P[j, 7], P[j, 8]
            Qh = Jt[0, j] * Fh[0] + Jt[1, j] * Fh[1] + Jt[2, j] * Fh[2]
            Jl = Jl + mh * (l * l if j < 2 else r * r)
            tt = backlash_cable_torque(xm[j] - xl[j], vm[j] - vl[j], 0.5 * delta, kk, dd)
            am = (tau[j] - tt - bm * vm[j] - Fm * np.tanh(vm[j] / veps)) / Jm
            al = (tt + Qh - bl * vl[j] - Fl * np.tanh(vl[j] / veps)) / Jl
            vm[j] += h * am
            vl[j] += h * al
            acc[1] += h * tau[j] * vm[j]
            xm[j] += h * vm[j]
            xl[j] += h * vl[j]
