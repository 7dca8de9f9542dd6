"""Reference large-deflection planar elastica of a three-point-loaded shaft (no small-angle assumption).

This is the "exact" shaft the flexion model of Beasley & Howe (section II-C to II-E) approximates:
a uniform rod of length ``L`` and flexural rigidity ``EI``, pinned (moment-free) at the wrist and at
the tip, and pushed sideways at arclength ``a`` by the port (fulcrum) with a point force ``F_p``.
The wrist and tip forces are the reactions that hold the rod in equilibrium. It is solved with
:func:`scipy.integrate.solve_bvp`, so it is slow (milliseconds) and is used by tests, benchmarks and
the simulated plant, never in a servo loop.

Frame ("chord frame", the flexion model's frame of eq. (10)): the wrist at the origin, the tip on
the +x axis (so ``x`` runs along the wrist-to-tip chord), the port force toward +y when
``port_force > 0``. Arclength ``s`` runs from the wrist (``s = 0``) to the tip (``s = L``).

Equations (Kirchhoff rod, inextensible, unshearable)::

    x'(s) = cos(theta),  y'(s) = sin(theta),  EI theta'(s) = m(s),
    m'(s) = cos(theta) R_y(s) - sin(theta) R_x(s),

where ``R(s)`` is the sum of the external forces acting on the piece ``[0, s]``: the wrist force
``R_w = (P, -F_w)`` for ``s < a`` and ``R_w + F_port`` beyond the port. Boundary conditions:
``x(0) = y(0) = 0``, ``m(0) = m(L) = 0`` (pins), ``y(L) = 0`` (tip on the chord). The unknown
wrist reaction ``F_w`` is a parameter of the BVP. The two segments ``[0, a]`` and ``[a, L]`` are
solved as one 8-state system on ``tau in [0, 1]`` joined by continuity conditions, so the kink of
``m'`` at the port sits exactly on a mesh node.

Run ``python -m trocar.instruments.elastica`` to print the flexion-model error table of
``docs/flexion-model.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.integrate import solve_bvp

from trocar._validation import check_positive, check_rotation_matrix, check_vector
from trocar.errors import TrocarError, ValidationError

__all__ = [
    "ElasticaSolution",
    "ElasticaMeasurements",
    "ElasticaError",
    "solve_elastica",
    "elastica_measurements",
    "linear_port_force_for_deflection",
    "flexion_model_error_table",
    "format_error_table",
    "PAPER_ROD_LENGTH_M",
    "PAPER_ROD_DIAMETER_M",
]


class ElasticaError(TrocarError, ArithmeticError):
    """The elastica boundary-value problem did not converge."""


@dataclass(frozen=True)
class ElasticaSolution:
    """A solved three-point-loaded elastica, chord frame (wrist at the origin, tip on +x).

    Attributes
    ----------
    length : float, m
    EI : float, N m^2
    port_arclength : float, m
        Arclength ``a`` from the wrist to the point where the port force acts.
    s : ndarray, shape (N,), m
        Arclength samples (mesh of the solver), 0 .. L.
    x, y, theta : ndarray, shape (N,)
        Shape (m, chord frame) and tangent angle (rad, from the chord) at ``s``.
    tip_position : ndarray, shape (2,), m
        ``(chord_length, 0)``.
    port_position : ndarray, shape (2,), m
        Position of the material point at arclength ``a``.
    wrist_angle, tip_angle, port_angle : float, rad
        Tangent angles ``theta(0)``, ``theta(L)``, ``theta(a)`` measured from the chord (+x).
    wrist_force, port_force, tip_force : ndarray, shape (2,), N
        External forces on the rod (they sum to zero).
    chord_length : float, m
        Wrist-to-tip distance ``x(L)``.
    port_deflection : float, m
        ``y(a)``: the port's distance from the chord (the "deflection" of the error table).
    max_deflection : float, m
        ``max |y(s)|``.
    """

    length: float
    EI: float
    port_arclength: float
    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    tip_position: np.ndarray
    port_position: np.ndarray
    wrist_angle: float
    tip_angle: float
    port_angle: float
    wrist_force: np.ndarray
    port_force: np.ndarray
    tip_force: np.ndarray
    chord_length: float
    port_deflection: float
    max_deflection: float

    @property
    def wrist_direction(self) -> np.ndarray:
        """Unit tangent at the wrist, pointing along the rod toward the tip, chord frame, shape (2,)."""
        return np.array([np.cos(self.wrist_angle), np.sin(self.wrist_angle)])

    @property
    def tip_direction(self) -> np.ndarray:
        """Unit tangent at the tip, pointing out of the tip, chord frame, shape (2,)."""
        return np.array([np.cos(self.tip_angle), np.sin(self.tip_angle)])


@dataclass(frozen=True)
class ElasticaMeasurements:
    """What the tracker and the port model would measure on an elastica placed in the world.

    All arrays shape (3,), world frame: positions in m, directions unit.
    """

    p_wrist: np.ndarray
    wrist_direction: np.ndarray
    tip_direction: np.ndarray
    p_tip: np.ndarray
    p_port: np.ndarray


def _rhs_factory(a: float, b: float, EI: float, P: float, Fp: float, shaft_normal: bool):
    def rhs(tau, Y, p):
        Fw = p[0]
        th1, m1, th2, m2 = Y[2], Y[3], Y[6], Y[7]
        Rx, Ry = P, -Fw
        c1, s1 = np.cos(th1), np.sin(th1)
        c2, s2 = np.cos(th2), np.sin(th2)
        if shaft_normal:
            tha = p[1]
            Rx2, Ry2 = Rx - Fp * np.sin(tha), Ry + Fp * np.cos(tha)
        else:
            Rx2, Ry2 = Rx, Ry + Fp
        return np.vstack(
            (
                a * c1,
                a * s1,
                a * m1 / EI,
                a * (c1 * Ry - s1 * Rx),
                b * c2,
                b * s2,
                b * m2 / EI,
                b * (c2 * Ry2 - s2 * Rx2),
            )
        )

    return rhs


def _bc_factory(shaft_normal: bool):
    def bc(Y0, Y1, p):
        res = [
            Y0[0],
            Y0[1],
            Y0[3],
            Y0[4] - Y1[0],
            Y0[5] - Y1[1],
            Y0[6] - Y1[2],
            Y0[7] - Y1[3],
            Y1[7],
            Y1[5],
        ]
        if shaft_normal:
            res.append(p[1] - Y1[2])
        return np.array(res)

    return bc


def linear_port_force_for_deflection(length: float, EI: float, port_arclength: float, deflection: float) -> float:
    """Port force ``F_p`` (N) giving port deflection ``deflection`` (m) in the linear beam, eq. (25).

    ``y_m(a) = F_p a^2 (L - a)^2 / (3 EI L)`` inverted. The elastica's deflection under this force
    differs from ``deflection`` by the large-deflection effects (under 1 % up to 20 mm on the 600 mm rod).
    """
    L = check_positive(length, "length")
    a = float(port_arclength)
    if not (0.0 < a < L):
        raise ValidationError(f"Expected port_arclength in (0, {L:g}) m, got {port_arclength!r}")
    return 3.0 * float(EI) * L * float(deflection) / (a * a * (L - a) ** 2)


def solve_elastica(
    length: float,
    EI: float,
    port_arclength: float,
    port_force: float,
    *,
    axial_force: float = 0.0,
    port_force_normal_to: Literal["chord", "shaft"] = "chord",
    tol: float = 1e-10,
    n_nodes: int = 41,
) -> ElasticaSolution:
    """Solve the large-deflection planar elastica of a shaft pinned at wrist and tip, pushed at the port.

    Parameters
    ----------
    length : float, m
        Rod length ``L``.
    EI : float, N m^2
        Flexural rigidity.
    port_arclength : float, m
        Arclength ``a`` of the port from the wrist, in ``(0, L)``.
    port_force : float, N
        Port force ``F_p`` (signed: positive pushes toward +y of the chord frame).
    axial_force : float, N, optional
        Compressive load ``P`` along the chord (the wrist pushes with ``+P x``, the tip is pushed
        back with ``-P x``). The flexion model assumes 0; a nonzero value shows its effect.
    port_force_normal_to : {"chord", "shaft"}, optional
        ``"chord"`` (default): all three forces perpendicular to the wrist-to-tip chord, the loading
        of the paper's pinned-pinned model (Fig. 4). ``"shaft"``: the port force is normal to the
        rod's tangent at the port (a frictionless port); the tip reaction then has an axial part.
    tol : float, optional
        ``solve_bvp`` tolerance (relative residual); ``1e-10`` resolves the tip to well under 1 um.
    n_nodes : int, optional
        Initial mesh size per segment.

    Returns
    -------
    ElasticaSolution

    Raises
    ------
    ValidationError
        Bad arguments.
    ElasticaError
        If the solver does not converge (e.g. near buckling under a large ``axial_force``).
    """
    L = check_positive(length, "length")
    EI = check_positive(EI, "EI")
    a = float(port_arclength)
    if not (np.isfinite(a) and 0.0 < a < L):
        raise ValidationError(f"Expected port_arclength in (0, {L:g}) m, got {port_arclength!r}")
    Fp = float(port_force)
    P = float(axial_force)
    if not (np.isfinite(Fp) and np.isfinite(P)):
        raise ValidationError(f"Expected finite port_force and axial_force, got {port_force!r}, {axial_force!r}")
    if port_force_normal_to not in ("chord", "shaft"):
        raise ValidationError(f"Expected port_force_normal_to in ('chord', 'shaft'), got {port_force_normal_to!r}")
    shaft_normal = port_force_normal_to == "shaft"
    b = L - a
    tau, Y, p0 = _linear_guess(L, EI, a, Fp, shaft_normal, int(n_nodes))
    res = solve_bvp(
        _rhs_factory(a, b, EI, P, Fp, shaft_normal),
        _bc_factory(shaft_normal),
        tau,
        Y,
        p=p0,
        tol=tol,
        bc_tol=tol * 1e-2,
        max_nodes=200000,
    )
    if not res.success:
        raise ElasticaError(f"solve_bvp did not converge for a={a:g} m, F_p={Fp:g} N, P={P:g} N: {res.message}")
    return _solution(res, L, EI, a, Fp, P, shaft_normal)


def _linear_guess(L: float, EI: float, a: float, Fp: float, shaft_normal: bool, n_nodes: int):
    """The initial guess of the BVP: the linear pinned-pinned beam, eq. (5)-(6) of Beasley & Howe, on both
    segments. Returns (tau, Y, p0): the mesh on ``[0, 1]``, the 8 states on it and the parameters
    (the wrist reaction, and with ``shaft_normal`` the tangent angle at the port)."""
    b = L - a
    tau = np.linspace(0.0, 1.0, n_nodes)
    s1, s2 = a * tau, a + b * tau
    k = Fp / (6.0 * EI * L)

    def lin(x):
        step = np.clip(x - a, 0.0, None)
        y = k * (b * x * (L * L - b * b - x * x) + L * step**3)
        yp = k * (b * (L * L - b * b - 3.0 * x * x) + 3.0 * L * step**2)
        m = EI * k * (-6.0 * b * x + 6.0 * L * step)
        return y, yp, m

    y1, yp1, m1 = lin(s1)
    y2, yp2, m2 = lin(s2)
    Y = np.vstack((s1, y1, np.arctan(yp1), m1, s2, y2, np.arctan(yp2), m2))
    Fw0 = Fp * b / L
    p0 = [Fw0, float(np.arctan(lin(np.array([a]))[1][0]))] if shaft_normal else [Fw0]
    return tau, Y, p0


def _solution(res, L: float, EI: float, a: float, Fp: float, P: float, shaft_normal: bool) -> ElasticaSolution:
    """The :class:`ElasticaSolution` of a converged ``solve_bvp`` result: the two segments joined at the
    port, the three forces in equilibrium, the chord and the deflections."""
    b = L - a
    Ym = res.y
    tau_m = res.x
    s = np.concatenate((a * tau_m, a + b * tau_m[1:]))
    x = np.concatenate((Ym[0], Ym[4, 1:]))
    y = np.concatenate((Ym[1], Ym[5, 1:]))
    th = np.concatenate((Ym[2], Ym[6, 1:]))
    Fw = float(res.p[0])
    wrist_force = np.array([P, -Fw])
    if shaft_normal:
        tha = float(res.p[1])
        port_f = Fp * np.array([-np.sin(tha), np.cos(tha)])
    else:
        port_f = np.array([0.0, Fp])
    tip_force = -(wrist_force + port_f)
    chord = float(Ym[4, -1])
    port_pos = np.array([Ym[0, -1], Ym[1, -1]])
    return ElasticaSolution(
        length=L,
        EI=EI,
        port_arclength=a,
        s=s,
        x=x,
        y=y,
        theta=th,
        tip_position=np.array([chord, 0.0]),
        port_position=port_pos,
        wrist_angle=float(Ym[2, 0]),
        tip_angle=float(Ym[6, -1]),
        port_angle=float(Ym[2, -1]),
        wrist_force=wrist_force,
        port_force=port_f,
        tip_force=tip_force,
        chord_length=chord,
        port_deflection=float(port_pos[1]),
        max_deflection=float(np.max(np.abs(y))),
    )


def elastica_measurements(solution: ElasticaSolution, p_wrist_world, R_world_model) -> ElasticaMeasurements:
    """Place an elastica in the world and return what the trackers would see.

    ``p_world = R_world_model @ (x, y, 0) + p_wrist_world``: the chord frame's x-axis goes to
    ``R_world_model[:, 0]`` and its y-axis (the bending direction) to ``R_world_model[:, 1]``.

    Parameters
    ----------
    solution : ElasticaSolution
    p_wrist_world : array-like, shape (3,), m
    R_world_model : array-like, shape (3, 3)
        Proper rotation.

    Returns
    -------
    ElasticaMeasurements
        Wrist position, wrist and tip tangents, tip position and port position, world frame.
    """
    p_w = check_vector(p_wrist_world, "p_wrist_world")
    R = check_rotation_matrix(R_world_model, "R_world_model")

    def pt(v2):
        return p_w + R[:, 0] * v2[0] + R[:, 1] * v2[1]

    def dirn(v2):
        return R[:, 0] * v2[0] + R[:, 1] * v2[1]

    return ElasticaMeasurements(
        p_wrist=p_w,
        wrist_direction=dirn(solution.wrist_direction),
        tip_direction=dirn(solution.tip_direction),
        p_tip=pt(solution.tip_position),
        p_port=pt(solution.port_position),
    )


PAPER_ROD_LENGTH_M = 0.600
"""Beasley & Howe's experimental rod: stainless steel, 600 mm long (section II-F)."""
PAPER_ROD_DIAMETER_M = 2.38e-3
"""... and 2.38 mm in diameter (solid)."""


