"""The numba kernels of :mod:`trocar.sim.flexion.rod`: the discrete rod's energy and its gradient, and the
Newton solver of its equilibrium.

The energy. The unknowns ``q`` are the port arclength ``a`` and the free nodes (every node but the wrist,
node 0, and the port, node ``N1``); :func:`_nodes` lays them out. The total energy is the sum of four terms,
one kernel each, accumulated in this order (the order fixes the rounding, so it is part of the result):

- axial, ``sum_j EA (l_j - h_j)^2 / (2 h_j)`` (:func:`_axial_terms`);
- bending, ``sum_i 2 EI (1 - t_{i-1} . t_i) / (h_{i-1} + h_i)`` (:func:`_bending_terms`);
- the rod's own weight, lumped nodal masses (:func:`_gravity_terms`);
- the tip load of :class:`trocar.sim.flexion.rod.TipLoad`, a constant force and a saturating spring
  (:func:`_tip_terms`).

Each term kernel adds into the running sums ``(E, Es, dE/da, Sa)`` it is handed and into the node arrays ``G``
(gradient) and ``S`` (rounding scale); :func:`_energy_grad` calls them and packs the free nodes' entries. Next
to every value the kernels keep the sum of the magnitudes whose rounding makes its error, so that the solver can
tell a residual force from rounding (:func:`_at_rounding_floor`).

The solver. Modified Newton on that energy: a forward-difference Hessian of the analytic gradient
(:func:`_fd_hessian_factor`), LU-factorised by plain loops with partial pivoting (:func:`_lu_factor`,
:func:`_lu_solve`: no LAPACK, so the result does not depend on the BLAS kernel) and kept between calls while the
iteration contracts; an Armijo backtracking line search on the energy (:func:`_line_search`); and the
convergence tests of :class:`trocar.sim.flexion.rod.DiscreteRod` (:func:`_solve_kernel`, whose reason codes
``_CRITERIA`` names).

Why one module: numba's on-disk cache (``cache=True``) is keyed on the source file of the function it compiles,
and a cached kernel holds a compiled copy of every kernel it calls. A solver in another file than the energy
would keep its stale copy of the energy after an edit of the energy's file (checked: the cached solver went on
returning the old equilibrium). The small step kernels are ``inline="always"``: numba inlines them into their
caller before compiling. Splitting the energy and the solver into steps changes no bit of the result (the
same operations in the same order; checked bit for bit against the kernels written in one piece) and costs some
compile time once per machine, with an empty cache: 20-25 % more than the kernels in one piece (measured,
CPU time; compiled separately instead of inlined, the steps cost 30-50 % more).
"""

from __future__ import annotations

import math

import numba
import numpy as np

# Rounding floor of a gradient entry: ROUNDING_FACTOR * eps * (sum of the magnitudes its evaluation rounds).
# Each entry sums at most ~8 terms, each computed with a few roundings; the axial terms carry the rounding of
# the strain ``l - h`` (absolute error ~ eps * l, so the force error ~ eps * EA * l / h), which dominates.
ROUNDING_FACTOR = 32.0
_EPS = 2.220446049250313e-16


@numba.njit(cache=True)
def _nodes(q, w, p, N1, N2):
    N = N1 + N2
    X = np.empty((N + 1, 3))
    for k in range(3):
        X[0, k] = w[k]
        X[N1, k] = p[k]
    idx = 1
    for i in range(1, N1):
        for k in range(3):
            X[i, k] = q[idx + k]
        idx += 3
    for i in range(N1 + 1, N + 1):
        for k in range(3):
            X[i, k] = q[idx + k]
        idx += 3
    return X


@numba.njit(cache=True, inline="always")
def _segments(X, N):
    """Segment vectors ``e_j = X_{j+1} - X_j`` (shape (N, 3)) and their lengths ``l_j``."""
    ex = np.empty((N, 3))
    ln = np.empty(N)
    for j in range(N):
        s = 0.0
        for kk in range(3):
            d = X[j + 1, kk] - X[j, kk]
            ex[j, kk] = d
            s += d * d
        ln[j] = math.sqrt(s)
    return ex, ln


