"""The numba kernels of the flexed-shaft model (Beasley & Howe II-C to II-E), on scalars, no Python objects.

:class:`~trocar.instruments._flexible.FlexibleShaft` checks its arguments and calls :func:`fit_kernel` and
:func:`jacobian_kernel` once per servo tick (``cache=True``: compiled once per machine). The fit is the
measurements and their bending plane (:func:`_measured_plane`), the port distance and force in one of three
cases (straight and ``p_tip`` in the kernel, the ``p_port`` Newton iteration in :func:`_solve_p_port`), and
the state written into one float64 vector (the layout below, read by ``FlexState``). Two helpers, not more:
each ``njit`` function is compiled on its own before LLVM inlines it, and a split into seven helpers cost
about a third more compile time on a cold cache (the stall ``trocar live`` sees on a fresh machine); these
two cost no more than the noise of the measurement. Checked against the kernel in one piece: the same bits in
every fit, Jacobian and forward map of 396 cases (three corrections, both modes, the error paths).

Mode 2 (``p_tip`` with the known port as a prior, :func:`_port_prior_fit`) is the MAP estimate of ``a`` and
the bending vector that stays defined as the flexion vanishes (docs/flexion-model.md, "Port prior").

Error codes (``status``, turned into messages by ``FlexibleShaft._raise``): 11-14 a non-finite input
(15 the prior's port), 22-23 a non-unit direction, 3 the reference point at the wrist, 7-8 a tangent pointing
away from it, 9 tangents that do not turn toward each other, 4 a port distance outside ``(0, L)``
(10 the prior's port farther than ``L`` from the wrist), 5 a load beyond the eq. (15) table, 6 no
convergence of the ``p_port`` Newton iteration.
"""

from __future__ import annotations

import math

import numba
import numpy as np

# Layout of the kernel output vector ``FlexState._raw``.
_TIP, _PORT, _R = 0, 3, 6
_A, _F, _C, _X, _Y, _TH0, _THL, _BETA, _STRAIGHT, _OBS, _DELTA, _PW = 15, 16, 17, 18, 19, 20, 21, 22, 23, 24, 25, 26
_WPRIOR = 29  # share of the information on ``a`` that came from the known port (1 p_port, 0 eq. (9), MAP between)
_RAW_SIZE = 30
_PRIOR_GRID = 32  # grid cells of the MAP search over s = a / L before the safeguarded Newton refinement


@numba.njit(cache=True, fastmath=False)
def _rho(alpha, rho, drho, h):
    """Cubic Hermite lookup of the cantilever reach ratio and its derivative (see _cantilever.py)."""
    u = alpha / h
    i = int(u)
    if i > rho.size - 2:
        i = rho.size - 2
    s = u - i
    s2 = s * s
    s3 = s2 * s
    r = (
        (2 * s3 - 3 * s2 + 1) * rho[i]
        + (s3 - 2 * s2 + s) * h * drho[i]
        + (-2 * s3 + 3 * s2) * rho[i + 1]
        + (s3 - s2) * h * drho[i + 1]
    )
    dr = (
        (6 * s2 - 6 * s) * rho[i]
        + (3 * s2 - 4 * s + 1) * h * drho[i]
        + (-6 * s2 + 6 * s) * rho[i + 1]
        + (3 * s2 - 2 * s) * h * drho[i + 1]
    ) / h
    return r, dr


