"""The forbidden-region fixtures as time-stepped systems (the contract of :mod:`trocar.system`).

- :class:`ForbiddenRegionSystem`: a fixed wall, ``p_tip_desired_world -> p_tip_adjusted_world`` at the servo
  rate; it calls the pure :meth:`~trocar.control.ForbiddenRegionFixture.apply` (Beasley & Howe II-F).
- :class:`TrackedSurfaceSystem`: the wall beneath a tracked (moving) surface. It *is* the tracked-surface
  fixture: its state (the last good surface, its speed, the mode, the counters) is the block's, and its
  maths are the pure functions of :mod:`trocar.control.tracked_surface` (the tangent-plane fit, the frame's
  checks, the latency prediction, the wall, the optional depth guidance). Its second input is the tracked
  surface patch near the tip (:class:`SurfacePatch`, stamped with its capture time): a patch newer than the
  last one offered updates the surface, then the wall in force at ``t`` is taken (stale -> conservative)
  and the desired tip (guided first, with ``guidance_depth_m``) is projected onto it.

Bad input: a non-finite or malformed desired tip is refused with a ``ValidationError`` naming
``p_tip_desired_world``; a repeated or older patch is not offered again (a NaN-stamped one never is); a
patch with too few finite points, low or non-finite confidence or ``lost`` is a bad frame (the fixture goes
conservative); a patch older than ``max_age_s`` leaves the wall conservative (stale).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trocar._contract import NAN3, LeafSystem, Record, check_rate
from trocar._validation import check_positive, check_unit_vector, check_vector
from trocar.control.forbidden_region import ForbiddenRegionFixture
from trocar.control.tracked_surface import (
    LEAD_MODES,
    frame_rejection,
    guided_tip,
    predicted_shift_m,
    surface_speed_m_s,
    wall_beneath,
)
from trocar.errors import ValidationError
from trocar.geometry import Plane


@dataclass(frozen=True)
class RegionInputs(Record):
    """The desired tip (m, world frame) before the fixture."""

    p_tip_desired_world: np.ndarray


@dataclass(frozen=True)
class SurfacePatch(Record):
    """Tracked surface points near the tip (N x 3, m, world frame) of the frame captured at ``t_capture_s``,
    with the tracker's confidence (ZNCC) and lost flag."""

    t_capture_s: float
    points_world: np.ndarray
    confidence: float
    lost: bool


@dataclass(frozen=True)
class TrackedRegionInputs(Record):
    """The desired tip and the latest tracked surface patch (``None``: no frame yet)."""

    p_tip_desired_world: np.ndarray
    surface: SurfacePatch | None = None


@dataclass(frozen=True)
class RegionOutputs(Record):
    """The desired tip after the fixture (on or above the wall), whether it was projected and by how
    much (m), the wall in use (unit normal toward the allowed side, offset ``n . p = offset_m``) and
    whether it is the conservative one."""

    p_tip_adjusted_world: np.ndarray
    projected: bool
    excess_depth_m: float
    wall_normal_world: np.ndarray
    wall_offset_m: float
    conservative: bool


def _outputs(fixture: ForbiddenRegionFixture, out, conservative: bool) -> RegionOutputs:
    n = fixture.plane.normal
    return RegionOutputs(
        out.p_tip_adjusted_world,
        bool(out.projected),
        float(out.excess_depth_m),
        n,
        float(fixture.plane.offset),
        conservative,
    )


class ForbiddenRegionSystem(LeafSystem):
    """A fixed forbidden-region wall (:class:`~trocar.control.ForbiddenRegionFixture`) as a periodic block.

    Stateless (``reset()`` does nothing). Before its first step the adjusted tip is NaN.

    Parameters
    ----------
    fixture : ForbiddenRegionFixture
    rate_hz : float or None
        The servo rate it runs at (default event-driven: once per desired tip).
    """

    Inputs = RegionInputs
    Outputs = RegionOutputs
    on_nan = "raise"  # a non-finite desired tip: ValidationError naming p_tip_desired_world

    def __init__(self, fixture: ForbiddenRegionFixture, rate_hz: float | None = None):
        if not isinstance(fixture, ForbiddenRegionFixture):
            raise ValidationError(f"Expected fixture a ForbiddenRegionFixture, got {type(fixture).__name__}")
        self.fixture = fixture
        self.rate_hz = check_rate(rate_hz)

    def reset(self) -> None:
        pass

    def initial_output(self) -> RegionOutputs:
        return RegionOutputs(NAN3, False, 0.0, self.fixture.plane.normal, float(self.fixture.plane.offset), False)

    def step(self, t: float, inputs: RegionInputs) -> RegionOutputs:
        return _outputs(self.fixture, self.fixture.apply(inputs.p_tip_desired_world), False)