@numba.njit(cache=True, inline="always")
def _axial_terms(ex, ln, h1, h2, N1, N2, EA, G, S, E, Es, dEda, Sa):
    """Add the axial energy ``EA (l_j - h_j)^2 / (2 h_j)`` of every segment; returns the sums ``(E, Es, dEda, Sa)``."""
    N = N1 + N2
    for j in range(N):
        h = h1 if j < N1 else h2
        dh = 1.0 / N1 if j < N1 else -1.0 / N2
        st = ln[j] - h
        E += 0.5 * EA * st * st / h
        Es += EA * ln[j] * abs(st) / h
        c = EA * st / (h * ln[j])
        for kk in range(3):
            G[j + 1, kk] += c * ex[j, kk]
            G[j, kk] -= c * ex[j, kk]
        dEda += EA * (-st / h - 0.5 * st * st / (h * h)) * dh
        m_ax = EA * ln[j] / h
        S[j] += m_ax
        S[j + 1] += m_ax
        Sa += m_ax * abs(dh)
    return E, Es, dEda, Sa


@numba.njit(cache=True, inline="always")
def _bending_terms(ex, ln, h1, h2, N1, N2, EI, G, S, E, Es, dEda, Sa):
    """Add the bending energy ``2 EI (1 - cos theta_i) / (h_{i-1} + h_i)`` at every interior node; returns the
    sums ``(E, Es, dEda, Sa)``."""
    N = N1 + N2
    for i in range(1, N):
        hp = h1 if i - 1 < N1 else h2
        hn = h1 if i < N1 else h2
        dhp = 1.0 / N1 if i - 1 < N1 else -1.0 / N2
        dhn = 1.0 / N1 if i < N1 else -1.0 / N2
        lp, lq = ln[i - 1], ln[i]
        cth = 0.0
        for kk in range(3):
            cth += ex[i - 1, kk] * ex[i, kk]
        cth /= lp * lq
        Sb = hp + hn
        kb = 2.0 * EI / Sb
        E += kb * (1.0 - cth)
        Es += kb
        dEda += -2.0 * EI * (1.0 - cth) / (Sb * Sb) * (dhp + dhn)
        for kk in range(3):
            tp = ex[i - 1, kk] / lp
            tq = ex[i, kk] / lq
            gp = -kb * (tq - cth * tp) / lp  # dE/de_{i-1}
            gq = -kb * (tp - cth * tq) / lq  # dE/de_i
            G[i, kk] += gp - gq
            G[i - 1, kk] -= gp
            G[i + 1, kk] += gq
        m_b = kb * (1.0 / lp + 1.0 / lq)
        S[i - 1] += m_b
        S[i] += m_b
        S[i + 1] += m_b
        Sa += 2.0 * EI / (Sb * Sb) * abs(dhp + dhn)
    return E, Es, dEda, Sa


@numba.njit(cache=True, inline="always")
def _gravity_terms(X, h1, h2, N1, N2, lin_mass, g, G, S, E, Es, dEda, Sa):
    """Add the potential of the lumped nodal masses (node 0 is fixed: no potential needed); returns the sums
    ``(E, Es, dEda, Sa)``."""
    N = N1 + N2
    gn = math.sqrt(g[0] * g[0] + g[1] * g[1] + g[2] * g[2])
    for i in range(1, N + 1):
        if i < N1:
            m, dm = lin_mass * h1, lin_mass / N1
        elif i == N1:
            m, dm = lin_mass * 0.5 * (h1 + h2), lin_mass * 0.5 * (1.0 / N1 - 1.0 / N2)
        elif i < N:
            m, dm = lin_mass * h2, -lin_mass / N2
        else:
            m, dm = lin_mass * 0.5 * h2, -0.5 * lin_mass / N2
        for kk in range(3):
            E -= m * g[kk] * X[i, kk]
            Es += abs(m * g[kk] * X[i, kk])
            G[i, kk] -= m * g[kk]
            dEda -= dm * g[kk] * X[i, kk]
        S[i] += m * gn
        Sa += abs(dm) * gn * (abs(X[i, 0]) + abs(X[i, 1]) + abs(X[i, 2]))
    return E, Es, dEda, Sa


