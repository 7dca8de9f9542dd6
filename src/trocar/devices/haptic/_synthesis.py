"""Link-length synthesis, eq. (18), with an explicit collision model of the gimbal arms.

The paper does not print its collision model (Fig. 3 is missing from the text). We use this
one (``docs/haptic.md``, "Design synthesis"):

- Each gimbal arm is a rectangular U-yoke of square bar (width ``w``) lying in the plane that
  contains its pivot axis and the tool shaft. The pitch arm pivots about the base x axis at
  ``x = +-l1`` (half-span ``l1``) and its slotted cross-bar is at height ``l2`` along the home
  shaft direction; the yaw arm, pivoting about the base y axis, has half-span ``l3`` and
  cross-bar height ``l4`` and sits on the other side of the gimbal centre, so the two arms
  never meet.
- The shaft makes the in-plane angle ``alpha`` (pitch arm, eq. (6)) or
  ``beta = atan2(s1 c2, c1)`` (yaw arm) with the arm's axis of symmetry.
- The central carriage (links 3 and 4: roll bearing and linear bushing) is a cylinder of radius
  ``R_c`` and half-length ``h_c`` about the shaft; with roll it sweeps that whole cylinder.

Constraints (``margin >= 0`` means satisfied), for each arm (``a`` half-span, ``b`` height,
``phi`` the largest in-plane angle over the workspace):

1. ``bar_clears_carriage``: ``b - w/2 - c >= max_{|t|<=phi} (h_c cos t + R_c sin t)``
2. ``legs_clear_carriage``: ``a - w/2 - c >= max_{|t|<=phi} (h_c sin t + R_c cos t)``
3. ``slot_within_legs``: ``a - w/2 - c >= (b + w/2) tan(phi) + r_s / cos(phi)`` (the shaft, of
   radius ``r_s``, reaches the slot end on the far face of the cross-bar)
4. ``stroke`` (shaft): ``l5 - l2 - l4 >= stroke``: the shaft must pass through both slotted
   cross-bars over the whole insertion stroke (tip side ``l >= l4``, handle side ``l5 - l >= l2``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from trocar._validation import check_array, check_positive
from trocar.devices.haptic._kinematics import LinkLengths
from trocar.devices.haptic._workspace import TABLE1_WORKSPACE, DesiredWorkspace
from trocar.errors import ValidationError

#: Table 2, initial column: l1 = l3 = 141 mm, l2 = l4 = 63 mm, l5 = 300 mm (the ``l_i^*`` of eq. (18)).
INITIAL_LINK_LENGTHS = LinkLengths(0.141, 0.063, 0.141, 0.063, 0.300)

_NAMES = ("l1", "l2", "l3", "l4", "l5")


@dataclass(frozen=True)
class CollisionModel:
    """Dimensions of the parts the gimbal arms must clear (assumptions, see module docstring).

    Attributes
    ----------
    carriage_radius_m : float
        ``R_c``: 20 mm, a housing around 21 mm-OD linear ball bushings for a 12 mm shaft.
    carriage_half_length_m : float
        ``h_c``: 30 mm, two 30 mm bushings back to back (60 mm) centred on the gimbal.
    bar_width_m : float
        ``w``: 10 mm square aluminium bar for the yokes.
    clearance_m : float
        ``c``: 2 mm running clearance.
    shaft_radius_m : float
        ``r_s``: 6 mm (12 mm tool shaft).
    """

    carriage_radius_m: float = 0.020
    carriage_half_length_m: float = 0.030
    bar_width_m: float = 0.010
    clearance_m: float = 0.002
    shaft_radius_m: float = 0.006

    def __post_init__(self):
        for name in ("carriage_radius_m", "carriage_half_length_m", "bar_width_m", "shaft_radius_m"):
            check_positive(getattr(self, name), name)
        check_positive(self.clearance_m, "clearance_m", allow_zero=True)


def _env_max(h, R, phi, along: bool):
    """``max_{0<=t<=phi} (h cos t + R sin t)`` (along) or ``(h sin t + R cos t)`` (across)."""
    amp = np.hypot(h, R)
    if along:
        t_star = np.arctan2(R, h)
        return amp if t_star <= phi else h * np.cos(phi) + R * np.sin(phi)
    t_star = np.arctan2(h, R)
    return amp if t_star <= phi else h * np.sin(phi) + R * np.cos(phi)


def _in_plane_angles(workspace: DesiredWorkspace, step_deg: float = 1.0) -> tuple[float, float]:
    """Largest shaft angle in the pitch-arm plane (alpha) and yaw-arm plane (beta) over the workspace grid."""
    Q1, Q2 = workspace.grid(step_deg)
    inside = workspace.contains(Q1, Q2)
    c1, s1, c2, s2 = np.cos(Q1), np.sin(Q1), np.cos(Q2), np.sin(Q2)
    alpha = np.abs(np.arctan2(c1 * s2, c2))[inside]
    beta = np.abs(np.arctan2(s1 * c2, c1))[inside]
    return float(alpha.max()), float(beta.max())


def design_margins(
    lengths, model: CollisionModel = CollisionModel(), workspace: DesiredWorkspace = TABLE1_WORKSPACE
) -> dict[str, float]:
    """Constraint margins, m (>= 0 satisfied), in closed form.

    Keys ``"<arm>.<constraint>"`` with arm ``pitch`` (l1, l2) or ``yaw`` (l3, l4), plus ``"shaft.stroke"``.
    """
    L = _as_lengths(lengths)
    phi_p, phi_y = _in_plane_angles(workspace)
    w, c, h, R, rs = (
        model.bar_width_m,
        model.clearance_m,
        model.carriage_half_length_m,
        model.carriage_radius_m,
        model.shaft_radius_m,
    )
    out = {}
    for arm, a, b, phi in (("pitch", L[0], L[1], phi_p), ("yaw", L[2], L[3], phi_y)):
        out[f"{arm}.bar_clears_carriage"] = b - w / 2 - c - _env_max(h, R, phi, along=True)
        out[f"{arm}.legs_clear_carriage"] = a - w / 2 - c - _env_max(h, R, phi, along=False)
        out[f"{arm}.slot_within_legs"] = a - w / 2 - c - ((b + w / 2) * np.tan(phi) + rs / np.cos(phi))
    out["shaft.stroke"] = L[4] - L[1] - L[3] - workspace.insertion_stroke_m
    return {k: float(v) for k, v in out.items()}


def sampled_design_margins(
    lengths,
    model: CollisionModel = CollisionModel(),
    workspace: DesiredWorkspace = TABLE1_WORKSPACE,
    step_deg: float = 1.0,
    n_roll: int = 72,
) -> dict[str, float]:
    """The same margins found by sweeping the workspace grid (pitch, yaw at ``step_deg``; roll
    at ``n_roll`` angles) and the carriage's corner points: the "observe the resulting
    workspace" check of Sec. 2.3, used to verify :func:`design_margins`."""
    L = _as_lengths(lengths)
    Q1, Q2 = workspace.grid(step_deg)
    inside = workspace.contains(Q1, Q2)
    c1, s1, c2, s2 = np.cos(Q1), np.sin(Q1), np.cos(Q2), np.sin(Q2)
    angles = {"pitch": np.arctan2(c1 * s2, c2)[inside], "yaw": np.arctan2(s1 * c2, c1)[inside]}
    w, c, h, R, rs = (
        model.bar_width_m,
        model.clearance_m,
        model.carriage_half_length_m,
        model.carriage_radius_m,
        model.shaft_radius_m,
    )
    # Carriage surface points in the shaft frame: the rim circles at +-h, rolled around the shaft.
    th = np.linspace(0.0, 2 * np.pi, n_roll, endpoint=False)
    pts = np.concatenate([np.stack([R * np.cos(th), R * np.sin(th), np.full_like(th, z)], 1) for z in (-h, h)])
    out = {}
    for arm, a, b in (("pitch", L[0], L[1]), ("yaw", L[2], L[3])):
        t = angles[arm][:, None]
        # In the arm plane (u across, z along the yoke axis); out-of-plane coordinate irrelevant.
        u = np.cos(t) * pts[None, :, 0] + np.sin(t) * pts[None, :, 2]
        z = -np.sin(t) * pts[None, :, 0] + np.cos(t) * pts[None, :, 2]
        out[f"{arm}.bar_clears_carriage"] = float((b - w / 2 - c - np.abs(z)).min())
        out[f"{arm}.legs_clear_carriage"] = float((a - w / 2 - c - np.abs(u)).min())
        tt = np.abs(angles[arm])
        out[f"{arm}.slot_within_legs"] = float((a - w / 2 - c - ((b + w / 2) * np.tan(tt) + rs / np.cos(tt))).min())
    out["shaft.stroke"] = float(L[4] - L[1] - L[3] - workspace.insertion_stroke_m)
    return out