def flexion_model_error_table(
    length: float = PAPER_ROD_LENGTH_M,
    EI: float | None = None,
    port_fractions=(0.3, 0.4, 0.5, 0.6, 0.7, 0.8),
    deflections_m=(0.001, 0.005, 0.010, 0.015, 0.020),
    corrections=("arclength", "cantilever", "none"),
) -> list[dict]:
    """Tip-position error of :class:`~trocar.instruments.FlexibleShaft` against this elastica.

    For each port arclength ``a = fraction * L`` and target port deflection, the elastica is solved
    with the linear-beam force for that deflection (eq. (25)), placed in the world with a fixed
    rotation, and its exact wrist/tip tangents, tip and port positions are fed to ``fit`` in both
    modes. Errors are ``|tip_position - p_tip_exact|`` (m). The straight-shaft errors: ``p_tip`` mode,
    the straight shaft of length ``L`` pointed at the measured tip; ``p_port`` mode, eq. (4) through
    the port.

    Returns
    -------
    list of dict
        Keys ``port_fraction``, ``deflection_m`` (the elastica's actual ``y(a)``), ``port_force_n``,
        ``straight_p_tip_m``, ``straight_p_port_m``, and ``<correction>_p_tip_m``,
        ``<correction>_p_port_m`` for each correction.
    """
    from trocar.instruments._flexible import STAINLESS_STEEL_YOUNGS_MODULUS_PA, FlexibleShaft, flexural_rigidity

    L = float(length)
    if EI is None:
        EI = flexural_rigidity(STAINLESS_STEEL_YOUNGS_MODULUS_PA, PAPER_ROD_DIAMETER_M)
    shafts = {c: FlexibleShaft(L, EI, length_correction=c) for c in corrections}
    c1, s1, c2, s2 = np.cos(0.4), np.sin(0.4), np.cos(-0.9), np.sin(-0.9)
    R = np.array([[c1, -s1, 0.0], [s1, c1, 0.0], [0.0, 0.0, 1.0]]) @ np.array(
        [[1.0, 0.0, 0.0], [0.0, c2, -s2], [0.0, s2, c2]]
    )
    p_w = np.array([0.05, -0.02, 0.3])
    rows = []
    for frac in port_fractions:
        a = float(frac) * L
        for d in deflections_m:
            F = linear_port_force_for_deflection(L, EI, a, d)
            sol = solve_elastica(L, EI, a, F)
            m = elastica_measurements(sol, p_w, R)
            u = m.p_port - m.p_wrist
            straight_port = m.p_wrist + L * u / np.linalg.norm(u)
            row = {
                "port_fraction": float(frac),
                "deflection_m": sol.port_deflection,
                "port_force_n": F,
                "straight_p_tip_m": abs(L - sol.chord_length),
                "straight_p_port_m": float(np.linalg.norm(straight_port - m.p_tip)),
            }
            for name, shaft in shafts.items():
                for mode in ("p_tip", "p_port"):
                    st = shaft.fit(m.p_wrist, m.wrist_direction, m.tip_direction, **{mode: getattr(m, mode)})
                    row[f"{name}_{mode}_m"] = float(np.linalg.norm(st.tip_position - m.p_tip))
            rows.append(row)
    return rows


