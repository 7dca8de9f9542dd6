"""A forbidden region that follows a tracked (moving) tissue surface, with a conservative mode.

Beasley & Howe (II-F) put the wall a fixed 6 mm beneath a fixed silicone surface; here the surface comes
from a stereo surface tracker (Hager et al. IV-B) and moves (respiration). Each new frame, the tracked
surface points near the instrument tip are fitted by their local tangent plane (least squares, SVD), the
plane is oriented outward, and the wall is that plane moved ``depth_m`` inward:

    n = outward unit normal of the fitted plane,  q = centroid of the points,
    wall = Plane.from_point_normal(q - depth_m n, n)

and desired tips beyond it are projected onto it by :class:`~trocar.control.forbidden_region.ForbiddenRegionFixture`
(the same object as the fixed-plane case: ``apply(p)``).

**Conservative mode.** A frame is *bad* when the tracker reports it lost, its confidence is below
``min_confidence``, it has fewer than ``min_points`` finite points, the points are degenerate (rank < 2
or the plane's smallest singular value is not well below the others), or its normal points more than
``max_tilt_rad`` away from the expected outward direction. After a bad frame, and whenever the last good
surface is older than ``max_age_s``, the fixture keeps the **last good surface** with the wall moved
``conservative_margin_m`` outward (the forbidden region widened: the wall only ``depth_m - margin`` below
the stale surface, never above the stale surface itself). Before any good frame it uses the ``prior``
surface (e.g. the registered nominal tissue plane) in the same conservative mode. The fixture therefore
never disappears; :attr:`mode` and the counters report it. Pure: time is an argument.
"""

from __future__ import annotations

import math

import numpy as np

from trocar._validation import check_positive, check_unit_vector, check_vector
from trocar.control.forbidden_region import FixtureOutput, ForbiddenRegionFixture
from trocar.errors import ValidationError
from trocar.geometry import Plane

__all__ = ["fit_tangent_plane", "TrackedSurfaceFixture", "TrackedDepthGuidance", "MODES", "LEAD_MODES"]

MODES = ("tracking", "conservative")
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


