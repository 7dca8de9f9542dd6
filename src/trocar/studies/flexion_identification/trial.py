"""Identify the flexion bench's unstated parameters from the paper's control arm (Straight-Calculate).

Beasley & Howe (II-F, III) do not give the rod's angle to the dish normal, the silicone's lateral resistance
or its tearing distance; the sensitivity study (``flexion-sensitivity``) found that these three set the size
of every incursion. Straight-Calculate carries none of the paper's claims (it is the arm the three enhanced
controllers are compared against): its depth follows from the rod's compliance, the tissue and the geometry.
This study identifies the three from Straight-Calculate's **mean max depth** (6.0 +- 0.5 mm) and **mean time in
region** (78 +- 10 %) alone, and holds out its two damaged areas (trapezoid 3400 +- 1100 mm^2, projection
352 +- 86 mm^2) as a check:

- a grid over ``rod_inclination_deg`` (both signs: the paper's distances fit the rod with the wrist at
  ``740 - 600 cos psi`` mm from the base axis for either sign; a positive angle runs the rod down to the
  dish, a negative one up to it), ``lateral_stiffness_factor`` and ``tear_distance_mm``;
- per cell, ``subjects`` x ``trial_duration_s`` trials of Straight-Calculate only, on the flexion study's
  bench with every other option at its default, with *common random numbers* across cells
  (``paired_axes``: a subject's path draws and sensor noise are the same in every cell);
- the fit (:mod:`trocar.studies.flexion_identification.summary`): a chi-square of the cell's two means
  against the paper's, profiled over each parameter.

``--quick``: 2 subjects x 4 s on 2 cells (a smoke test of the machinery, not an identification).
"""

from __future__ import annotations

import numpy as np

from trocar.studies import flexion as fx

PARAMETERS = ("rod_inclination_deg", "lateral_stiffness_factor", "tear_distance_mm")
"""The identified parameters: the grid axes of this study, in this order."""


GRID = {
    "rod_inclination_deg": (-30.0, -25.0, -20.0, -15.0, -10.0, 0.0, 30.0),
    "lateral_stiffness_factor": (1.5, 3.0, 6.0),
    "tear_distance_mm": (1.19, 2.38, 4.76),
}
"""Full mode: 7 x 3 x 3 = 63 cells (the sensitivity study's ranges of ``c`` and ``r_tear``; the inclination
from the horizontal rod to 30 deg either way, finer where the rod rises to the dish)."""


QUICK_GRID = {"rod_inclination_deg": (-20.0, 0.0), "lateral_stiffness_factor": (3.0,), "tear_distance_mm": (2.38,)}


OPTIONS = {"subjects": 3, "trial_duration_s": 60.0, "population_seed": 0}
"""``subjects`` per cell (the flexion study's first ones), the trial length (the paper's minute)."""


CONTROLLER = "straight_calculate"


FIT_TARGETS = ("max_depth_mm", "time_in_region_pct")
"""The two numbers of the paper the fit uses (Straight-Calculate only)."""


HELD_OUT = ("area_trapezoid_mm2", "area_projection_mm2")
"""Straight-Calculate's numbers the fit does not use: the check of the identified set."""


PAPER_SUBJECTS = 10


def _mean_sd(text: str) -> tuple[float, float]:
    m, _, s = text.partition("+-")
    return float(m), float(s)


PAPER = {
    "straight_calculate": {
        k: _mean_sd(fx.PAPER[k]["straight_calculate"]) for k in FIT_TARGETS + HELD_OUT
    },  # (mean, SD over the paper's 10 subjects)
    "subjects": PAPER_SUBJECTS,
    "trial_s": fx.PAPER["trial_s"],
}


def grid(quick: bool, **options) -> dict:
    """Cells (the three parameters) x subjects (quick: 2 cells x 2 subjects x 4 s)."""
    n = 2 if quick else fx.option_number(options, "subjects", OPTIONS["subjects"], int)
    if n < 2:
        raise ValueError(f"Expected subjects >= 2 (a standard error per cell), got {n}")
    trial_s = 4.0 if quick else fx.option_number(options, "trial_duration_s", OPTIONS["trial_duration_s"])
    g = QUICK_GRID if quick else GRID
    return {**{k: list(g[k]) for k in PARAMETERS}, "subject": list(range(n)), "trial_s": [trial_s]}


def check_options(params: dict) -> None:
    """Option values checked before any trial runs (raises ValueError naming the option)."""
    n = fx.option_number(params, "subjects", OPTIONS["subjects"], int)
    if n < 2:
        raise ValueError(f"Expected subjects >= 2 (a standard error per cell), got {n}")
    if not fx.option_number(params, "trial_duration_s", OPTIONS["trial_duration_s"]) > 0.0:
        raise ValueError(f"Expected trial_duration_s > 0 (s), got {params.get('trial_duration_s')!r}")
    fx.option_number(params, "population_seed", 0, int)


def trial(params: dict, rng: np.random.Generator) -> dict:
    """One subject with Straight-Calculate on the bench of one cell (every other option the flexion study's)."""
    p = {
        **fx.OPTIONS,
        **{k: float(params[k]) for k in PARAMETERS},
        "subject": int(params["subject"]),
        "controller": CONTROLLER,
        "trial_s": float(params["trial_s"]),
        "population_seed": int(params.get("population_seed", 0)),
    }
    log, geo, cfg, traits = fx.run_trial_log(p, rng)
    m = fx.trial_metrics(log.t_s, log.p_tip_true, log.depth_beyond_wall_m, geo)
    return {
        **{k: m[k] for k in FIT_TARGETS + HELD_OUT},
        "max_flexion_mm": 1e3 * log.max_flexion_m,
        "max_tip_force_n": log.max_tip_force_n,
        "subject_press_mm": 1e3 * traits.press_depth_m,
        "rod_not_converged": int(log.rod_not_converged),
    }