@numba.njit(cache=True, inline="always")
def _tip_terms(X, N, F, k, anchor, r_y, G, S, E, Es):
    """Add the tip load's potential ``-F . x + U_s(|x - anchor|)`` on the tip node ``N``; returns ``(E, Es)``.

    The spring is smooth and saturating: force ``F_t tanh(r / r_y)`` toward the anchor, ``F_t = k r_y``;
    potential ``F_t r_y log cosh(r / r_y)`` (C-infinity, so Newton does not bounce at a yield kink).
    """
    for kk in range(3):
        E -= F[kk] * X[N, kk]
        Es += abs(F[kk] * X[N, kk])
        G[N, kk] -= F[kk]
        S[N] += abs(F[kk])
    if k > 0.0:
        r2 = 0.0
        for kk in range(3):
            d = X[N, kk] - anchor[kk]
            r2 += d * d
        r = math.sqrt(r2)
        Ft = k * r_y
        z = r / r_y
        E += Ft * r_y * (z + math.log1p(math.exp(-2.0 * z)) - math.log(2.0))
        Es += Ft * (r + r_y)
        if r > 0.0:
            c = Ft * math.tanh(z) / r
            for kk in range(3):
                G[N, kk] += c * (X[N, kk] - anchor[kk])
        S[N] += min(Ft, k * r) + k * (abs(X[N, 0]) + abs(X[N, 1]) + abs(X[N, 2])) * _EPS
    return E, Es


@numba.njit(cache=True, inline="always")
def _pack_free(G, S, N1, N2, dEda, Sa, grad, gscale):
    """Write the port-arclength entry and the free nodes' entries of ``G``/``S`` into ``grad``/``gscale``
    (the layout of :func:`_nodes`)."""
    N = N1 + N2
    grad[0] = dEda
    gscale[0] = Sa
    idx = 1
    for i in range(1, N1):
        for kk in range(3):
            grad[idx + kk] = G[i, kk]
            gscale[idx + kk] = S[i]
        idx += 3
    for i in range(N1 + 1, N + 1):
        for kk in range(3):
            grad[idx + kk] = G[i, kk]
            gscale[idx + kk] = S[i]
        idx += 3


@numba.njit(cache=True)
def _energy_grad(q, w, p, L, N1, N2, EI, EA, lin_mass, g, F, k, anchor, r_y, grad, gscale):
    """Total energy and its gradient (into ``grad``); returns (E, port_force_x, y, z, dE).

    ``dE`` (J) is the rounding floor of ``E``: differences of energy below it carry no information (the
    bending terms ``kb (1 - cos theta)`` alone round to about ``eps kb`` each, some 1e-14 J for the bench rod).

    ``gscale`` receives, per unknown, the sum of the magnitudes whose rounding makes that gradient entry's
    rounding error (N for the node coordinates, N for the port arclength): the gradient is known only to about
    ``ROUNDING_FACTOR * eps * gscale``.
    """
    N = N1 + N2
    a = q[0]
    X = _nodes(q, w, p, N1, N2)
    G = np.zeros((N + 1, 3))
    S = np.zeros(N + 1)
    h1 = a / N1
    h2 = (L - a) / N2
    # E's rounding error is ROUNDING_FACTOR * eps * Es; Sa is gscale's entry for the port arclength
    E, Es, dEda, Sa = 0.0, 0.0, 0.0, 0.0
    ex, ln = _segments(X, N)
    E, Es, dEda, Sa = _axial_terms(ex, ln, h1, h2, N1, N2, EA, G, S, E, Es, dEda, Sa)
    E, Es, dEda, Sa = _bending_terms(ex, ln, h1, h2, N1, N2, EI, G, S, E, Es, dEda, Sa)
    if lin_mass > 0.0:
        E, Es, dEda, Sa = _gravity_terms(X, h1, h2, N1, N2, lin_mass, g, G, S, E, Es, dEda, Sa)
    E, Es = _tip_terms(X, N, F, k, anchor, r_y, G, S, E, Es)
    _pack_free(G, S, N1, N2, dEda, Sa, grad, gscale)
    # port reaction on the rod: minus the rest of the system's force on the held node; E's rounding floor
    return E, G[N1, 0], G[N1, 1], G[N1, 2], ROUNDING_FACTOR * _EPS * Es