class TrackedSurfaceFixture:
    """Forbidden region ``depth_m`` beneath a tracked surface; conservative when the surface is stale or lost.

    Not a component, and it has no ``step`` of its own: it is the tracked surface's estimate (the last good
    surface, its speed, the mode and the counters, which the image-guided log and ``trocar live`` read), updated
    by two explicit calls of the one block that puts it on a diagram, :class:`~trocar.control.TrackedSurfaceSystem`:
    a frame's measurement update (:meth:`update_surface`) and the wall in force at an instant (:meth:`wall_at`),
    whose :meth:`~ForbiddenRegionFixture.apply` is a pure map. Kept a separate object rather than merged into the
    block because :class:`TrackedDepthGuidance` and the image-guided bench's guided block read the same estimate.

    Parameters
    ----------
    prior_surface_point, prior_outward_normal : array-like (3,)
        A surface to use before the first good frame (conservative mode), and the expected outward
        direction (orients fitted normals).
    depth_m : float
        Wall depth beneath the surface (6 mm, II-F).
    conservative_margin_m : float
        How far the wall moves outward in conservative mode (default 5 mm: the peak-to-peak motion of the
        breathing model, 5.1 mm; assumption). Must be <= ``depth_m``.
    max_age_s : float
        A last good surface older than this is stale (default 0.1 s: three 30 Hz frames).
    min_confidence : float
        Tracker confidence (ZNCC) below this makes a frame bad (default 0.7).
    min_points : int
    max_tilt_rad : float
        Fitted normals farther than this from ``prior_outward_normal`` are rejected (default 30 deg).
    max_flatness : float
        ``s_3 / s_2`` above this (points not on a plane at the patch scale) rejects the frame (0.3).
    prediction : {"none", "linear"}
        ``"linear"`` compensates the tracker's latency: the wall's offset along its normal is extrapolated
        from the last two good frames, ``o(t) = o_k + (o_k - o'_{k-1}) / (t_k - t_{k-1}) (t - t_k)``
        (``o'_{k-1}`` = the previous centroid projected on the current normal), over at most ``max_age_s``;
        the velocity is limited to ``max_surface_speed_m_s``. Conservative mode never extrapolates.
    max_surface_speed_m_s : float
        Bound of the extrapolated surface speed (default 0.05 m/s, about 3x the breathing model's peak).
    lead_s : float
        Anticipation of the surface's motion *toward* the instrument (``prediction="linear"`` only): the
        wall in use at ``t`` is the shallower of the walls extrapolated to ``t`` and to ``t + lead_s``, so a
        surface rising onto the tip moves the wall ``lead_s`` early (set it to the control loop's lag, so
        the wrist arrives with the tissue) while a receding surface never relaxes the wall early
        (default 0: no anticipation). Physiological-motion compensation predicts over the loop's delay
        for the same reason (Ginhoux et al., IEEE T-RO 21(1), 2005; Yuen et al., IJRR 28(10), 2009).
    lead_mode : {"rising", "both"}
        ``"rising"`` (default): anticipate only motion toward the instrument (the wall never moves deeper ahead
        of time; on average it is shallower than the true wall, the price in reach). ``"both"``: the wall
        extrapolated to ``t + lead_s`` in both directions (pure delay compensation, unbiased, but a receding
        surface lowers the wall before the tissue has gone).
    """

    def __init__(
        self,
        prior_surface_point,
        prior_outward_normal,
        *,
        depth_m: float = 0.006,
        conservative_margin_m: float = 0.005,
        max_age_s: float = 0.1,
        min_confidence: float = 0.7,
        min_points: int = 6,
        max_tilt_rad: float = math.radians(30.0),
        max_flatness: float = 0.3,
        prediction: str = "none",
        max_surface_speed_m_s: float = 0.05,
        lead_s: float = 0.0,
        lead_mode: str = "rising",
    ):
        if prediction not in ("none", "linear"):
            raise ValidationError(f"Expected prediction in ('none', 'linear'), got {prediction!r}")
        self.prediction = prediction
        self.lead_s = check_positive(lead_s, "lead_s", allow_zero=True)
        if lead_mode not in LEAD_MODES:
            raise ValidationError(f"Expected lead_mode in {LEAD_MODES}, got {lead_mode!r}")
        self.lead_mode = lead_mode
        if self.lead_s > 0.5:
            raise ValidationError(f"Expected lead_s in [0, 0.5] s, got {lead_s!r}")
        self.max_speed = check_positive(max_surface_speed_m_s, "max_surface_speed_m_s")
        self._velocity = 0.0
        self._prev_good: tuple | None = None
        self.depth_m = check_positive(depth_m, "depth_m", allow_zero=True)
        self.margin_m = check_positive(conservative_margin_m, "conservative_margin_m", allow_zero=True)
        if self.margin_m > self.depth_m:
            raise ValidationError(
                f"Expected conservative_margin_m <= depth_m = {self.depth_m!r}, got {conservative_margin_m!r} (the wall would rise above the surface)"
            )
        self.max_age_s = check_positive(max_age_s, "max_age_s")
        if not (-1.0 <= float(min_confidence) <= 1.0):
            raise ValidationError(f"Expected min_confidence in [-1, 1], got {min_confidence!r}")
        self.min_confidence = float(min_confidence)
        if int(min_points) != min_points or min_points < 3:
            raise ValidationError(f"Expected min_points an integer >= 3, got {min_points!r}")
        self.min_points = int(min_points)
        self.cos_tilt = math.cos(check_positive(max_tilt_rad, "max_tilt_rad"))
        self.max_flatness = check_positive(max_flatness, "max_flatness")
        self.hint = check_unit_vector(prior_outward_normal, "prior_outward_normal")
        self._surface = (check_vector(prior_surface_point, "prior_surface_point").copy(), self.hint.copy())
        self._t_good = -math.inf
        self._version = 0
        self._have_good = False
        self._bad_latest = True
        self.mode = "conservative"
        self.reason = "no_surface_yet"
        self.n_frames = 0
        self.n_bad_frames = 0
        self.n_conservative_steps = 0
        self.n_steps = 0
        self._fixture = None
        self._fixture_key = None
        self._rebuild(conservative=True)

    # -------------------------------------------------------------------------------------------- state
    @property
    def surface(self) -> tuple[np.ndarray, np.ndarray]:
        """The surface in use: (point, outward normal) (the last good one, or the prior)."""
        return self._surface[0].copy(), self._surface[1].copy()

    @property
    def fixture(self) -> ForbiddenRegionFixture:
        """The current wall as a :class:`ForbiddenRegionFixture` (never None)."""
        return self._fixture

    @property
    def wall(self) -> Plane:
        return self._fixture.plane

    def _rebuild(self, conservative: bool, t: float | None = None) -> None:
        shift = 0.0
        if self.prediction == "linear" and not conservative and t is not None and self._have_good:
            shift = self._velocity * min(max(t - self._t_good, 0.0), self.max_age_s)
            ahead = self._velocity * self.lead_s
            shift += (
                max(0.0, ahead) if self.lead_mode == "rising" else ahead
            )  # rising toward the tip: move the wall early
        key = (self._version, conservative, shift)
        if key == self._fixture_key:
            return
        q, n = self._surface
        q = q + shift * n
        depth = self.depth_m - (self.margin_m if conservative else 0.0)
        self._fixture = ForbiddenRegionFixture(Plane.from_point_normal(q - depth * n, n))
        self._fixture_key = key
        self.mode = "conservative" if conservative else "tracking"

    def update_surface(self, t_s: float, points_world, *, confidence: float = 1.0, lost: bool = False) -> bool:
        """Offer a new frame's surface points (N, 3) near the tip (world, m); return whether it was good."""
        t = float(t_s)
        self.n_frames += 1
        reason = ""
        if lost:
            reason = "lost"
        elif not (math.isfinite(float(confidence)) and float(confidence) >= self.min_confidence):
            reason = "low_confidence"
        else:
            pts = np.asarray(points_world, dtype=np.float64).reshape(-1, 3)
            if int(np.sum(np.all(np.isfinite(pts), axis=1))) < self.min_points:
                reason = "too_few_points"
            else:
                fit = fit_tangent_plane(pts, self.hint)
                if fit is None:
                    reason = "degenerate"
                elif fit[2] > self.max_flatness:
                    reason = "not_planar"
                elif float(fit[1] @ self.hint) < self.cos_tilt:
                    reason = "tilted"
                else:
                    if self._have_good and t > self._t_good:
                        dt = t - self._t_good
                        v = float(fit[1] @ (fit[0] - self._surface[0])) / dt
                        self._velocity = max(-self.max_speed, min(self.max_speed, v))
                    self._surface = (fit[0], fit[1])
                    self._version += 1
                    self._t_good = t
                    self._have_good = True
        self._bad_latest = bool(reason)
        if reason:
            self.n_bad_frames += 1
            self.reason = reason
        else:
            self.reason = ""
        self._rebuild(conservative=self._conservative_at(t))
        return not reason

    def _conservative_at(self, t: float) -> bool:
        if not self._have_good:
            if self.reason == "":
                self.reason = "no_surface_yet"
            return True
        if self._bad_latest:
            return True
        if t - self._t_good > self.max_age_s:
            self.reason = "stale"
            return True
        return False

    # -------------------------------------------------------------------------------------------- fixture
    def apply(self, p_tip_desired_world) -> FixtureOutput:
        """Project a desired tip beyond the current wall onto it (as :meth:`ForbiddenRegionFixture.apply`)."""
        return self._fixture.apply(p_tip_desired_world)

    def wall_at(self, t_s: float) -> ForbiddenRegionFixture:
        """The wall in force at ``t_s`` (s): the surface's age checked (stale -> conservative), the latency
        prediction applied; counted in :attr:`n_steps` (and :attr:`n_conservative_steps`). Its block calls it
        once per step, then :meth:`ForbiddenRegionFixture.apply` on the desired tip."""
        t = float(t_s)
        self._rebuild(conservative=self._conservative_at(t), t=t)
        self.n_steps += 1
        if self.mode == "conservative":
            self.n_conservative_steps += 1
        return self._fixture

    def depth_beyond(self, p_world) -> float:
        return self._fixture.depth_beyond(p_world)

    @property
    def effective_depth_m(self) -> float:
        """Depth of the current wall beneath the surface in use (``depth_m``, less the margin when conservative)."""
        return self.depth_m - (self.margin_m if self.mode == "conservative" else 0.0)