@numba.njit(cache=True)
def _shape_at_turning(a, delta, L, corr, rho, drho, h, amax):
    """Port position (X, Y), chord c and dX/da, dY/da at fixed turning angle ``delta = theta0 - thetaL``.

    Returns (X, Xa, Y, Ya, c, ok). Used by the fit (the measured tangents fix ``delta``).
    ``Y = y_m(a) = 2 delta a b / (3 L)`` is eq. (25) with ``F_p = 2 EI delta / (a b)`` (eq. (8)).
    """
    b = L - a
    Y = 2.0 * delta * a * b / (3.0 * L)
    Ya = 2.0 * delta * (L - 2.0 * a) / (3.0 * L)
    if corr == 0:
        # second-order arclength: x(a) = a - 1/2 int_0^a y'^2, chord = L - 1/2 int_0^L y'^2 (closed form of eq. (6))
        Qw = 4.0 * L * L - 8.0 * L * a + 4.8 * a * a
        Qt = 4.0 * L * L - 8.0 * L * b + 4.8 * b * b
        k = delta * delta / (18.0 * L * L)
        X = a - k * a * Qw
        Xa = 1.0 - k * (Qw + a * (-8.0 * L + 9.6 * a))
        c = L - k * (a * Qw + b * Qt)
        return X, Xa, Y, Ya, c, True
    if corr == 1:
        aw = delta * a / L
        at = delta * b / L
        if aw < 0.0 or at < 0.0 or aw > amax or at > amax:
            return 0.0, 0.0, 0.0, 0.0, 0.0, False
        rw, drw = _rho(aw, rho, drho, h)
        rt, _ = _rho(at, rho, drho, h)
        X = a * rw
        return X, rw + a * drw * delta / L, Y, Ya, X + b * rt, True
    return a, 1.0, Y, Ya, L, True


@numba.njit(cache=True)
def _shape_at_force(a, F, L, EI, corr, rho, drho, h, amax):
    """Port position (X, Y), chord c and their a-derivatives at fixed port force ``F`` (eq. (25)).

    Returns (X, Xa, Y, Ya, c, ca, ok). Used by the Jacobian and the forward map (``F_p`` held fixed).
    """
    b = L - a
    Y = F * a * a * b * b / (3.0 * EI * L)
    Ya = 2.0 * F * a * b * (b - a) / (3.0 * EI * L)
    if corr == 0:
        K = F * F / (72.0 * EI * EI * L * L)
        Qw = 4.0 * L * L - 8.0 * L * a + 4.8 * a * a
        Qt = 4.0 * L * L - 8.0 * L * b + 4.8 * b * b
        Pw = a**3 * b * b * Qw
        Pt = a * a * b**3 * Qt
        dPw = 3.0 * a * a * b * b * Qw - 2.0 * a**3 * b * Qw + a**3 * b * b * (-8.0 * L + 9.6 * a)
        dPt = 2.0 * a * b**3 * Qt - 3.0 * a * a * b * b * Qt + a * a * b**3 * (8.0 * L - 9.6 * b)
        return a - K * Pw, 1.0 - K * dPw, Y, Ya, L - K * (Pw + Pt), -K * (dPw + dPt), True
    if corr == 1:
        Fa = abs(F)
        aw = Fa * a * a * b / (2.0 * EI * L)
        at = Fa * a * b * b / (2.0 * EI * L)
        if aw > amax or at > amax:
            return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False
        rw, drw = _rho(aw, rho, drho, h)
        rt, drt = _rho(at, rho, drho, h)
        Xa = rw + a * drw * Fa * (2.0 * a * b - a * a) / (2.0 * EI * L)
        ca = Xa - rt + b * drt * Fa * (b * b - 2.0 * a * b) / (2.0 * EI * L)
        return a * rw, Xa, Y, Ya, a * rw + b * rt, ca, True
    return a, 1.0, Y, Ya, L, 0.0, True


@numba.njit(cache=True)
def _perp(vx, vy, vz):
    """A unit vector perpendicular to the unit vector (vx, vy, vz), deterministic."""
    ax, ay, az = abs(vx), abs(vy), abs(vz)
    if ax <= ay and ax <= az:
        ex, ey, ez = 1.0, 0.0, 0.0
    elif ay <= az:
        ex, ey, ez = 0.0, 1.0, 0.0
    else:
        ex, ey, ez = 0.0, 0.0, 1.0
    d = ex * vx + ey * vy + ez * vz
    px, py, pz = ex - d * vx, ey - d * vy, ez - d * vz
    n = math.sqrt(px * px + py * py + pz * pz)
    return px / n, py / n, pz / n


