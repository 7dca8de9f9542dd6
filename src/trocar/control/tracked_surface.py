"""The maths of the forbidden region beneath a tracked (moving) tissue surface: pure functions.

Beasley & Howe (II-F) put the wall a fixed 6 mm beneath a fixed silicone surface; here the surface comes
from a stereo surface tracker (Hager et al. IV-B) and moves (respiration). Each new frame, the tracked
surface points near the instrument tip are fitted by their local tangent plane (least squares, SVD,
:func:`fit_tangent_plane`), the plane is oriented outward, and the wall is that plane moved ``depth_m``
inward (:func:`wall_beneath`):

    n = outward unit normal of the fitted plane,  q = centroid of the points,
    wall = Plane.from_point_normal(q - depth_m n, n)

and desired tips beyond it are projected onto it by :class:`~trocar.control.forbidden_region.ForbiddenRegionFixture`
(the same object as the fixed-plane case: ``apply(p)``).

**Conservative mode.** A frame is *bad* (:func:`frame_rejection`) when the tracker reports it lost, its
confidence is below ``min_confidence``, it has fewer than ``min_points`` finite points, the points are
degenerate (rank < 2 or the plane's smallest singular value is not well below the others), or its normal
points more than ``max_tilt_rad`` away from the expected outward direction. After a bad frame, and whenever
the last good surface is older than ``max_age_s``, the fixture keeps the **last good surface** with the wall
moved ``conservative_margin_m`` outward (the forbidden region widened: the wall only ``depth_m - margin``
below the stale surface, never above the stale surface itself). Before any good frame it uses the prior
surface (e.g. the registered nominal tissue plane) in the same conservative mode.

**Latency prediction** (:func:`surface_speed_m_s`, :func:`predicted_shift_m`): the wall's offset along its
normal is extrapolated from the last two good frames, and anticipates a surface rising toward the
instrument by the loop's lag. **Depth guidance** (:func:`guided_tip`): the command held a fixed depth
beneath the surface in use, before the wall.

The state (the last good surface, its speed, the mode, the counters) and the order of these calls are the
block's: :class:`~trocar.control.TrackedSurfaceSystem` is the tracked-surface fixture on a diagram.
"""

from __future__ import annotations

import math

import numpy as np

from trocar.control.forbidden_region import ForbiddenRegionFixture
from trocar.geometry import Plane

__all__ = [
    "fit_tangent_plane",
    "frame_rejection",
    "surface_speed_m_s",
    "predicted_shift_m",
    "wall_beneath",
    "guided_tip",
    "MODES",
    "LEAD_MODES",
]

#: The tracked fixture's modes: the wall beneath the latest good surface, or the widened one.
MODES = ("tracking", "conservative")
#: What the anticipation ``lead_s`` extrapolates: only a surface rising toward the tip, or both ways.
LEAD_MODES = ("rising", "both")


def fit_tangent_plane(points, outward_hint) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Least-squares plane through (N, 3) points: ``(centroid, outward unit normal, flatness)`` or None.

    ``flatness = s_3 / s_2`` of the centred points' singular values (0 for exactly planar points);
    None when fewer than 3 finite points or the points are (nearly) collinear (``s_2 <= 1e-9 s_1``).
    The normal is oriented so that ``n . outward_hint > 0``.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    if p.shape[0] < 3:
        return None
    c = p.mean(axis=0)
    _, s, vt = np.linalg.svd(p - c, full_matrices=False)
    if s.size < 3 or not s[0] > 0 or s[1] <= 1e-9 * s[0]:
        return None
    n = vt[2]
    if float(n @ np.asarray(outward_hint, dtype=np.float64)) < 0:
        n = -n
    return c, n, float(s[2] / s[1])