class TrackedSurfaceSystem(LeafSystem):
    """The forbidden region ``depth_m`` beneath a tracked surface; conservative when the surface is stale or lost.

    The tracked-surface fixture itself (see the module docstring and :mod:`trocar.control.tracked_surface`
    for the maths). Each step: a patch newer than the last one offered is checked
    (:func:`~trocar.control.tracked_surface.frame_rejection`) and, if good, becomes the surface in use (its
    speed along the normal estimated from the previous good one); then the wall in force at ``t`` is taken:
    the last good surface's wall, moved by the latency prediction, or, after a bad frame, before the first
    good one (the prior surface) and whenever the last good surface is older than ``max_age_s``, the
    conservative wall (``conservative_margin_m`` outward, never predicted). The desired tip, held
    ``guidance_depth_m`` beneath the surface first if asked, is projected onto that wall. The wall never
    disappears; :attr:`mode`, :attr:`reason` and the counters report it, and ``conservative`` is an output.

    Parameters
    ----------
    prior_surface_point, prior_outward_normal : array-like (3,), m, world frame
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
        Fewest finite points a frame's patch needs (default 6).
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
        Anticipation of the surface's motion *toward* the instrument (``prediction="linear"`` only), in
        [0, 0.5] s: the wall in use at ``t`` is the shallower of the walls extrapolated to ``t`` and to
        ``t + lead_s``, so a surface rising onto the tip moves the wall ``lead_s`` early (set it to the control
        loop's lag, so the wrist arrives with the tissue) while a receding surface never relaxes the wall early
        (default 0: no anticipation). Physiological-motion compensation predicts over the loop's delay for the
        same reason (Ginhoux et al., IEEE T-RO 21(1), 2005; Yuen et al., IJRR 28(10), 2009).
    lead_mode : {"rising", "both"}
        ``"rising"`` (default): anticipate only motion toward the instrument (the wall never moves deeper ahead
        of time; on average it is shallower than the true wall, the price in reach). ``"both"``: the wall
        extrapolated to ``t + lead_s`` in both directions (pure delay compensation, unbiased, but a receding
        surface lowers the wall before the tissue has gone).
    guidance_depth_m : float or None
        The optional depth guidance (default None: off): the desired tip's component along the wall's normal
        is replaced so that it lies ``guidance_depth_m`` beneath the surface in use (less the margin in
        conservative mode, never above the surface), the lateral components the operator's
        (:func:`~trocar.control.tracked_surface.guided_tip`); the wall applies after it.
    rate_hz : float or None
        The servo rate (default event-driven).
    """

    Inputs = TrackedRegionInputs
    Outputs = RegionOutputs
    on_nan = {"*": "raise", "surface": "fallback"}  # a NaN patch field: never offered, or a bad frame (conservative)
    on_stale = "fallback"  # a patch older than max_age_s: the conservative wall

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
        guidance_depth_m: float | None = None,
        rate_hz: float | None = None,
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
        self.max_surface_speed_m_s = check_positive(max_surface_speed_m_s, "max_surface_speed_m_s")
        self.depth_m = check_positive(depth_m, "depth_m", allow_zero=True)
        self.conservative_margin_m = check_positive(conservative_margin_m, "conservative_margin_m", allow_zero=True)
        if self.conservative_margin_m > self.depth_m:
            raise ValidationError(
                f"Expected conservative_margin_m <= depth_m = {self.depth_m!r}, got {conservative_margin_m!r} (the "
                "wall would rise above the surface)"
            )
        self.max_age_s = check_positive(max_age_s, "max_age_s")
        if not (-1.0 <= float(min_confidence) <= 1.0):
            raise ValidationError(f"Expected min_confidence in [-1, 1], got {min_confidence!r}")
        self.min_confidence = float(min_confidence)
        if int(min_points) != min_points or min_points < 3:
            raise ValidationError(f"Expected min_points an integer >= 3, got {min_points!r}")
        self.min_points = int(min_points)
        self._cos_max_tilt = math.cos(check_positive(max_tilt_rad, "max_tilt_rad"))
        self.max_flatness = check_positive(max_flatness, "max_flatness")
        self._hint = check_unit_vector(prior_outward_normal, "prior_outward_normal")
        self._prior_point = check_vector(prior_surface_point, "prior_surface_point").copy()
        self.guidance_depth_m = (
            None if guidance_depth_m is None else check_positive(guidance_depth_m, "guidance_depth_m", allow_zero=True)
        )
        self.rate_hz = check_rate(rate_hz)
        self._init_state()
        self._initial_wall = self._fixture

    def _init_state(self) -> None:
        """A fresh fixture's state: the prior surface, conservative, no frame yet, the counters at 0."""
        self._surface = (self._prior_point.copy(), self._hint.copy())
        self._velocity = 0.0
        self._t_good = -math.inf
        self._version = 0
        self._have_good = False
        self._bad_latest = True
        self._mode = "conservative"
        self._reason = "no_surface_yet"
        self._n_frames = 0
        self._n_bad_frames = 0
        self._n_steps = 0
        self._n_conservative_steps = 0
        self._t_patch = -math.inf
        self._fixture: ForbiddenRegionFixture | None = None
        self._fixture_key: tuple | None = None
        self._rebuild(conservative=True)

    # ---------------------------------------------------------------------------------------- read-only state
    @property
    def plane(self) -> Plane:
        """The wall in force after the last step (unit normal toward the allowed side)."""
        return self._fixture.plane

    @property
    def mode(self) -> str:
        """``"tracking"`` or ``"conservative"`` (:data:`~trocar.control.tracked_surface.MODES`)."""
        return self._mode

    @property
    def reason(self) -> str:
        """Why the wall is conservative (``"lost"``, ``"low_confidence"``, ``"too_few_points"``, ``"degenerate"``,
        ``"not_planar"``, ``"tilted"``, ``"stale"``, ``"no_surface_yet"``), ``""`` after a good frame."""
        return self._reason

    @property
    def surface(self) -> tuple[np.ndarray, np.ndarray]:
        """The surface in use: (point, outward normal), m, world frame (the last good one, or the prior)."""
        return self._surface[0].copy(), self._surface[1].copy()

    @property
    def effective_depth_m(self) -> float:
        """Depth of the wall in force beneath the surface in use (``depth_m``, less the margin when conservative)."""
        return self.depth_m - (self.conservative_margin_m if self._mode == "conservative" else 0.0)

    @property
    def n_frames(self) -> int:
        """Patches offered (each newer patch once)."""
        return self._n_frames

    @property
    def n_bad_frames(self) -> int:
        """Patches rejected (lost, low confidence, too few points, degenerate, not planar, tilted)."""
        return self._n_bad_frames

    @property
    def n_steps(self) -> int:
        """Steps taken."""
        return self._n_steps

    @property
    def n_conservative_steps(self) -> int:
        """Steps whose wall was the conservative one."""
        return self._n_conservative_steps

    # ---------------------------------------------------------------------------------------- contract
    def reset(self) -> None:
        self._init_state()

    def initial_output(self) -> RegionOutputs:
        plane = self._initial_wall.plane
        return RegionOutputs(NAN3, False, 0.0, plane.normal, float(plane.offset), True)

    def step(self, t: float, inputs: TrackedRegionInputs) -> RegionOutputs:
        patch = inputs.surface
        if patch is not None and float(patch.t_capture_s) > self._t_patch:  # NaN-stamped: never offered
            self._t_patch = float(patch.t_capture_s)
            self._offer(patch)
        fixture = self._wall_at(float(t))
        p = inputs.p_tip_desired_world
        if self.guidance_depth_m is not None:
            margin = self.conservative_margin_m if self._mode == "conservative" else 0.0
            guided_depth_m = max(self.guidance_depth_m - margin, 0.0)
            p = guided_tip(
                check_vector(p, "p_tip_desired_world"), fixture.plane, self.effective_depth_m, guided_depth_m
            )
        return _outputs(fixture, fixture.apply(p), self._mode == "conservative")

    # ---------------------------------------------------------------------------------------- the update
    def _offer(self, patch: SurfacePatch) -> None:
        """The measurement update: a frame checked, a good one the new surface (and its speed)."""
        t = float(patch.t_capture_s)
        self._n_frames += 1
        reason, fit = frame_rejection(
            patch.points_world,
            patch.confidence,
            patch.lost,
            self._hint,
            min_confidence=self.min_confidence,
            min_points=self.min_points,
            max_flatness=self.max_flatness,
            cos_max_tilt=self._cos_max_tilt,
        )
        if fit is not None:
            if self._have_good and t > self._t_good:
                self._velocity = surface_speed_m_s(
                    fit[0], fit[1], self._surface[0], t - self._t_good, self.max_surface_speed_m_s
                )
            self._surface = (fit[0], fit[1])
            self._version += 1
            self._t_good = t
            self._have_good = True
        self._bad_latest = bool(reason)
        if reason:
            self._n_bad_frames += 1
        self._reason = reason
        self._rebuild(conservative=self._conservative_at(t))

    def _conservative_at(self, t: float) -> bool:
        if not self._have_good:
            if self._reason == "":
                self._reason = "no_surface_yet"
            return True
        if self._bad_latest:
            return True
        if t - self._t_good > self.max_age_s:
            self._reason = "stale"
            return True
        return False

    def _rebuild(self, conservative: bool, t: float | None = None) -> None:
        """The wall for the surface in use (predicted to ``t`` when tracking); kept if nothing changed."""
        shift = 0.0
        if self.prediction == "linear" and not conservative and t is not None and self._have_good:
            shift = predicted_shift_m(self._velocity, t - self._t_good, self.max_age_s, self.lead_s, self.lead_mode)
        key = (self._version, conservative, shift)
        if key == self._fixture_key:
            return
        q, n = self._surface
        depth = self.depth_m - (self.conservative_margin_m if conservative else 0.0)
        self._fixture = wall_beneath(q, n, depth, shift)
        self._fixture_key = key
        self._mode = "conservative" if conservative else "tracking"

    def _wall_at(self, t: float) -> ForbiddenRegionFixture:
        """The wall in force at ``t`` (s): the surface's age checked, the prediction applied; counted."""
        self._rebuild(conservative=self._conservative_at(t), t=t)
        self._n_steps += 1
        if self._mode == "conservative":
            self._n_conservative_steps += 1
        return self._fixture