def _as_lengths(lengths) -> np.ndarray:
    if isinstance(lengths, LinkLengths):
        return lengths.as_array()
    arr = check_array(lengths, "lengths", (5,))
    if np.any(arr <= 0):
        raise ValidationError(f"Expected all link lengths > 0 m, got {arr}")
    return arr


def synthesis_cost(
    lengths,
    model: CollisionModel = CollisionModel(),
    workspace: DesiredWorkspace = TABLE1_WORKSPACE,
    weights=(1.0, 1.0, 1.0, 1.0, 1.0),
    initial: LinkLengths = INITIAL_LINK_LENGTHS,
    tol: float = 1e-9,
) -> float:
    """Eq. (18): ``sum_i w_i l_i / l_i^*`` if the collision-free workspace is covered, else ``inf``."""
    L = _as_lengths(lengths)
    margins = design_margins(L, model, workspace)
    if min(margins.values()) < -tol:
        return float("inf")
    wts = check_array(weights, "weights", (5,))
    return float(np.sum(wts * L / initial.as_array()))


@dataclass(frozen=True)
class SynthesisResult:
    """Outcome of :func:`synthesize`.

    Attributes
    ----------
    lengths : LinkLengths
        Optimal lengths (or the best infeasible point when ``feasible`` is False).
    cost : float
        Eq. (18) at ``lengths`` (inf if infeasible).
    feasible : bool
    deciding : dict
        For each length, the constraint(s) active at the optimum that fix it.
    binding : str
        The most violated constraint when infeasible (else the tightest one).
    margins : dict
    message : str
    """

    lengths: LinkLengths
    cost: float
    feasible: bool
    deciding: dict
    binding: str
    margins: dict
    message: str = ""