@numba.njit(cache=True)
def _at_rounding_floor(grad, gscale):
    """Every residual force is within the rounding error of its own evaluation."""
    for i in range(grad.size):
        if abs(grad[i]) > ROUNDING_FACTOR * _EPS * gscale[i]:
            return False
    return True


#: Names of :func:`_solve_kernel`'s reason codes (``RodSolution.criterion``).
_CRITERIA = ("none", "step", "rounding", "force")
_FD_STEP_M = 1e-8  # forward-difference step of the Hessian (see _fd_hessian_factor)


@numba.njit(cache=True)
def _lu_factor(A, piv):
    """In-place LU factorisation with partial pivoting (``P A = L U``, unit ``L`` below the diagonal).

    Plain loops, no LAPACK: the result does not depend on the BLAS kernel. Returns False if a pivot is zero.
    """
    n = A.shape[0]
    for k in range(n):
        pmax = abs(A[k, k])
        ip = k
        for i in range(k + 1, n):
            if abs(A[i, k]) > pmax:
                pmax = abs(A[i, k])
                ip = i
        piv[k] = ip
        if pmax == 0.0 or not math.isfinite(pmax):
            return False
        if ip != k:
            for j in range(n):
                tmp = A[k, j]
                A[k, j] = A[ip, j]
                A[ip, j] = tmp
        inv = 1.0 / A[k, k]
        for i in range(k + 1, n):
            A[i, k] *= inv
            lik = A[i, k]
            if lik != 0.0:
                for j in range(k + 1, n):
                    A[i, j] -= lik * A[k, j]
    return True


@numba.njit(cache=True)
def _lu_solve(LU, piv, b, x):
    """Solve ``A x = b`` from :func:`_lu_factor`'s factors (into ``x``)."""
    n = LU.shape[0]
    for i in range(n):
        x[i] = b[i]
    for k in range(n):
        ip = piv[k]
        if ip != k:
            tmp = x[k]
            x[k] = x[ip]
            x[ip] = tmp
    for i in range(n):
        s = x[i]
        for j in range(i):
            s -= LU[i, j] * x[j]
        x[i] = s
    for i in range(n - 1, -1, -1):
        s = x[i]
        for j in range(i + 1, n):
            s -= LU[i, j] * x[j]
        x[i] = s / LU[i, i]


@numba.njit(cache=True)
def _fd_hessian_factor(q, grad, w, p, L, N1, N2, EI, EA, lin_mass, g, F, k, anchor, r_y, fd_step, LU, piv, hdiag):
    """Forward-difference Hessian of the analytic gradient, symmetrised and LU-factorised into ``LU``/``piv``;
    its diagonal goes to ``hdiag``. Returns False if the Hessian is singular.

    At ``h = 1e-8`` m the truncation error (``h`` times the third derivative, up to about 1 N/m from the axial
    terms of a bent rod) and the rounding error (``eps EA / h``, about 1e-2 N/m) are a few per cent of the
    softest mode (about 5 N/m); a central difference (twice the cost) did not converge in fewer iterations.
    """
    n = q.size
    g2 = np.empty(n)
    gs = np.empty(n)
    for j in range(n):
        old = q[j]
        q[j] = old + fd_step
        _energy_grad(q, w, p, L, N1, N2, EI, EA, lin_mass, g, F, k, anchor, r_y, g2, gs)
        q[j] = old
        for i in range(n):
            LU[i, j] = (g2[i] - grad[i]) / fd_step
    for i in range(n):
        hdiag[i] = LU[i, i]
        for j in range(i + 1, n):
            s = 0.5 * (LU[i, j] + LU[j, i])
            LU[i, j] = s
            LU[j, i] = s
    return _lu_factor(LU, piv)


