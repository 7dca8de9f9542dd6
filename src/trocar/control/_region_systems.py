"""The forbidden-region fixtures as time-stepped systems (the contract of :mod:`trocar.system`).

Neither fixture has a ``step`` of its own: :class:`~trocar.control.ForbiddenRegionFixture` is pure (a wall,
``apply`` projects a desired tip beyond it onto it, Beasley & Howe II-F) and
:class:`~trocar.control.tracked_surface.TrackedSurfaceFixture` holds the tracked surface's state
(last good frame, conservative mode, latency prediction). These blocks give them ports:

- :class:`ForbiddenRegionSystem`: ``p_tip_desired_world -> p_tip_adjusted_world`` at the servo rate;
- :class:`TrackedSurfaceSystem`: the same, with the tracked surface patch near the tip as a second
  input (:class:`SurfacePatch`, stamped with its capture time): a patch newer than the last one
  offered updates the surface (``update_surface``), then the wall in force at ``t`` is taken
  (``wall_at``: stale -> conservative) and the desired tip is projected onto it.

Bad input: a non-finite or malformed desired tip is refused with a ``ValidationError`` naming
``p_tip_desired_world``; a repeated or older patch is not offered again; a patch with non-finite
points, low confidence or ``lost`` is a bad frame (the fixture goes conservative, as documented in
:class:`~trocar.control.tracked_surface.TrackedSurfaceFixture`).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import numpy as np

from trocar._contract import LeafSystem, Record, check_rate
from trocar.control.forbidden_region import ForbiddenRegionFixture
from trocar.control.tracked_surface import TrackedSurfaceFixture
from trocar.errors import ValidationError

__all__ = [
    "RegionInputs",
    "RegionOutputs",
    "SurfacePatch",
    "TrackedRegionInputs",
    "ForbiddenRegionSystem",
    "TrackedSurfaceSystem",
]

_NAN3 = np.full(3, np.nan)
_NAN3.flags.writeable = False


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

    def __init__(self, fixture: ForbiddenRegionFixture, rate_hz: float | None = None):
        if not isinstance(fixture, ForbiddenRegionFixture):
            raise ValidationError(f"Expected fixture a ForbiddenRegionFixture, got {type(fixture).__name__}")
        self.fixture = fixture
        self.rate_hz = check_rate(rate_hz)

    def reset(self) -> None:
        pass

    def initial_output(self) -> RegionOutputs:
        return RegionOutputs(_NAN3, False, 0.0, self.fixture.plane.normal, float(self.fixture.plane.offset), False)

    def step(self, t: float, inputs: RegionInputs) -> RegionOutputs:
        return _outputs(self.fixture, self.fixture.apply(inputs.p_tip_desired_world), False)


class TrackedSurfaceSystem(LeafSystem):
    """The forbidden region beneath a tracked surface (:class:`~trocar.control.tracked_surface.TrackedSurfaceFixture`)
    as a block (see the module docstring).

    Parameters
    ----------
    tracked : TrackedSurfaceFixture
        Its state at construction is what ``reset()`` restores.
    rate_hz : float or None
        The servo rate (default event-driven).
    """

    Inputs = TrackedRegionInputs
    Outputs = RegionOutputs

    def __init__(self, tracked: TrackedSurfaceFixture, rate_hz: float | None = None):
        if not isinstance(tracked, TrackedSurfaceFixture):
            raise ValidationError(f"Expected tracked a TrackedSurfaceFixture, got {type(tracked).__name__}")
        self._tracked0 = copy.deepcopy(tracked)
        self.tracked = tracked
        self.rate_hz = check_rate(rate_hz)
        self._t_patch = -math.inf

    def reset(self) -> None:
        self.tracked = copy.deepcopy(self._tracked0)
        self._t_patch = -math.inf

    def initial_output(self) -> RegionOutputs:
        f = self._tracked0.fixture
        return RegionOutputs(
            _NAN3, False, 0.0, f.plane.normal, float(f.plane.offset), self._tracked0.mode == "conservative"
        )

    def step(self, t: float, inputs: TrackedRegionInputs) -> RegionOutputs:
        patch = inputs.surface
        if patch is not None and float(patch.t_capture_s) > self._t_patch:  # NaN-stamped: never offered
            self._t_patch = float(patch.t_capture_s)
            self.tracked.update_surface(
                patch.t_capture_s, patch.points_world, confidence=patch.confidence, lost=patch.lost
            )
        out = self.tracked.wall_at(t).apply(inputs.p_tip_desired_world)
        return _outputs(self.tracked.fixture, out, self.tracked.mode == "conservative")