@numba.njit(cache=True)
def _measured_plane(pw, tw, tt, pr, L, out):
    """The measurements checked, the reference direction ``u`` (the chord in ``p_tip`` mode, the wrist-to-port
    line in ``p_port`` mode) and its length ``D``, the bending direction ``w`` (unit, perpendicular to ``u``)
    and the tangent angles ``T0``, ``TL`` from ``u`` in the plane ``(u, w)``.

    Returns (status, D, ux, uy, uz, wx, wy, wz, T0, TL); status 11-14 (a non-finite input), 22-23 (a non-unit
    direction), 3 (reference at the wrist) or 7-8 (a tangent pointing away from it), the value in ``out[0]``.
    """
    for i in range(3):
        if not math.isfinite(pw[i]):
            return 11, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        if not math.isfinite(tw[i]):
            return 12, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        if not math.isfinite(tt[i]):
            return 13, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        if not math.isfinite(pr[i]):
            return 14, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    nw = math.sqrt(tw[0] * tw[0] + tw[1] * tw[1] + tw[2] * tw[2])
    nt = math.sqrt(tt[0] * tt[0] + tt[1] * tt[1] + tt[2] * tt[2])
    if abs(nw - 1.0) > 1e-6:
        out[0] = nw
        return 22, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    if abs(nt - 1.0) > 1e-6:
        out[0] = nt
        return 23, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    twx, twy, twz = tw[0] / nw, tw[1] / nw, tw[2] / nw
    ttx, tty, ttz = tt[0] / nt, tt[1] / nt, tt[2] / nt
    dx, dy, dz = pr[0] - pw[0], pr[1] - pw[1], pr[2] - pw[2]
    D = math.sqrt(dx * dx + dy * dy + dz * dz)
    if D < 1e-9 * L:
        out[0] = D
        return 3, D, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    ux, uy, uz = dx / D, dy / D, dz / D
    cw = twx * ux + twy * uy + twz * uz
    ct = ttx * ux + tty * uy + ttz * uz
    if cw <= 0.0:
        out[0] = cw
        return 7, D, ux, uy, uz, 0.0, 0.0, 0.0, 0.0, 0.0
    if ct <= 0.0:
        out[0] = ct
        return 8, D, ux, uy, uz, 0.0, 0.0, 0.0, 0.0, 0.0
    # bending direction: the in-plane components of the two tangents, perpendicular to u, differenced
    qx = (twx - cw * ux) - (ttx - ct * ux)
    qy = (twy - cw * uy) - (tty - ct * uy)
    qz = (twz - cw * uz) - (ttz - ct * uz)
    qu = qx * ux + qy * uy + qz * uz  # re-orthogonalise: q is a small difference, its rounding leaks along u
    qx, qy, qz = qx - qu * ux, qy - qu * uy, qz - qu * uz
    nq = math.sqrt(qx * qx + qy * qy + qz * qz)
    if nq > 1e-300:
        wx, wy, wz = qx / nq, qy / nq, qz / nq
    else:
        wx, wy, wz = _perp(ux, uy, uz)
    T0 = math.atan2(twx * wx + twy * wy + twz * wz, cw)  # tangent angles from u, in the plane (u, w)
    TL = math.atan2(ttx * wx + tty * wy + ttz * wz, ct)
    return 0, D, ux, uy, uz, wx, wy, wz, T0, TL


@numba.njit(cache=True)
def _solve_p_port(D, T0, delta, L, EI, corr, rho, drho, h, amax, out):
    """``p_port`` mode, bent: Newton on ``|(x_p(a), y_m(a))| = D`` at the measured turning angle (eq. (8),
    (24)-(25)), from ``a = D``; then eq. (9) with the turning angle gives the slopes from the chord,
    ``theta0 = delta (2 - a/L) / 3``, ``thetaL = -delta (1 + a/L) / 3``, and the chord direction (``beta``,
    the angle of the wrist-to-port line from the chord).

    Returns (status, a, F, c, X, Y, th0, thL, beta); status 4 (``a`` outside ``(0, L)``), 5 (beyond the
    eq. (15) table) or 6 (no convergence in 40 steps).
    """
    a = D
    if not (0.0 < a < L):
        out[_A] = a
        return 4, a, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    converged = False
    for _ in range(40):
        X, Xa, Y, Ya, c, ok = _shape_at_turning(a, delta, L, corr, rho, drho, h, amax)
        if not ok:
            out[_A] = a
            out[_DELTA] = delta
            return 5, a, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        Dm = math.sqrt(X * X + Y * Y)
        step = (Dm - D) * Dm / (X * Xa + Y * Ya)
        a_new = a - step
        if not (0.0 < a_new < L):
            out[_A] = a_new
            return 4, a_new, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        a = a_new
        if abs(step) <= 1e-14 * L:
            converged = True
            break
    if not converged:
        out[_A] = a
        return 6, a, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    X, _, Y, _, c, ok = _shape_at_turning(a, delta, L, corr, rho, drho, h, amax)
    if not ok:
        out[_A] = a
        out[_DELTA] = delta
        return 5, a, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    th0 = delta * (2.0 - a / L) / 3.0
    thL = th0 - delta
    beta = th0 - T0  # angle of the wrist-to-port line u from the chord
    F = 2.0 * EI * delta / (a * (L - a))
    return 0, a, F, c, X, Y, th0, thL, beta


