"""Recorded reference traces: what the tests replay and how they compare (shared by ``record.py`` and the tests).

Each ``.npz`` here holds the inputs a component (or a bench trial) was driven with and the outputs it gave
when recorded (``record.py`` says when and how). A test replays the recorded inputs through today's component
and compares with the recorded outputs, so a refactor that changes an output fails. Not part of the package:
loaded by file path (``importlib.util.spec_from_file_location``), like the other test helpers.

The replays take the component classes as arguments, so ``record.py`` runs the same replay over the frozen
legacy copies the traces replaced and checks the equality those copies guarded.

Arrays: an optional vector input that was ``None`` is stored as NaN with a ``*_none`` mask; strings as numpy
unicode arrays; dicts and configurations as JSON strings (``np.load(..., allow_pickle=False)`` reads all).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def load(name: str) -> dict[str, np.ndarray]:
    """Every array of ``<name>.npz`` in this directory (read without pickle)."""
    with np.load(HERE / f"{name}.npz", allow_pickle=False) as f:
        return {k: f[k] for k in f.files}


def as_json(value) -> np.ndarray:
    """A JSON string as a 0-d unicode array (sorted keys: the same dict gives the same string)."""
    return np.array(json.dumps(value, sort_keys=True))


def from_json(array: np.ndarray):
    return json.loads(str(array))


def optional_vectors(values: list) -> tuple[np.ndarray, np.ndarray]:
    """``(array (n, 3) with NaN where None, mask (n,) True where None)``."""
    none = np.array([v is None for v in values], dtype=bool)
    return np.array([np.full(3, np.nan) if v is None else np.asarray(v, dtype=float) for v in values]), none


def optional_vector(values: np.ndarray, none: np.ndarray, k) -> np.ndarray | None:
    return None if none[k] else values[k].copy()


def assert_close(recorded: np.ndarray, actual: np.ndarray, *, rtol: float, atol: float, what: str) -> None:
    """``actual`` equals ``recorded`` (NaN where NaN), floats within ``atol + rtol |recorded|``, others exactly.

    The first differing element is named in the message (index and both values)."""
    recorded, actual = np.asarray(recorded), np.asarray(actual)
    assert recorded.shape == actual.shape, f"{what}: shape {actual.shape}, recorded {recorded.shape}"
    if recorded.dtype.kind != "f":
        bad = recorded != actual
    else:
        nan_r, nan_a = np.isnan(recorded), np.isnan(actual)
        with np.errstate(invalid="ignore"):
            far = ~(np.abs(actual - recorded) <= atol + rtol * np.abs(recorded))
        bad = (nan_r != nan_a) | (far & ~nan_r & ~nan_a)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise AssertionError(
            f"{what}: {int(bad.sum())} element(s) differ from the recorded trace; first at {idx}: "
            f"got {actual[idx]!r}, recorded {recorded[idx]!r} (rtol {rtol:g}, atol {atol:g})"
        )


# ----------------------------------------------------------------------------- tip controllers
FLEX_VECTORS = (
    "p_tip_desired_world",
    "p_wrist_world",
    "wrist_direction_world",
    "p_port_world",
    "p_tip_measured_world",
    "tip_direction_world",
)
FLEX_TIMES = ("t_wrist_sample_s", "t_tip_sample_s")
FLEX_FLOATS = ("p_wrist_desired_world", "p_tip_world", "tip_error_m", "sigma_min", "port_distance_m")
FLEX_EXACT = ("shaft_model_used", "tip_source_used", "fallback", "hold", "damped", "step_limited")
JAC_VECTORS = ("p_tip_desired_world", "p_wrist_world", "p_port_world", "p_tip_measured_world")
JAC_FLOATS = ("p_wrist_desired_world", "p_tip_world", "tip_error_m", "sigma_min")
JAC_EXACT = ("damped", "step_limited")


def flexion_sequence(trace: dict, s: int) -> list[tuple[float, dict]]:
    """The recorded input sequence ``s`` as ``(t, FlexionControlInputs fields)`` per step."""
    out = []
    for k, t in enumerate(trace["flex_in_t"][s]):
        fields = {f: optional_vector(trace[f"flex_in_{f}"][s], trace[f"flex_in_{f}_none"][s], k) for f in FLEX_VECTORS}
        fields.update({f: float(trace[f"flex_in_{f}"][s, k]) for f in FLEX_TIMES})
        out.append((float(t), fields))
    return out


def replay_flexion(controller, inputs_cls, sequence: list[tuple[float, dict]]) -> dict[str, np.ndarray]:
    """Step ``controller`` (reset first) through ``sequence``; its outputs, one row per step."""
    controller.reset()
    rows = [controller.step(t, inputs_cls(**fields)) for t, fields in sequence]
    return {f: np.array([getattr(r, f) for r in rows]) for f in (*FLEX_FLOATS, *FLEX_EXACT)}


def jacobian_cases(trace: dict) -> list[tuple[float, tuple]]:
    """The recorded strict-controller cases as ``(t, (p_tip_desired, p_wrist, p_port, p_tip_measured))``."""
    n = len(trace["jac_in_t"])
    return [
        (
            float(trace["jac_in_t"][k]),
            tuple(optional_vector(trace[f"jac_in_{f}"], trace[f"jac_in_{f}_none"], k) for f in JAC_VECTORS),
        )
        for k in range(n)
    ]


def replay_jacobian(update, inputs_cls, cases) -> dict[str, np.ndarray]:
    """Call ``update(t, inputs)`` (one update of the strict controller) on each of ``cases``; a refused case
    gives NaN outputs and its error (``"<type>: <message>"``, ``""`` when accepted)."""
    out = {f: [] for f in (*JAC_FLOATS, *JAC_EXACT, "error")}
    for t, args in cases:
        try:
            r = update(t, inputs_cls(*args))
        except ValueError as exc:
            out["error"].append(f"{type(exc).__name__}: {exc}")
            for f in JAC_FLOATS:
                out[f].append(np.full(3, np.nan) if f.startswith("p_") else math.nan)
            for f in JAC_EXACT:
                out[f].append(False)
            continue
        out["error"].append("")
        for f in (*JAC_FLOATS, *JAC_EXACT):
            out[f].append(getattr(r, f))
    return {f: np.array(v) for f, v in out.items()}


# ----------------------------------------------------------------------------- fusion
TIP_FUSION_CALLS = ("em", "vision", "kinematics", "estimate")


def replay_tip_fusion(cls, cfg, trace: dict, scene: str) -> tuple[dict[str, np.ndarray], object]:
    """Replay the recorded ``TipFusion`` calls of ``scene`` through ``cls``: the boolean returns (-1 where
    the call returns none), the estimates (one row per ``estimate`` call) and the fusion object."""
    g = {k[len(scene) + 1 :]: v for k, v in trace.items() if k.startswith(f"{scene}/")}
    fusion = cls(cfg, g["p0"].copy(), float(g["t0"]))
    returns, estimates, j = [], [], 0
    for k, code in enumerate(g["call"]):
        name, t = TIP_FUSION_CALLS[code], float(g["t"][k])
        if name == "estimate":
            estimates.append(np.array(fusion.estimate(t)))
            returns.append(-1)
            continue
        p = optional_vector(g["p"], g["p_none"], k)
        if name == "vision":
            r = fusion.vision(t, p, optional_vector_3x3(g["R"], g["R_none"], j))
            j += 1
        else:
            r = getattr(fusion, name)(t, p)
        returns.append(-1 if r is None else int(bool(r)))
    return {"returns": np.array(returns, dtype=np.int8), "estimates": np.array(estimates).reshape(-1, 3)}, fusion


def optional_vector_3x3(values: np.ndarray, none: np.ndarray, k) -> np.ndarray | None:
    return None if none[k] else values[k].copy()


HELD_FLOATS = ("p_tip_world", "v_tip_world", "offset_world", "t_filter_s")


def held_steps(trace: dict, kind: str) -> list[tuple[float, tuple, tuple]]:
    """The recorded sample-and-hold steps ``(t, (t_kin, p_kin), (t_vis, p_vis) or (None, None))``."""
    g = {k[len(kind) + 1 :]: v for k, v in trace.items() if k.startswith(f"{kind}/")}
    out = []
    for k, t in enumerate(g["t"]):
        vis = (None, None) if np.isnan(g["t_vis"][k]) else (float(g["t_vis"][k]), g["p_vis"][k].copy())
        out.append((float(t), (float(g["t_kin"][k]), g["p_kin"][k].copy()), vis))
    return out


def replay_estimator(estimator, inputs_cls, steps, R_m2: np.ndarray) -> dict[str, np.ndarray]:
    """Step a :class:`~trocar.perception.FusionEstimator` through the held ``steps``; its outputs per step
    (``vision_accepted``: -1 for none)."""
    rows = []
    for t, (tk, pk), (tv, pv) in steps:
        rows.append(
            estimator.step(
                t,
                inputs_cls(
                    p_vision_world=pv, t_vision_capture_s=tv, R_vision_m2=R_m2, p_kinematics_world=pk, t_kinematics_s=tk
                ),
            )
        )
    out = {f: np.array([getattr(r, f) for r in rows]) for f in HELD_FLOATS}
    out["vision_accepted"] = np.array(
        [-1 if r.vision_accepted is None else int(r.vision_accepted) for r in rows], np.int8
    )
    out["vision_in_flight"] = np.array([r.vision_in_flight for r in rows])
    return out


# ----------------------------------------------------------------------------- bench trials
def log_arrays(log, fields) -> dict[str, np.ndarray]:
    """The named fields of a trial log as arrays (dicts as JSON, ``None`` as an empty float array)."""
    out = {}
    for name in fields:
        v = getattr(log, name)
        if isinstance(v, dict):
            out[name] = as_json(v)
        elif v is None:
            out[name] = np.zeros(0)
        else:
            out[name] = np.asarray(v)
    return out


#: Flexion bench trials (Beasley & Howe's bench): variant, BenchConfig arguments, sensor faults (kind, t0, t1), seconds.
FLEXION_CASES = {
    "flex_track": ("flex_track", {}, [], 1.0),
    "friction": ("flex_calculate", {"port_friction_coefficient": 0.2}, [], 1.0),
    "faults+latency+encoders": (
        "straight_track",
        {"wrist_position_source": "robot", "tracker_latency_s": 2 / 144},
        [["nan", 0.5, 0.7], ["wrist_spike", 1.0, 1.1], ["freeze", 1.3, 1.6], ["gap", 1.7, 1.9]],
        2.0,
    ),
    "misaligned, NaN tip": (
        "flex_track",
        {"sensor_misalignment_rad": 0.01, "rod_inclination_deg": 0.0},
        [["nan", 0.5, 0.9]],
        1.0,
    ),
}
#: The TrialLog fields the legacy closure loop filled (the recorded ones).
FLEXION_FIELDS = (
    "t_s",
    "p_tip_true",
    "p_tip_desired",
    "p_master",
    "p_tip_measured",
    "depth_beyond_wall_m",
    "fallbacks",
    "safety_events",
    "safety_state_final",
    "rod_not_converged",
    "max_tip_force_n",
    "max_flexion_m",
    "registration_fre_m",
    "static_tip_error_m",
    "wrist_deflection_m",
    "port_sticking",
    "port_normal_force_n",
)


def _subject(cfg, seed: int):
    from trocar.sim.flexion.operator import SyntheticSubject, sample_traits
    from trocar.sim.flexion.plant import BenchGeometry

    geo = BenchGeometry.from_config(cfg)
    return SyntheticSubject(
        sample_traits(np.random.default_rng(seed)),
        np.random.default_rng(seed + 100),
        surface_center=geo.surface_center,
        normal_out=geo.normal_out,
        e_lateral=geo.e_lateral,
        e_vertical=geo.e_vertical,
    )


def run_flexion_case(run_flexion_trial, case: str):
    """One recorded flexion case under ``run_flexion_trial`` (today's or the legacy loop's): subject seed 1,
    sensor-noise seed 2."""
    from trocar.sim.flexion.plant import BenchConfig, SensorFault

    variant, kw, faults, seconds = FLEXION_CASES[case]
    cfg = BenchConfig(**kw)
    return run_flexion_trial(
        variant,
        _subject(cfg, 1),
        np.random.default_rng(2),
        duration_s=seconds,
        cfg=cfg,
        faults=tuple(SensorFault(*f) for f in faults),
    )


#: Image-guided bench trials: controller, ImageGuidedConfig arguments (``sources``: TipSourceConfig's), seconds.
IMAGE_GUIDED_CASES = {
    "fused, rendered vision, tracked": ("flex_fused", {}, 0.8),
    "fused, vision model, no EM": ("flex_fused", {"vision_model": "model", "sources": {"em": False}}, 0.8),
    "fused, late vision, true moving wall": (
        "flex_fused",
        {"vision_model": "model", "fixture_source": "true", "sources": {"vision_latency_s": 0.1}},
        0.8,
    ),
    "oracle, tracked": ("flex_oracle", {}, 0.8),
    "guided, true wall": ("straight_track", {"fixture_source": "true", "guidance_depth_m": 0.003}, 0.8),
    "guided, tracked, smoke": ("flex_track", {"guidance_depth_m": 0.003, "surface_dropouts": [[0.3, 0.6]]}, 0.8),
    "static": ("straight_calculate", {"surface": "static", "fixture_source": "true"}, 0.8),
}
#: The ImageGuidedLog fields the legacy closure loop filled (the recorded ones).
IMAGE_GUIDED_FIELDS = (
    "t_s",
    "p_tip_true",
    "p_tip_used",
    "p_master",
    "depth_beyond_wall_m",
    "wall_error_m",
    "tip_error_normal_m",
    "conservative",
    "fallbacks",
    "safety_events",
    "safety_state_final",
    "rod_not_converged",
    "max_tip_force_n",
    "max_flexion_m",
    "surface_bad_frames",
    "surface_frames",
    "surface_rmse_px",
    "fusion_counts",
    "variant_used",
)


def image_guided_scene(kw: dict):
    from trocar.sim.image_guided.bench import ImageGuidedConfig
    from trocar.sim.image_guided.tips import TipSourceConfig

    kw = dict(kw)
    if "sources" in kw:
        kw["sources"] = TipSourceConfig(**kw["sources"])
    if "surface_dropouts" in kw:
        kw["surface_dropouts"] = tuple(tuple(d) for d in kw["surface_dropouts"])
    return ImageGuidedConfig(**kw)


def run_image_guided_case(run_image_guided_trial, case: str):
    """One recorded image-guided case under ``run_image_guided_trial`` (subject seed 1, noise seed 2)."""
    from trocar.sim.flexion.plant import BenchConfig

    controller, kw, seconds = IMAGE_GUIDED_CASES[case]
    return run_image_guided_trial(
        controller,
        _subject(BenchConfig(), 1),
        np.random.default_rng(2),
        duration_s=seconds,
        scene=image_guided_scene(kw),
    )