@numba.njit(cache=True)
def _norm(x):
    s = 0.0
    for i in range(x.size):
        s += x[i] * x[i]
    return math.sqrt(s)


@numba.njit(cache=True, inline="always")
def _dot(x, y):
    """``x . y``, summed in index order."""
    s = 0.0
    for i in range(x.size):
        s += x[i] * y[i]
    return s


@numba.njit(cache=True, inline="always")
def _max_abs(x):
    """The largest ``|x_i|`` (0 for an empty vector)."""
    m = 0.0
    for i in range(x.size):
        m = max(m, abs(x[i]))
    return m


@numba.njit(cache=True, inline="always")
def _newton_direction(LU, piv, grad, have_H, dq):
    """The (modified) Newton update ``dq = -H^-1 grad`` from the kept LU factors, zero without a Hessian;
    returns the slope ``grad . dq``."""
    n = grad.size
    if have_H:
        _lu_solve(LU, piv, grad, dq)
        for i in range(n):
            dq[i] = -dq[i]
    else:
        for i in range(n):
            dq[i] = 0.0
    return _dot(grad, dq)


@numba.njit(cache=True, inline="always")
def _scaled_gradient_direction(grad, hdiag, dq):
    """The fallback update ``dq_i = -grad_i / |H_ii|`` (a descent direction); returns the slope ``grad . dq``."""
    for i in range(grad.size):
        dq[i] = -grad[i] / max(abs(hdiag[i]), 1e-12)
    return _dot(grad, dq)


@numba.njit(cache=True, inline="always")
def _line_search(q, dq, slope, E, dE, grad, w, p, L, N1, N2, EI, EA, lin_mass, g, F, k, anchor, r_y, g2, gs2):
    """Backtracking from ``q`` along ``dq`` (``q`` updated in place, the new gradient into ``g2``/``gs2``).

    A step is accepted on the Armijo condition on the energy, or, where the predicted decrease is below the
    energy's rounding floor ``dE`` (the energy cannot tell a better point from a worse one), when the residual
    force decreases. Returns (accepted, step, E_new, dE_new); ``q`` is restored when no step of 30 halvings is
    accepted.
    """
    n = q.size
    step = 1.0
    q_old = q.copy()
    E_new = E
    dE_new = dE
    gnorm = _norm(grad)
    for _ in range(30):
        for i in range(n):
            q[i] = q_old[i] + step * dq[i]
        if 0.0 < q[0] < L:
            E_new, _, _, _, dE_new = _energy_grad(q, w, p, L, N1, N2, EI, EA, lin_mass, g, F, k, anchor, r_y, g2, gs2)
            if E_new <= E + 1e-4 * step * slope:  # Armijo on the energy
                return True, step, E_new, dE_new
            if -step * slope <= dE + dE_new and _norm(g2) < gnorm:  # at the energy's rounding floor
                return True, step, E_new, dE_new
        step *= 0.5
    for i in range(n):
        q[i] = q_old[i]
    return False, step, E_new, dE_new


