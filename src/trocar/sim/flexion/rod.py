"""The bench rod's true shape: a discretised 3-D elastic rod through a sliding port, solved quasi-statically.

This is the plant's "truth" in the flexion study, deliberately more faithful than the controllers'
flexion model (Beasley & Howe II-C to II-E: small-deflection pinned-pinned beam, planar, point loads
normal to the chord):

- large deflection and 3-D: the rod is a chain of ``N1 + N2`` straight segments (nodes in 3-D), with
  the discrete bending energy ``sum_i 2 EI (1 - t_{i-1} . t_i) / (h_{i-1} + h_i)`` (exact for any
  angle between neighbouring segments; ``-> (EI/2) int kappa^2 ds`` as ``h -> 0``) and the axial
  energy ``sum_j EA (l_j - h_j)^2 / (2 h_j)`` with the real steel ``EA`` (nearly inextensible);
- pinned (moment-free) at the passive wrist, which the robot holds at ``p_wrist``;
- a frictionless sliding pin at the port (the gimbal): the rod's node ``N1`` is held at ``p_port``
  and the arclength ``a`` of that node from the wrist is an unknown of the equilibrium (the rod slides
  through the port until the axial forces balance; the port force is then normal to the rod);
- the tip (free end) loaded by the tissue through a potential (:class:`TipLoad`: a constant force and
  an elastic-plastic spring to an anchor point, see :mod:`trocar.sim.flexion.bench`);
- optionally the rod's own weight (lumped nodal masses).

Equilibrium is the minimum of the total energy over the free nodes and ``a``; it is found by Newton's
method with a finite-difference Hessian of the analytic gradient (LU-factorised) and a backtracking line
search, warm-started from the previous tick's shape (typically 2-4 iterations), with a convergence test
that holds on any BLAS kernel (see :class:`DiscreteRod`). The kernels are numba (``cache=True``), in
:mod:`~trocar.sim.flexion.rod_kernels` (the energy and its gradient, the Newton solver). The model is verified
against the reference planar elastica :func:`trocar.instruments.elastica.solve_elastica` in
``tests/sim/test_flexion_rod.py``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from trocar._validation import check_positive, check_vector
from trocar.errors import ValidationError
from trocar.sim.flexion.rod_kernels import _CRITERIA, _FD_STEP_M, _nodes, _solve_kernel

__all__ = ["TipLoad", "RodSolution", "DiscreteRod", "STEEL_DENSITY_KG_M3", "elastica_comparison"]

STEEL_DENSITY_KG_M3 = 7900.0
"""Density of austenitic stainless steel (AISI 304), kg/m^3 (AK Steel 304 data sheet: 7.90 g/cm^3)."""


@dataclass(frozen=True)
class TipLoad:
    """Load on the rod's tip node (world frame, SI).

    The tip potential is ``-F . x + U_s(|x - anchor|)`` with a smooth saturating spring
    ``U_s(r) = F_t r_y log cosh(r / r_y)``, ``F_t = k r_y``: its force ``F_t tanh(r / r_y)`` is ``k r`` for small
    ``r`` and tends to the tearing force ``F_t`` (the material tears; the caller drags the anchor along).

    Attributes
    ----------
    force : ndarray, shape (3,), N
        Constant external force on the tip.
    stiffness : float, N/m
        ``k`` (0: no spring).
    anchor : ndarray, shape (3,), m
    yield_distance : float, m
        ``r_y``, the knee of the spring (``inf``: linear spring ``k r``).
    """

    force: np.ndarray
    stiffness: float = 0.0
    anchor: np.ndarray | None = None
    yield_distance: float = math.inf


@dataclass(frozen=True)
class RodSolution:
    """One equilibrium of the rod.

    Attributes
    ----------
    nodes : ndarray, shape (N + 1, 3), m, world frame
        Node 0 at the wrist, node ``N1`` at the port, node ``N`` at the tip.
    port_arclength : float, m
        ``a``: arclength from the wrist to the port.
    port_force : ndarray, shape (3,), N
        Force of the port on the rod.
    tip_force : ndarray, shape (3,), N
        Force of the tip load on the rod at equilibrium.
    iterations : int
        Newton iterations used (all attempts: warm, continuation, cold).
    converged : bool
    last_step_m : float, m
        The last full (undamped) Newton update's largest entry: an estimate of the remaining distance to the
        exact equilibrium.
    criterion : str
        The test that ended the solve: ``"step"`` (the full Newton update fell to ``tol_m``), ``"rounding"``
        (every residual force is within the rounding error of its own evaluation: double precision resolves
        no further step), ``"force"`` (stalled with every residual force below ``gtol_n``) or ``"none"``
        (not converged).
    """

    nodes: np.ndarray
    port_arclength: float
    port_force: np.ndarray
    tip_force: np.ndarray
    iterations: int
    converged: bool
    last_step_m: float = math.nan
    criterion: str = "none"

    @property
    def tip(self) -> np.ndarray:
        return self.nodes[-1]


# ------------------------------------------------------------------------------------------------ shape


@numba.njit(cache=True)
def _point_at(X, a, L, N1, N2, s):
    """Position and unit tangent at arclength ``s`` (linear position; tangent blended between nodal tangents)."""
    N = N1 + N2
    h1 = a / N1
    h2 = (L - a) / N2
    if s <= a:
        u = s / h1
        j = min(int(u), N1 - 1)
        f = u - j
    else:
        u = (s - a) / h2
        j = min(N1 + int(u), N - 1)
        f = u - (j - N1)
    pos = np.empty(3)
    for kk in range(3):
        pos[kk] = X[j, kk] + f * (X[j + 1, kk] - X[j, kk])
    # segment tangents j-1, j, j+1; nodal tangents at j and j+1 are averages
    tj = np.empty(3)
    for kk in range(3):
        tj[kk] = X[j + 1, kk] - X[j, kk]
    nj = math.sqrt(tj[0] ** 2 + tj[1] ** 2 + tj[2] ** 2)
    t0 = np.empty(3)
    t1 = np.empty(3)
    for kk in range(3):
        t0[kk] = tj[kk] / nj
        t1[kk] = tj[kk] / nj
    if j > 0:
        nm = math.sqrt(sum([(X[j, kk] - X[j - 1, kk]) ** 2 for kk in range(3)]))
        for kk in range(3):
            t0[kk] = 0.5 * (t0[kk] + (X[j, kk] - X[j - 1, kk]) / nm)
    if j + 1 < N:
        nn = math.sqrt(sum([(X[j + 2, kk] - X[j + 1, kk]) ** 2 for kk in range(3)]))
        for kk in range(3):
            t1[kk] = 0.5 * (t1[kk] + (X[j + 2, kk] - X[j + 1, kk]) / nn)
    tan = np.empty(3)
    for kk in range(3):
        tan[kk] = (1.0 - f) * t0[kk] + f * t1[kk]
    nt = math.sqrt(tan[0] ** 2 + tan[1] ** 2 + tan[2] ** 2)
    for kk in range(3):
        tan[kk] /= nt
    return pos, tan


class DiscreteRod:
    """Quasi-static 3-D elastic rod held at a pinned wrist and through a frictionless sliding port.

    Parameters
    ----------
    length : float, m
    EI : float, N m^2
        Flexural rigidity.
    EA : float, N
        Axial rigidity (the real value keeps the rod practically inextensible).
    segments_wrist_side, segments_tip_side : int
        ``N1`` segments between wrist and port, ``N2`` between port and tip.
    linear_mass_kg_m : float
        Mass per length for the self-weight (0: weightless).
    gravity_m_s2 : array-like, shape (3,)
    tol_m : float, m
        Newton stops when the largest entry of the full Newton update is at most this.
    max_iter : int
        Newton iterations per attempt.
    gtol_n : float, N
        A stalled iteration (no descent left) still counts as converged when every residual force is at most
        this.

    Convergence
    -----------
    Newton's method with a forward-difference Hessian of the analytic gradient, LU-factorised (partial
    pivoting, plain loops: no LAPACK, so no dependence on the BLAS kernel) and kept between solves while it
    keeps contracting (modified Newton), an Armijo backtracking line search, continuation and a cold
    restart (:meth:`solve`). A solve ends when either

    - the full Newton update is at most ``tol_m`` (criterion ``"step"``), or
    - every residual force ``|dE/dq_i|`` is within ``32 eps`` times the sum of the magnitudes its evaluation
      rounds (criterion ``"rounding"``). The axial terms dominate that sum: ``eps EA l/h`` is about 1e-10 N for
      the 2.38 mm steel rod, so the equilibrium is resolved to about ``32 eps EA / k_soft``, a few 1e-10 m for
      the softest mode (about 10 N/m: bending with the tip on a torn tissue spring).

    Without the second test, a tolerance below the rounding floor of the Newton step can only be met by
    chance: the step then wanders at the floor (about 1e-10 m here) and the solve runs to ``max_iter`` or not
    depending on how the arithmetic rounds (which BLAS kernel, which CPU).

    Guarantee (tested under rounding-sized perturbations of the inputs, many seeds and geometries): the tip is
    within 1e-9 m of the equilibrium, and a warm solve after a wrist move of 0.1 mm converges within 25
    iterations (typically 5-8; more where the tip, held near the tearing spring's knee, moves by a millimetre).
    The count follows from the modified-Newton policy, not from rounding: the Hessian is refreshed only when an
    update fails to halve, so the iteration may contract by up to 0.5 per step, each step costing one
    gradient, where a refresh costs ``n`` of them.
    """

    def __init__(
        self,
        length: float,
        EI: float,
        EA: float,
        *,
        segments_wrist_side: int = 10,
        segments_tip_side: int = 10,
        linear_mass_kg_m: float = 0.0,
        gravity_m_s2=(0.0, 0.0, -9.81),
        tol_m: float = 1e-10,
        max_iter: int = 100,
        gtol_n: float = 1e-6,
    ):
        self.length = check_positive(length, "length")
        self.EI = check_positive(EI, "EI")
        self.EA = check_positive(EA, "EA")
        for name, v in (("segments_wrist_side", segments_wrist_side), ("segments_tip_side", segments_tip_side)):
            if int(v) != v or v < 2:
                raise ValidationError(f"Expected {name} an integer >= 2, got {v!r}")
        self.N1, self.N2 = int(segments_wrist_side), int(segments_tip_side)
        self.linear_mass = check_positive(linear_mass_kg_m, "linear_mass_kg_m", allow_zero=True)
        self.gravity = check_vector(gravity_m_s2, "gravity_m_s2").copy()
        self.tol = check_positive(tol_m, "tol_m")
        if int(max_iter) != max_iter or max_iter < 1:
            raise ValidationError(f"Expected max_iter an integer >= 1, got {max_iter!r}")
        self.max_iter = int(max_iter)
        self.gtol = check_positive(gtol_n, "gtol_n")
        self.reset()

    @property
    def n_unknowns(self) -> int:
        return 1 + 3 * (self.N1 - 1) + 3 * self.N2

    def straight_guess(self, p_wrist, p_port) -> np.ndarray:
        """Unknown vector of the straight rod from the wrist through the port."""
        w, p = np.asarray(p_wrist, float), np.asarray(p_port, float)
        d = p - w
        a = float(np.linalg.norm(d))
        if not (0.0 < a < self.length):
            raise ValidationError(f"Expected the wrist-to-port distance in (0, {self.length:g}) m, got {a:.6g} m")
        u = d / a
        q = [a]
        for i in range(1, self.N1):
            q.extend(w + u * (a * i / self.N1))
        for i in range(1, self.N2 + 1):
            q.extend(p + u * ((self.length - a) * i / self.N2))
        return np.asarray(q, dtype=np.float64)

    def reset(self) -> None:
        """Forget the warm start."""
        self._q: np.ndarray | None = None
        self._w_prev: np.ndarray | None = None
        n = self.n_unknowns
        self._LU = np.zeros((n, n))
        self._piv = np.zeros(n, dtype=np.int64)
        self._hdiag = np.zeros(n)
        self._have_H = False
        self.hessian_refreshes = 0
        #: Solves that needed continuation sub-steps to converge (count).
        self.continuations = 0

    def _warm_start(self, q_from: np.ndarray, w_from: np.ndarray, w_to: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Shift a solution for the wrist at ``w_from`` toward one at ``w_to``: the wrist-side nodes move with
        the wrist (linear blend toward the fixed port), the port arclength by the change of wrist-port distance."""
        q = q_from.copy()
        dw = w_to - w_from
        for i in range(1, self.N1):
            q[1 + 3 * (i - 1) : 4 + 3 * (i - 1)] += (1.0 - i / self.N1) * dw
        q[0] += float(np.linalg.norm(p - w_to) - np.linalg.norm(p - w_from))
        return q

    def _kernel(self, q, w, args, have_H):
        it, conv, px, py, pz, nref, step, reason, have_H = _solve_kernel(q, w, *args, have_H, False, self.gtol)
        self._have_H = bool(have_H)
        return it, conv, (px, py, pz), nref, step, reason

    def solve(self, p_wrist, p_port, load: TipLoad) -> RodSolution:
        """Equilibrium shape for a wrist position, the port and the tip load (warm-started).

        If the warm-started Newton solve does not converge, the wrist's motion since the last solve is
        followed in 4, then 16 sub-steps (continuation along the quasi-static path, each warm-started from
        the previous; the tip load is held), and only if that fails too the solve restarts cold from the
        straight rod. A cold restart may land on another equilibrium branch than the one the rod is on
        (the tip escaping the tearing spring): continuation keeps the physical branch.
        ``RodSolution.converged`` is False only if every attempt failed; ``RodSolution.criterion`` says which
        convergence test ended the solve (see the class docstring).
        """
        w = np.ascontiguousarray(p_wrist, dtype=np.float64)
        p = np.ascontiguousarray(p_port, dtype=np.float64)
        cold = self._q is None
        q = self.straight_guess(w, p) if cold else self._warm_start(self._q, self._w_prev, w, p)
        F = np.ascontiguousarray(load.force, dtype=np.float64)
        anchor = np.zeros(3) if load.anchor is None else np.ascontiguousarray(load.anchor, dtype=np.float64)
        r_y = float(load.yield_distance) if math.isfinite(load.yield_distance) else 1e150
        args = (
            p,
            self.length,
            self.N1,
            self.N2,
            self.EI,
            self.EA,
            self.linear_mass,
            self.gravity,
            F,
            float(load.stiffness),
            anchor,
            r_y,
            self.tol,
            self.max_iter,
            _FD_STEP_M,
            self._LU,
            self._piv,
            self._hdiag,
        )
        it, conv, pf, nref, step, reason = self._kernel(q, w, args, self._have_H and not cold)
        if not conv and not cold:
            for n_sub in (4, 16):  # continuation: follow the wrist's path from the last solution
                q = self._q.copy()
                w_from = self._w_prev
                for j in range(1, n_sub + 1):
                    w_j = np.ascontiguousarray(self._w_prev + (w - self._w_prev) * (j / n_sub))
                    q = self._warm_start(q, w_from, w_j, p)
                    it2, conv, pf, nref2, step, reason = self._kernel(q, w_j, args, False)
                    it, nref = it + it2, nref + nref2
                    w_from = w_j
                    if not conv:
                        break
                if conv:
                    self.continuations += 1
                    break
        if not conv and not cold:  # last resort: cold from the straight rod
            q = self.straight_guess(w, p)
            it2, conv, pf, nref2, step, reason = self._kernel(q, w, args, False)
            it, nref = it + it2, nref + nref2
        self.hessian_refreshes += nref
        self._q = q
        self._w_prev = w.copy()
        X = _nodes(q, w, p, self.N1, self.N2)
        tip = X[-1]
        tf = F.copy()
        if load.stiffness > 0.0:
            r = tip - anchor
            rn = float(np.linalg.norm(r))
            if rn > 0.0:
                tf = tf - load.stiffness * r_y * math.tanh(rn / r_y) * r / rn
        return RodSolution(X, float(q[0]), np.array(pf), tf, int(it), bool(conv), float(step), _CRITERIA[int(reason)])

    def point_at(self, solution: RodSolution, s: float) -> tuple[np.ndarray, np.ndarray]:
        """Position (m) and unit tangent (toward the tip) at arclength ``s`` from the wrist."""
        s = float(s)
        if not (0.0 <= s <= self.length):
            raise ValidationError(f"Expected s in [0, {self.length:g}] m, got {s!r}")
        return _point_at(solution.nodes, solution.port_arclength, self.length, self.N1, self.N2, s)

    def wrist_tangent(self, solution: RodSolution) -> np.ndarray:
        """Unit tangent at the wrist (``s = 0``), toward the tip.

        At the pinned wrist the bending moment vanishes, so the tangent angle grows as ``theta0 + c s^2 / 2``;
        the first two segment chords then sit at ``theta0 + c h^2 / 6`` and ``theta0 + 7 c h^2 / 6``, and
        ``t(0) = t_0 - (t_1 - t_0) / 6`` (normalised) removes the ``O(h^2)`` offset of the first chord.
        """
        X = solution.nodes
        t0 = X[1] - X[0]
        t0 /= np.linalg.norm(t0)
        t1 = X[2] - X[1]
        t1 /= np.linalg.norm(t1)
        t = t0 - (t1 - t0) / 6.0
        return t / np.linalg.norm(t)


def elastica_comparison(cases=((0.28, 0.3), (0.28, 0.8), (0.40, 1.0)), segments=(10, 20)) -> list[dict]:
    """Errors of :class:`DiscreteRod` against the reference elastica (frictionless port), 600 mm x 2.38 mm rod.

    The elastica's tip reaction is applied as a dead load plus a 100 N/m spring anchored at the exact tip
    (the exact shape stays the equilibrium; the spring makes it stable in the sliding direction). Returns
    rows with the tip error, the largest shape error over 50 arclengths and the port-arclength error (m).
    """
    from trocar.instruments import flexural_rigidity
    from trocar.instruments.elastica import solve_elastica

    L, D, E = 0.6, 2.38e-3, 193e9
    EI, EA = flexural_rigidity(E, D), E * math.pi * D * D / 4.0
    rows = []
    s_eval = np.linspace(0.0, L, 50)
    for a, F in cases:
        sol = solve_elastica(L, EI, a, F, port_force_normal_to="shaft")
        p = np.array([*sol.port_position, 0.0])
        tip = np.array([sol.chord_length, 0.0, 0.0])
        for n in segments:
            rod = DiscreteRod(L, EI, EA, segments_wrist_side=n, segments_tip_side=n)
            r = rod.solve(np.zeros(3), p, TipLoad(np.array([*sol.tip_force, 0.0]), 100.0, tip))
            s_nodes = np.r_[np.linspace(0.0, r.port_arclength, n + 1), np.linspace(r.port_arclength, L, n + 1)[1:]]
            shape = float(np.max(np.abs(np.interp(s_eval, s_nodes, r.nodes[:, 1]) - np.interp(s_eval, sol.s, sol.y))))
            rows.append(
                {
                    "port_m": a,
                    "force_n": F,
                    "segments": n,
                    "deflection_m": sol.max_deflection,
                    "tip_error_m": float(np.linalg.norm(r.tip - tip)),
                    "shape_error_m": shape,
                    "port_error_m": abs(r.port_arclength - a),
                }
            )
    return rows


if __name__ == "__main__":  # pragma: no cover - documentation helper
    for row in elastica_comparison():
        print(
            f"a={row['port_m']:.2f} m F={row['force_n']:.1f} N N={row['segments']:2d}+{row['segments']:2d}: deflection "
            f"{1e3 * row['deflection_m']:.1f} mm, "
            f"tip {1e3 * row['tip_error_m']:.4f} mm, shape {1e3 * row['shape_error_m']:.3f} mm, port "
            f"{1e3 * row['port_error_m']:.3f} mm"
        )
