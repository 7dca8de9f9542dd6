"""Expansion of a study's named grid into trials, and each trial's random generator."""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from trocar.errors import StudyError

_SCALARS = (bool, int, float, str, type(None))


@dataclass(frozen=True)
class Trial:
    """One cell of a study grid.

    Attributes
    ----------
    index : int
        Position in the grid's row-major order.
    coords : tuple of int
        Index along each axis, in the declared axis order.
    params : dict
        ``{axis: value}`` plus the study options.
    rng_coords : tuple of int
        The coordinates the trial's generator is spawned from: ``coords`` with the indices along the
        study's paired axes set to 0 (common random numbers, see :func:`expand_grid`).
    """

    index: int
    coords: tuple[int, ...]
    params: dict[str, Any]
    rng_coords: tuple[int, ...] | None = None

    def __post_init__(self):
        if self.rng_coords is None:
            object.__setattr__(self, "rng_coords", tuple(self.coords))

    @property
    def trial_id(self) -> str:
        """Stable identifier from the grid coordinates, e.g. ``"3-0-1"``."""
        return "-".join(str(c) for c in self.coords) or "0"


def _plain(value: Any, where: str) -> Any:
    if isinstance(value, np.generic):
        value = value.item()
    if not isinstance(value, _SCALARS):
        raise StudyError(f"Expected grid values to be bool, int, float, str or None, got {value!r} in {where}")
    return value


def expand_grid(
    grid: Mapping[str, Sequence[Any]], options: Mapping[str, Any] | None = None, paired_axes: Sequence[str] = ()
) -> list[Trial]:
    """Cartesian product of the named axes, row-major in the declared order.

    Parameters
    ----------
    grid : mapping of axis name -> values
    options : mapping, optional
        Merged into every trial's ``params``.
    paired_axes : sequence of str
        Axes whose cells share random numbers (*common random numbers*): the trials that differ only
        along these axes get the same generator (``rng_coords`` has 0 for them), so a comparison between
        their values (e.g. controllers or sensing configurations on one subject) is paired: the same
        subject path draws and sensor noise enter every value, and only the treatment differs.

    Raises
    ------
    StudyError
        If an axis is empty, an axis name collides with an option, a value is not a scalar, or a paired
        axis is not an axis of the grid.
    """
    options = dict(options or {})
    axes = list(grid.keys())
    paired = tuple(paired_axes)
    for name in paired:
        if name not in grid:
            raise StudyError(f"Expected paired axes among the grid's axes {tuple(axes)}, got {name!r}")
    values = []
    for name in axes:
        vals = [_plain(v, f"axis {name!r}") for v in grid[name]]
        if not vals:
            raise StudyError(f"Expected axis {name!r} of the grid to have at least one value, got none")
        if name in options:
            raise StudyError(f"Expected axis names distinct from option names, got {name!r} in both")
        values.append(vals)
    trials = []
    for i, coords in enumerate(itertools.product(*[range(len(v)) for v in values])):
        params = {name: values[k][c] for k, (name, c) in enumerate(zip(axes, coords))}
        params.update(options)
        rng_coords = tuple(0 if axes[k] in paired else c for k, c in enumerate(coords))
        trials.append(Trial(index=i, coords=tuple(coords), params=params, rng_coords=rng_coords))
    return trials


def trial_rng(seed: int, coords: tuple[int, ...]) -> np.random.Generator:
    """Generator of one trial: ``SeedSequence(seed, spawn_key=coords)``.

    Depends only on the study seed and the trial's grid coordinates, so a trial re-run alone,
    in any process and in any order, draws the same numbers.
    """
    return np.random.default_rng(np.random.SeedSequence(entropy=int(seed), spawn_key=tuple(int(c) for c in coords)))