@numba.njit(cache=True)
def _solve_kernel(
    q,
    w,
    p,
    L,
    N1,
    N2,
    EI,
    EA,
    lin_mass,
    g,
    F,
    k,
    anchor,
    r_y,
    tol,
    max_iter,
    fd_step,
    LU,
    piv,
    hdiag,
    have_H,
    full_newton,
    gtol,
):
    """Newton's method with a finite-difference Hessian whose LU factors are kept between calls (modified Newton).

    The Hessian is re-evaluated and re-factorised at the start when ``have_H`` is False and whenever an update
    fails to shrink by half. Returns (iterations, converged, port force x/y/z, refreshes, last full step in m,
    reason) with reason 1: the full Newton step fell to ``tol`` (m); 2: every residual force (gradient entry)
    is at the rounding floor of its evaluation (``ROUNDING_FACTOR * eps`` times the magnitudes it sums), so no
    further step can be resolved; 3: the iteration stalled with every residual force below ``gtol`` (N);
    0: not converged.
    """
    n = q.size
    grad = np.empty(n)
    gscale = np.empty(n)
    g2 = np.empty(n)
    gs2 = np.empty(n)
    E, _, _, _, dE = _energy_grad(q, w, p, L, N1, N2, EI, EA, lin_mass, g, F, k, anchor, r_y, grad, gscale)
    refreshes = 0
    fresh = not have_H
    if not have_H:
        ok = _fd_hessian_factor(
            q, grad, w, p, L, N1, N2, EI, EA, lin_mass, g, F, k, anchor, r_y, fd_step, LU, piv, hdiag
        )
        refreshes += 1
        have_H = ok
    reason = 0
    it = 0
    prev = 1e300
    dmax = math.inf
    dq = np.empty(n)
    if _at_rounding_floor(grad, gscale):
        reason = 2
        dmax = 0.0
    while reason == 0 and it < max_iter:
        it += 1
        slope = _newton_direction(LU, piv, grad, have_H, dq)
        if (not have_H or not slope < 0.0) and not fresh:
            have_H = _fd_hessian_factor(
                q, grad, w, p, L, N1, N2, EI, EA, lin_mass, g, F, k, anchor, r_y, fd_step, LU, piv, hdiag
            )
            refreshes += 1
            fresh = True
            continue
        if not have_H or not slope < 0.0:  # not a descent direction even with a fresh Hessian: scaled gradient step
            slope = _scaled_gradient_direction(grad, hdiag, dq)
        accepted, step, E_new, dE_new = _line_search(
            q, dq, slope, E, dE, grad, w, p, L, N1, N2, EI, EA, lin_mass, g, F, k, anchor, r_y, g2, gs2
        )
        if not accepted:
            if fresh:
                break
            have_H = _fd_hessian_factor(
                q, grad, w, p, L, N1, N2, EI, EA, lin_mass, g, F, k, anchor, r_y, fd_step, LU, piv, hdiag
            )
            refreshes += 1
            fresh = True
            continue
        E = E_new
        dE = dE_new
        for i in range(n):
            grad[i] = g2[i]
            gscale[i] = gs2[i]
        dmax = _max_abs(dq)  # the full (modified) Newton step, not the damped one
        if dmax <= tol:
            reason = 1
            break
        if _at_rounding_floor(grad, gscale):
            reason = 2
            break
        if step < 1.0 and not fresh:  # the line search had to damp: the Hessian is stale
            have_H = _fd_hessian_factor(
                q, grad, w, p, L, N1, N2, EI, EA, lin_mass, g, F, k, anchor, r_y, fd_step, LU, piv, hdiag
            )
            refreshes += 1
            fresh = True
            prev = dmax
            continue
        if (dmax > 0.5 * prev or full_newton) and not fresh:
            have_H = _fd_hessian_factor(
                q, grad, w, p, L, N1, N2, EI, EA, lin_mass, g, F, k, anchor, r_y, fd_step, LU, piv, hdiag
            )
            refreshes += 1
            fresh = True
        else:
            fresh = False
        prev = dmax
    E, px, py, pz, _ = _energy_grad(q, w, p, L, N1, N2, EI, EA, lin_mass, g, F, k, anchor, r_y, grad, gscale)
    if reason == 0 and _max_abs(grad) <= gtol:  # stalled: accept when the residual forces are negligible
        reason = 3
    return it, reason != 0, px, py, pz, refreshes, dmax, reason, have_H