@numba.njit(cache=True)
def _prior_objective(s, S00, S01, S11, lam, sp):
    """MAP objective ``Phi(s) = -q(s) + lam (s - s_p)^2`` over ``s = a / L`` and its first two derivatives.

    ``q(s) = |e0 t0 + e1 tL|^2`` with ``e = (2 - s, -(1 + s)) / |.|`` the direction of the end slopes of a beam
    with its port at ``s`` (eq. (6)): the part of the measured slope vectors the model can explain at ``s``
    (``S = [[t0.t0, t0.tL], [t0.tL, tL.tL]]``). Rational in ``s``, no trigonometry.
    """
    u, v = 2.0 - s, 1.0 + s
    N = S00 * u * u - 2.0 * S01 * u * v + S11 * v * v
    N1 = -2.0 * S00 * u - 2.0 * S01 * (1.0 - 2.0 * s) + 2.0 * S11 * v
    N2 = 2.0 * S00 + 4.0 * S01 + 2.0 * S11
    Dn = u * u + v * v
    D1 = 4.0 * s - 2.0
    q = N / Dn
    q1 = (N1 * Dn - N * D1) / (Dn * Dn)
    q2 = (N2 * Dn - 4.0 * N) / (Dn * Dn) - 2.0 * D1 * q1 / Dn
    r = s - sp
    return -q + lam * r * r, -q1 + 2.0 * lam * r, -q2 + 2.0 * lam


@numba.njit(cache=True)
def _prior_minimum(S00, S01, S11, lam, sp):
    """Global minimum of :func:`_prior_objective` on ``(0, 1)``: the best of ``_PRIOR_GRID`` cell centres, then a
    safeguarded Newton iteration on ``Phi'`` inside the neighbouring cells (bisection when Newton leaves the
    bracket). Returns (s, Phi''(s))."""
    n = _PRIOR_GRID
    best, ib = math.inf, 0
    for i in range(n):
        f, _, _ = _prior_objective((i + 0.5) / n, S00, S01, S11, lam, sp)
        if f < best:
            best, ib = f, i
    lo = (ib - 0.5) / n if ib > 0 else 1e-9
    hi = (ib + 1.5) / n if ib < n - 1 else 1.0 - 1e-9
    s = (ib + 0.5) / n
    _, glo, _ = _prior_objective(lo, S00, S01, S11, lam, sp)
    _, ghi, _ = _prior_objective(hi, S00, S01, S11, lam, sp)
    if glo >= 0.0 or ghi <= 0.0:  # no sign change of Phi' in the bracket: the minimum is at one of its ends
        flo, _, _ = _prior_objective(lo, S00, S01, S11, lam, sp)
        fhi, _, _ = _prior_objective(hi, S00, S01, S11, lam, sp)
        if glo >= 0.0 and flo < best:
            s = lo
        elif ghi <= 0.0 and fhi < best:
            s = hi
        _, _, h = _prior_objective(s, S00, S01, S11, lam, sp)
        return s, h
    for _ in range(60):
        _, g, h = _prior_objective(s, S00, S01, S11, lam, sp)
        if g < 0.0:
            lo = s
        else:
            hi = s
        sn = s - g / h if h > 0.0 else 0.5 * (lo + hi)
        if not (lo < sn < hi):
            sn = 0.5 * (lo + hi)
        if abs(sn - s) <= 1e-15:
            s = sn
            break
        s = sn
    _, _, h = _prior_objective(s, S00, S01, S11, lam, sp)
    return s, h