def frame_rejection(
    points_world,
    confidence: float,
    lost: bool,
    outward_hint: np.ndarray,
    *,
    min_confidence: float,
    min_points: int,
    max_flatness: float,
    cos_max_tilt: float,
) -> tuple[str, tuple[np.ndarray, np.ndarray, float] | None]:
    """Why a frame's surface points (N, 3, m, world) are bad, or its tangent plane: ``(reason, fit)``.

    ``reason`` is ``""`` for a good frame (``fit`` is then :func:`fit_tangent_plane`'s result) or one of
    ``"lost"``, ``"low_confidence"`` (below ``min_confidence``, or not finite), ``"too_few_points"`` (fewer
    than ``min_points`` finite points), ``"degenerate"``, ``"not_planar"`` (flatness above ``max_flatness``),
    ``"tilted"`` (normal farther than ``acos(cos_max_tilt)`` from ``outward_hint``); ``fit`` is then None.
    """
    if lost:
        return "lost", None
    if not (math.isfinite(float(confidence)) and float(confidence) >= min_confidence):
        return "low_confidence", None
    pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
    if int(np.sum(np.all(np.isfinite(pts), axis=1))) < min_points:
        return "too_few_points", None
    fit = fit_tangent_plane(pts, outward_hint)
    if fit is None:
        return "degenerate", None
    if fit[2] > max_flatness:
        return "not_planar", None
    if float(fit[1] @ outward_hint) < cos_max_tilt:
        return "tilted", None
    return "", fit


def surface_speed_m_s(
    centroid_world: np.ndarray,
    normal_world: np.ndarray,
    previous_point_world: np.ndarray,
    dt_s: float,
    max_speed_m_s: float,
) -> float:
    """Speed of the surface along its new outward normal (m/s, > 0 outward) between two good frames ``dt_s``
    apart, ``n_k . (q_k - q_{k-1}) / dt`` (the previous point projected on the current normal), limited to
    ``+-max_speed_m_s``."""
    v = float(normal_world @ (centroid_world - previous_point_world)) / dt_s
    return max(-max_speed_m_s, min(max_speed_m_s, v))


def predicted_shift_m(velocity_m_s: float, age_s: float, max_age_s: float, lead_s: float, lead_mode: str) -> float:
    """How far (m, along the outward normal) the wall in force moves from the last good surface's.

    The latency compensation ``v * min(max(age, 0), max_age_s)`` (the surface extrapolated to now over at most
    ``max_age_s``), plus the anticipation ``v * lead_s``: only when the surface rises toward the instrument
    (``lead_mode="rising"``: the wall never moves deeper ahead of time) or both ways (``"both"``).
    """
    shift = velocity_m_s * min(max(age_s, 0.0), max_age_s)
    ahead = velocity_m_s * lead_s
    return shift + (max(0.0, ahead) if lead_mode == "rising" else ahead)  # rising toward the tip: move the wall early


def wall_beneath(
    surface_point_world: np.ndarray, normal_out_world: np.ndarray, depth_m: float, shift_m: float
) -> ForbiddenRegionFixture:
    """The wall ``depth_m`` beneath the surface through ``surface_point_world`` (outward unit normal
    ``normal_out_world``) moved ``shift_m`` outward: ``Plane.from_point_normal(q + shift n - depth n, n)``."""
    q = surface_point_world + shift_m * normal_out_world
    return ForbiddenRegionFixture(Plane.from_point_normal(q - depth_m * normal_out_world, normal_out_world))


def guided_tip(p_tip_desired_world: np.ndarray, wall: Plane, wall_depth_m: float, guided_depth_m: float) -> np.ndarray:
    """The desired tip (m, world) held ``guided_depth_m`` beneath the surface the ``wall`` lies ``wall_depth_m``
    beneath: its component along the wall's normal replaced (the guided plane is the wall moved
    ``wall_depth_m - guided_depth_m`` outward), the lateral components the operator's. Apply the wall after it.
    """
    target = float(wall.offset) + wall_depth_m - guided_depth_m  # offset of the guided plane along n
    n = wall.normal
    return p_tip_desired_world - (float(p_tip_desired_world @ n) - target) * n