def format_error_table(rows: list[dict]) -> str:
    """Markdown table (mm) of :func:`flexion_model_error_table` rows."""
    corrections = [k[: -len("_p_tip_m")] for k in rows[0] if k.endswith("_p_tip_m") and not k.startswith("straight")]
    head = ["a/L", "defl. mm", "F_p N", "straight p_tip", "straight p_port"]
    for c in corrections:
        head += [f"{c} p_tip", f"{c} p_port"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [f"{r['port_fraction']:.1f}", f"{1e3 * r['deflection_m']:.2f}", f"{r['port_force_n']:.3f}"]
        cells += [f"{1e3 * r['straight_p_tip_m']:.4f}", f"{1e3 * r['straight_p_port_m']:.3f}"]
        for c in corrections:
            cells += [f"{1e3 * r[f'{c}_p_tip_m']:.4f}", f"{1e3 * r[f'{c}_p_port_m']:.4f}"]
        lines.append("| " + " | ".join(cells) + " |")
    worst = {}
    for mode in ("p_tip", "p_port"):
        big = [r for r in rows if r["deflection_m"] > 0.005]
        worst[mode] = (
            max(r[f"arclength_{mode}_m"] for r in rows),
            min(r[f"straight_{mode}_m"] / r[f"arclength_{mode}_m"] for r in big) if big else float("nan"),
        )
    lines.append("")
    for mode, (w, ratio) in worst.items():
        lines.append(
            f"default (arclength), {mode}: worst tip error {1e3 * w:.4f} mm; smallest straight/model ratio above 5 "
            f"mm: {ratio:.0f}x"
        )
    return "\n".join(lines)


def main() -> int:  # pragma: no cover - documentation helper
    """Print the flexion-model error table of docs/flexion-model.md (600 mm x 2.38 mm rod, E = 193 GPa)."""
    print(format_error_table(flexion_model_error_table()))
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