@numba.njit(cache=True)
def _slope_vector(tx, ty, tz, c, ux, uy, uz, wx, wy, wz, zx, zy, zz):
    """A unit tangent as its rotation from the chord ``u``: the angle ``atan2(|t_perp|, t.u)`` along ``t_perp``,
    in the basis ``(w, z)`` of the plane perpendicular to ``u`` (the tangent-angle reading of the slopes)."""
    px, py, pz = tx - c * ux, ty - c * uy, tz - c * uz
    n = math.sqrt(px * px + py * py + pz * pz)
    if n == 0.0:
        return 0.0, 0.0
    k = math.atan2(n, c) / n
    return k * (px * wx + py * wy + pz * wz), k * (px * zx + py * zy + pz * zz)


@numba.njit(cache=True)
def _port_prior_fit(pw, tw, tt, pp, ux, uy, uz, wx, wy, wz, L, EI, lam, straight_tol, out):
    """Mode 2: ``a`` and the bending vector from the end slopes with the known port as a Gaussian prior.

    The slopes of eq. (6) as 2-vectors in the plane perpendicular to the chord ``u``: ``t0 = k0(a) f``,
    ``tL = -kL(a) f`` with ``f = F_p v_y`` (force times bending direction, defined through ``f = 0``),
    ``k0 = a b (L + b) / (6 EI L)``, ``kL = a b (L + a) / (6 EI L)``. With tangent noise ``sigma_t`` per
    component and the port's arclength ``a ~ N(|p_p - p_w|, sigma_a^2)``, the MAP estimate minimises
    ``|t0 - k0 f|^2 + |tL + kL f|^2 + lam (a / L - s_p)^2`` (``lam = (L sigma_t / sigma_a)^2``); ``f`` is linear
    least squares at each ``a`` and eliminated (:func:`_prior_objective`), ``a`` is a 1-D minimisation
    (:func:`_prior_minimum`). No flexion (``t0 = tL = 0``) gives ``a = |p_p - p_w|``, ``F_p = 0``: the rigid rod.

    Returns (status, a, F, vyx, vyy, vyz, th0, thL, delta, weight); status 15 (non-finite port) or 10 (the port
    not on the shaft); ``weight = 2 lam / Phi''`` in [0, 1] is the prior's share of the information on ``a``.
    """
    for i in range(3):
        if not math.isfinite(pp[i]):
            return 15, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    dx, dy, dz = pp[0] - pw[0], pp[1] - pw[1], pp[2] - pw[2]
    Dp = math.sqrt(dx * dx + dy * dy + dz * dz)
    if not (1e-9 * L < Dp < L):
        out[_A] = Dp
        return 10, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    zx, zy, zz = uy * wz - uz * wy, uz * wx - ux * wz, ux * wy - uy * wx
    cw = tw[0] * ux + tw[1] * uy + tw[2] * uz
    ct = tt[0] * ux + tt[1] * uy + tt[2] * uz
    t0w, t0z = _slope_vector(tw[0], tw[1], tw[2], cw, ux, uy, uz, wx, wy, wz, zx, zy, zz)
    tLw, tLz = _slope_vector(tt[0], tt[1], tt[2], ct, ux, uy, uz, wx, wy, wz, zx, zy, zz)
    delta = math.sqrt((t0w - tLw) ** 2 + (t0z - tLz) ** 2)  # measured turning angle
    if delta <= straight_tol:
        return 0, Dp, 0.0, wx, wy, wz, t0w, tLw, delta, 1.0
    s, h = _prior_minimum(t0w * t0w + t0z * t0z, t0w * tLw + t0z * tLz, tLw * tLw + tLz * tLz, lam, Dp / L)
    a = s * L
    b = L - a
    k0 = a * b * (L + b) / (6.0 * EI * L)
    kL = a * b * (L + a) / (6.0 * EI * L)
    kk = k0 * k0 + kL * kL
    fw, fz = (k0 * t0w - kL * tLw) / kk, (k0 * t0z - kL * tLz) / kk
    F = math.sqrt(fw * fw + fz * fz)
    weight = min(1.0, 2.0 * lam / h) if h > 0.0 else 1.0
    if F == 0.0:
        return 0, a, 0.0, wx, wy, wz, 0.0, 0.0, delta, weight
    vx, vy, vz = (fw * wx + fz * zx) / F, (fw * wy + fz * zy) / F, (fw * wz + fz * zz) / F
    return 0, a, F, vx, vy, vz, F * k0, -F * kL, delta, weight


