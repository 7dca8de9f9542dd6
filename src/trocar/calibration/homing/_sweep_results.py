"""The results of the sweep-log analysis: the sweeps found, the contacts fitted, the home (pure).

Yi, *Home position tuning for endoscopic surgical robots*, 3.2 and 4.2.5: the home is the midpoint of
the two wall contacts, ``theta_home = (theta_1 + theta_2) / 2``. :class:`LogAnalysis` is what
:func:`trocar.calibration.analyse_log` returns; :class:`WallContact` one contact of one
sweep; :class:`SweepSegment` one sweep of the log.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class SweepSegment:
    """One sweep found in the log (samples ``start`` to ``end`` inclusive).

    ``status`` is ``"contact"``, ``"free"`` (no wall reached) or ``"rejected: <reason>"``.
    """

    index: int
    direction: int
    start: int
    end: int
    speed_deg_s: float
    travel_deg: float
    status: str


@dataclass(frozen=True)
class WallContact:
    """A contact found in one sweep (degrees, amperes; currents signed in the sweep direction).

    ``onset_deg`` is the hinge break (motor position), ``contact_deg`` the onset after the lag
    correction (equal to it when no correction was applied); ``baseline_level_a`` the free-line
    current at the onset, ``baseline_slope_a_per_deg`` its slope along the sweep,
    ``rise_slope_a_per_deg`` the contact rise, ``residual_a`` the rms residual of the fit,
    ``free_samples`` / ``rise_samples`` the samples before / after the onset used by the fit,
    ``fit_start`` / ``fit_end`` the sample indices of the fitted span.
    """

    sweep: int
    direction: int
    onset_deg: float
    onset_sd_deg: float
    contact_deg: float
    baseline_level_a: float
    baseline_level_sd_a: float
    baseline_slope_a_per_deg: float
    rise_slope_a_per_deg: float
    rise_slope_sd_a_per_deg: float
    residual_a: float
    free_samples: int
    rise_samples: int
    speed_deg_s: float
    fit_start: int
    fit_end: int
    baseline_u0_deg: float


@dataclass(frozen=True, eq=False)
class LogAnalysis:
    """Result of :func:`analyse_log` (degrees and amperes).

    ``home_sd_deg`` is the standard uncertainty of the home, ``home_uncertainty_deg`` the expanded
    uncertainty ``coverage_factor * home_sd_deg``. ``walls_deg`` = (toward +, toward -).
    ``lag_deg`` is the lag correction per direction (None when not applied; ``lag_note`` says why).
    ``home_sd_noise_deg`` is the part of ``home_sd_deg`` due to the current noise alone: the Cramer-Rao
    bound of the home for this log, evaluated at the fit (see :func:`analyse_log`). ``identified`` says
    whether the log determines the home to ``target_accuracy_deg`` (``home_uncertainty_deg`` at most
    that); ``identified_note`` says why not.
    ``time_s``, ``position_deg`` (unwrapped) and ``current_a`` are the decoded log.
    """

    home_deg: float
    home_sd_deg: float
    home_uncertainty_deg: float
    coverage_factor: float
    walls_deg: tuple[float, float]
    walls_sd_deg: tuple[float, float]
    contacts: tuple[WallContact, ...]
    sweeps: tuple[SweepSegment, ...]
    pair_homes_deg: tuple[float, ...]
    wall_spread_deg: tuple[float, float]
    lag_deg: tuple[float, float] | None
    lag_note: str
    current_sign: int
    home_sd_noise_deg: float
    target_accuracy_deg: float
    identified: bool
    identified_note: str
    time_s: np.ndarray
    position_deg: np.ndarray
    current_a: np.ndarray

    def table(self) -> list[dict[str, Any]]:
        """One row per contact: the per-wall diagnostics."""
        return [
            {
                "sweep": c.sweep,
                "wall": "+" if c.direction > 0 else "-",
                "onset_deg": c.onset_deg,
                "onset_sd_deg": c.onset_sd_deg,
                "contact_deg": c.contact_deg,
                "baseline_a": c.baseline_level_a,
                "baseline_slope_a_per_deg": c.baseline_slope_a_per_deg,
                "rise_slope_a_per_deg": c.rise_slope_a_per_deg,
                "residual_a": c.residual_a,
                "free_samples": c.free_samples,
                "rise_samples": c.rise_samples,
                "speed_deg_s": c.speed_deg_s,
            }
            for c in self.contacts
        ]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no sample arrays)."""
        return {
            "home_deg": self.home_deg,
            "home_sd_deg": self.home_sd_deg,
            "home_uncertainty_deg": self.home_uncertainty_deg,
            "coverage_factor": self.coverage_factor,
            "walls_deg": list(self.walls_deg),
            "walls_sd_deg": list(self.walls_sd_deg),
            "pair_homes_deg": list(self.pair_homes_deg),
            "wall_spread_deg": list(self.wall_spread_deg),
            "lag_deg": None if self.lag_deg is None else list(self.lag_deg),
            "lag_note": self.lag_note,
            "current_sign": self.current_sign,
            "home_sd_noise_deg": self.home_sd_noise_deg,
            "target_accuracy_deg": self.target_accuracy_deg,
            "identified": self.identified,
            "identified_note": self.identified_note,
            "contacts": self.table(),
            "sweeps": [
                {
                    "index": s.index,
                    "direction": s.direction,
                    "start": s.start,
                    "end": s.end,
                    "speed_deg_s": s.speed_deg_s,
                    "travel_deg": s.travel_deg,
                    "status": s.status,
                }
                for s in self.sweeps
            ],
        }
