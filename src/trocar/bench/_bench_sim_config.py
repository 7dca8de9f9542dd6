"""What ``trocar bench-sim`` runs: its options, its bench configuration and the parsing of its arguments.

The options (:class:`BenchSimOptions`: surface, seeds, the subject, the sensor model, scripted dropouts,
the workspace limit) and the bench (:func:`bench_sim_config`: the flexion study's geometry, Beasley & Howe
section II-F, with the realistic or the ideal EM tracker model) of :mod:`trocar.bench.bench_sim`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trocar.errors import ValidationError
from trocar.geometry import check_choice, check_positive
from trocar.sim.flexion.bench import BenchConfig
from trocar.sim.flexion.sensors import REALISTIC_MINIBIRD

__all__ = ["DROP_STYLES", "SENSOR_MODELS", "SURFACES", "BenchSimOptions", "bench_sim_config", "parse_window"]

SURFACES = ("static", "breathing")
SENSOR_MODELS = ("ideal", "realistic")
DROP_STYLES = ("status", "silent")


def bench_sim_config(sensor_model: str = "realistic") -> BenchConfig:
    """The bench of ``trocar bench-sim``: the flexion study's geometry (horizontal rod: the paper's distances
    fit it exactly) with the realistic sensor model (``REALISTIC_MINIBIRD``; ``p_w`` from the robot, as the
    study does for that model) or the paper's noise only (``"ideal"``)."""
    check_choice(sensor_model, "sensor_model", SENSOR_MODELS)
    realistic = sensor_model == "realistic"
    return BenchConfig(
        rod_inclination_deg=0.0,
        sensor_errors=REALISTIC_MINIBIRD if realistic else None,
        sensor_error_seed=0,
        wrist_position_source="robot" if realistic else "em",
    )


def parse_window(text: str, what: str) -> tuple[float, float]:
    """``"START:END"`` (s, 0 <= START < END) -> ``(start, end)``."""
    try:
        a, b = (float(x) for x in str(text).split(":"))
    except ValueError:
        raise ValidationError(f"Expected {what} as START:END in seconds, got {text!r}") from None
    if not (math.isfinite(a) and math.isfinite(b) and 0.0 <= a < b):
        raise ValidationError(f"Expected {what} as START:END with 0 <= START < END, got {text!r}")
    return a, b


@dataclass(frozen=True)
class BenchSimOptions:
    """What ``trocar bench-sim`` runs (times in s on the bench's clock, from its start)."""

    surface: str = "static"
    seed: int = 0
    subject: int = 0
    population_seed: int = 0
    sensor_model: str = "realistic"
    drop_tip: tuple = ()  # ((start, end), ...): TipToTracker dropouts
    drop_wrist: tuple = ()  # WristToTracker (measured_cp) dropouts
    drop_style: str = "status"  # "status": sent with TransformStatus MISSING (PLUS); "silent": not sent
    workspace_m: float = 0.10  # a servo_cp farther than this from the nominal wrist is refused (A: the bench's reach)
    master: bool = True

    def __post_init__(self):
        check_choice(self.surface, "surface", SURFACES)
        check_choice(self.sensor_model, "sensor_model", SENSOR_MODELS)
        check_choice(self.drop_style, "drop_style", DROP_STYLES)
        check_positive(self.workspace_m, "workspace_m")
        for name in ("seed", "subject", "population_seed"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 0:
                raise ValidationError(f"Expected {name} an integer >= 0, got {v!r}")
        for name in ("drop_tip", "drop_wrist"):
            for w in getattr(self, name):
                if len(w) != 2 or not (0.0 <= w[0] < w[1]):
                    raise ValidationError(f"Expected {name} windows (start, end) with 0 <= start < end, got {w!r}")