@numba.njit(cache=True)
def _prior_state(pw, tw, tt, pp, ux, uy, uz, wx, wy, wz, L, EI, lam, corr, straight_tol, rho, drho, h, amax, out):
    """The mode-2 state: :func:`_port_prior_fit`, the shape at its turning angle, the model frame ``v_x = u``
    (the chord to the tracked tip, eq. (10)), ``v_y`` the fitted bending direction, written into ``out``."""
    status, a, F, vyx, vyy, vyz, th0, thL, delta, weight = _port_prior_fit(
        pw, tw, tt, pp, ux, uy, uz, wx, wy, wz, L, EI, lam, straight_tol, out
    )
    if status:
        return status, out
    straight = F == 0.0
    if straight:
        X, Y, c = a, 0.0, L
    else:
        dm = F * a * (L - a) / (2.0 * EI)  # the model's turning angle, eq. (8)
        X, _, Y, _, c, ok = _shape_at_turning(a, dm, L, corr, rho, drho, h, amax)
        if not ok:
            out[_A] = a
            out[_DELTA] = dm
            return 5, out
    vzx, vzy, vzz = uy * vyz - uz * vyy, uz * vyx - ux * vyz, ux * vyy - uy * vyx
    out[_TIP + 0], out[_TIP + 1], out[_TIP + 2] = pw[0] + c * ux, pw[1] + c * uy, pw[2] + c * uz
    out[_PORT + 0] = pw[0] + X * ux + Y * vyx
    out[_PORT + 1] = pw[1] + X * uy + Y * vyy
    out[_PORT + 2] = pw[2] + X * uz + Y * vyz
    out[_R + 0], out[_R + 1], out[_R + 2] = ux, vyx, vzx
    out[_R + 3], out[_R + 4], out[_R + 5] = uy, vyy, vzy
    out[_R + 6], out[_R + 7], out[_R + 8] = uz, vyz, vzz
    out[_A], out[_F], out[_C], out[_X], out[_Y] = a, F, c, X, Y
    out[_TH0], out[_THL], out[_BETA] = th0, thL, 0.0
    out[_STRAIGHT] = 1.0 if straight else 0.0
    out[_OBS] = 1.0
    out[_DELTA] = delta
    out[_PW + 0], out[_PW + 1], out[_PW + 2] = pw[0], pw[1], pw[2]
    out[_WPRIOR] = weight
    return 0, out