class TrackedDepthGuidance:
    """Optional guidance fixture: keep the desired tip ``depth_m`` beneath the tracked surface.

    The command's component along the surface normal is replaced so that it lies on the plane ``depth_m``
    beneath the surface the :class:`TrackedSurfaceFixture` currently uses (its wall is ``effective_depth_m``
    beneath that surface, so the guided plane is the wall moved ``effective_depth_m - depth_m`` outward);
    the lateral components are the operator's. In conservative mode the guided depth shrinks by the same
    margin (never above the surface). Apply the forbidden region after it. Pure.
    """

    def __init__(self, tracked: TrackedSurfaceFixture, depth_m: float):
        if not isinstance(tracked, TrackedSurfaceFixture):
            raise ValidationError(f"Expected tracked to be a TrackedSurfaceFixture, got {type(tracked).__name__}")
        self.tracked = tracked
        self.depth_m = check_positive(depth_m, "depth_m", allow_zero=True)

    def apply(self, p_tip_desired_world) -> np.ndarray:
        p = check_vector(p_tip_desired_world, "p_tip_desired_world")
        wall = self.tracked.wall
        margin = self.tracked.margin_m if self.tracked.mode == "conservative" else 0.0
        depth = max(self.depth_m - margin, 0.0)
        target = float(wall.offset) + self.tracked.effective_depth_m - depth  # offset of the guided plane along n
        n = wall.normal
        return p - (float(p @ n) - target) * n
