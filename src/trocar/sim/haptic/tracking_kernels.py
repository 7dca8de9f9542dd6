"""The numba kernels of the offset-circle tracking test (Sec. 2.4): the single-loop reference
:func:`_simulate` and the two halves the block diagram calls once per control period, the PIDs
(:func:`_pid_update`) and the plant (:func:`_plant_period`).

The plant is the two-mass joint of :mod:`trocar.sim.haptic.tracking` (backlash, friction, the payload's
gravity ``Q_g = m g dz_p/dq``) integrated by semi-implicit Euler; the halves repeat the reference's
arithmetic in the same order, so the diagram's rows equal the reference's bitwise.
"""

from __future__ import annotations

import numba
import numpy as np

from trocar.sim.haptic.drives import backlash_cable_torque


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
def _pid_update(q_des, meas, integ, dfilt, prev_meas, gains, tau_lim, deriv_cut, dt_ctrl):
    """One period of the three independent-joint PIDs (the controller half of :func:`_simulate`):
    derivative on the measurement through a first-order filter, torque saturation, conditional
    integration (anti-windup). Updates ``integ``, ``dfilt``, ``prev_meas`` in place and returns the
    torques; if any setpoint or measurement is not finite, returns zero torques and changes nothing."""
    tau = np.zeros(3)
    for j in range(3):
        if not (np.isfinite(q_des[j]) and np.isfinite(meas[j])):
            return tau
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
    return tau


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