@numba.njit(cache=True)
def fit_kernel(mode, pw, tw, tt, pr, pp, lam, L, EI, corr, straight_tol, rho, drho, h, amax):
    """Fit the flexion model (mode 0 = ``p_tip``, 1 = ``p_port``, 2 = ``p_tip`` with the known port ``pp`` as a
    prior of weight ``lam``, see :func:`_port_prior_fit`; ``pp`` and ``lam`` are unused otherwise); returns
    (status, raw). status 0 = ok, else an error code (module docstring; only the values the message needs are
    set in ``raw``)."""
    out = np.empty(_RAW_SIZE)
    status, D, ux, uy, uz, wx, wy, wz, T0, TL = _measured_plane(pw, tw, tt, pr, L, out)
    if status:
        return status, out
    if mode == 2:
        return _prior_state(
            pw, tw, tt, pp, ux, uy, uz, wx, wy, wz, L, EI, lam, corr, straight_tol, rho, drho, h, amax, out
        )
    delta = T0 - TL
    if delta < -straight_tol:
        # only possible when the tangents have large components out of any common plane with u
        out[_DELTA] = delta
        return 9, out
    straight = delta <= straight_tol
    observable = True
    beta = 0.0
    if straight:
        F = 0.0
        c = L
        if mode == 0:
            a = math.nan
            X = math.nan
            Y = math.nan
            observable = False
        else:
            a = D
            X = D
            Y = 0.0
            if not (0.0 < a < L):
                out[_A] = a
                return 4, out
        th0 = T0
        thL = TL
    elif mode == 0:
        th0 = T0
        thL = TL
        a = -L * (th0 + 2.0 * thL) / delta  # eq. (9)
        if not (0.0 < a < L):
            out[_A] = a
            return 4, out
        X, _, Y, _, c, ok = _shape_at_turning(a, delta, L, corr, rho, drho, h, amax)
        if not ok:
            out[_A] = a
            out[_DELTA] = delta
            return 5, out
        F = 2.0 * EI * delta / (a * (L - a))  # eq. (8), corrected sign
    else:
        status, a, F, c, X, Y, th0, thL, beta = _solve_p_port(D, T0, delta, L, EI, corr, rho, drho, h, amax, out)
        if status:
            return status, out
    out[_WPRIOR] = 1.0 if mode == 1 else 0.0
    # model frame: v_x = chord, rotated from u by -beta in the (u, w) plane
    cb, sb = math.cos(beta), math.sin(beta)
    vxx, vxy, vxz = cb * ux - sb * wx, cb * uy - sb * wy, cb * uz - sb * wz
    vyx, vyy, vyz = sb * ux + cb * wx, sb * uy + cb * wy, sb * uz + cb * wz
    vzx = vxy * vyz - vxz * vyy
    vzy = vxz * vyx - vxx * vyz
    vzz = vxx * vyy - vxy * vyx
    out[_TIP + 0] = pw[0] + c * vxx  # eq. (10) with eq. (19), gamma = 0 in this frame
    out[_TIP + 1] = pw[1] + c * vxy
    out[_TIP + 2] = pw[2] + c * vxz
    out[_PORT + 0] = pw[0] + X * vxx + Y * vyx  # eq. (24)-(25)
    out[_PORT + 1] = pw[1] + X * vxy + Y * vyy
    out[_PORT + 2] = pw[2] + X * vxz + Y * vyz
    out[_R + 0], out[_R + 1], out[_R + 2] = vxx, vyx, vzx
    out[_R + 3], out[_R + 4], out[_R + 5] = vxy, vyy, vzy
    out[_R + 6], out[_R + 7], out[_R + 8] = vxz, vyz, vzz
    out[_A] = a
    out[_F] = F
    out[_C] = c
    out[_X] = X
    out[_Y] = Y
    out[_TH0] = th0
    out[_THL] = thL
    out[_BETA] = beta
    out[_STRAIGHT] = 1.0 if straight else 0.0
    out[_OBS] = 1.0 if observable else 0.0
    out[_DELTA] = delta
    out[_PW + 0], out[_PW + 1], out[_PW + 2] = pw[0], pw[1], pw[2]
    return 0, out


@numba.njit(cache=True)
def jacobian_kernel(raw, L, EI, corr, rho, drho, h, amax):
    """World-frame flexion Jacobian (eq. (26)) from a fitted state; returns (ok, J)."""
    J = np.empty((3, 3))
    a = raw[_A]
    F = raw[_F]
    X, Xa, Y, Ya, c, ca, ok = _shape_at_force(a, F, L, EI, corr, rho, drho, h, amax)
    if not ok:
        return False, J
    D2 = X * X + Y * Y
    D = math.sqrt(D2)
    ux, uy = X / D, Y / D
    gp = (X * Xa + Y * Ya) / D  # dD/da at fixed F_p
    ba = (X * Ya - Y * Xa) / D2  # d/da atan2(Y, X)
    # da/dw = -u / gp; dphi/dw = (Y, -X) / D^2 + ba u / gp; dc/dw = -ca u / gp  (w = wrist, model frame)
    j00 = 1.0 - ca * ux / gp
    j01 = -ca * uy / gp
    j10 = c * (Y / D2 + ba * ux / gp)
    j11 = 1.0 + c * (-X / D2 + ba * uy / gp)
    j22 = -(L - a) / a  # eq. (26): lever ratio of the lengths on either side of the port
    Jm = np.zeros((3, 3))
    Jm[0, 0], Jm[0, 1], Jm[1, 0], Jm[1, 1], Jm[2, 2] = j00, j01, j10, j11, j22
    # J = R Jm R^T with R = raw[6:15] (row-major)
    for i in range(3):
        for k in range(3):
            s = 0.0
            for m in range(3):
                rim = raw[_R + 3 * i + m]
                if rim == 0.0:
                    continue
                for n in range(3):
                    s += rim * Jm[m, n] * raw[_R + 3 * k + n]
            J[i, k] = s
    return True, J