_DEPENDS = {
    "pitch.bar_clears_carriage": ("l2",),
    "pitch.legs_clear_carriage": ("l1",),
    "pitch.slot_within_legs": ("l1", "l2"),
    "yaw.bar_clears_carriage": ("l4",),
    "yaw.legs_clear_carriage": ("l3",),
    "yaw.slot_within_legs": ("l3", "l4"),
    "shaft.stroke": ("l5", "l2", "l4"),
}


def synthesize(
    model: CollisionModel = CollisionModel(),
    workspace: DesiredWorkspace = TABLE1_WORKSPACE,
    weights=(1.0, 1.0, 1.0, 1.0, 1.0),
    initial: LinkLengths = INITIAL_LINK_LENGTHS,
    bounds_m: tuple[float, float] = (0.005, 1.0),
    active_tol_m: float = 1e-6,
) -> SynthesisResult:
    """Minimise eq. (18) with scipy (SLSQP on the finite branch, constraints as inequalities).

    The finite branch of eq. (18) is linear and the constraints are the margins of
    :func:`design_margins`, so SLSQP from the initial lengths finds the minimum; the result is
    then re-checked with the infinite branch of eq. (18). Lengths are bounded by ``bounds_m``:
    when no design inside the bounds is collision free the result says which constraint binds.
    """
    wts = check_array(weights, "weights", (5,))
    x_star = initial.as_array()
    keys = list(design_margins(x_star, model, workspace).keys())

    def cons_fun(x):
        m = design_margins(x * x_star, model, workspace)
        return np.array([m[k] for k in keys]) / 1e-3  # in mm, well scaled

    res = minimize(
        lambda x: float(np.sum(wts * x)),
        np.ones(5),
        jac=lambda x: wts,
        method="SLSQP",
        bounds=[(bounds_m[0] / s, bounds_m[1] / s) for s in x_star],
        constraints=[{"type": "ineq", "fun": cons_fun}],
        options={"ftol": 1e-12, "maxiter": 200},
    )
    x = np.clip(res.x, [bounds_m[0] / s for s in x_star], [bounds_m[1] / s for s in x_star]) * x_star
    margins = design_margins(x, model, workspace)
    feasible = min(margins.values()) >= -1e-7
    if feasible:
        # Nudge onto the feasible side of round-off before evaluating the infinite branch.
        cost = synthesis_cost(x, model, workspace, wts, initial, tol=1e-7)
    else:
        cost = float("inf")
    binding = min(margins, key=margins.get)
    deciding = {n: [] for n in _NAMES}
    for k, v in margins.items():
        if abs(v) <= active_tol_m or v < 0:
            for n in _DEPENDS[k]:
                # a constraint "decides" the length it lower-bounds most directly
                if k.endswith("stroke") and n != "l5":
                    continue
                if k.endswith("slot_within_legs") and n in ("l2", "l4"):
                    continue
                deciding[n].append(k)
    msg = (
        res.message
        if feasible
        else f"no collision-free design inside bounds {bounds_m} m; binding constraint: {binding} "
        f"(margin {margins[binding] * 1e3:.2f} mm)"
    )
    return SynthesisResult(LinkLengths.from_array(x), cost, bool(feasible), deciding, binding, margins, str(msg))


def binding_constraint(
    lengths, model: CollisionModel = CollisionModel(), workspace: DesiredWorkspace = TABLE1_WORKSPACE
) -> tuple[str, float]:
    """The tightest constraint of a design and its margin, m (negative: violated, eq. (18) is inf)."""
    margins = design_margins(lengths, model, workspace)
    name = min(margins, key=margins.get)
    return name, margins[name]
