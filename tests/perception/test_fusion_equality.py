"""The fusion front-ends replay their recorded reference trace (``tests/data/reference_traces/fusion.npz``).

The trace holds, for four short image-guided trials (rendered vision, the vision model, no EM, a vision
0.1 s late), every call the trial made on its ``TipFusion`` (EM, vision, kinematic samples and estimates, in
order) with each call's return value and the filter's final state; and four sample-and-hold sequences of a
1 kHz :class:`~trocar.perception.FusionEstimator` (100 Hz kinematics, 30 Hz vision: in order, late with and
without history, NaN and outliers) with its outputs at every step. ``record.py`` there made it and checked
it against the frozen copies of the two front-ends the estimator replaced (``TipFusion`` bitwise,
``ToolFusion`` to 1e-12 m); those copies are gone, the trace guards the same outputs.

Gate decisions, counts and the returned flags are compared exactly; positions, velocities and offsets
within ``ATOL_M`` = 1e-12 m (m/s), the old ``ToolFusion`` bound, and the covariance within 1e-12 relative:
the Kalman updates run through BLAS ``matmul`` / ``solve``, whose kernels OpenBLAS picks per CPU at run
time, so a trace recorded on one x86-64 CPU is not bitwise reproducible on another (replayed here under
the Nehalem and Sandybridge kernels without AVX or FMA: within 1e-16 m).
"""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from trocar.perception import FusionEstimator, FusionEstimatorInputs, ToolKalmanFilter
from trocar.sim.image_guided.tips import TipFusion, TipSourceConfig

_spec = importlib.util.spec_from_file_location(
    "trocar_reference_traces", Path(__file__).resolve().parents[1] / "data" / "reference_traces" / "traces.py"
)
T = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = T
_spec.loader.exec_module(T)

TRACE = T.load("fusion")
ATOL_M, RTOL_P = 1e-12, 1e-12
SCENES = ("rendered", "model", "no-em", "late-vision")
KINDS = ("in-order", "late-with-history", "late-without-history", "bad-samples")


@pytest.mark.parametrize("scene", SCENES)
def test_tip_fusion_replays_the_recorded_trial_calls(scene):
    calls = TRACE[f"{scene}/call"]
    assert len(calls) > 500 and set(calls.tolist()) == {0, 1, 2, 3}  # em, vision, kinematics and estimates
    cfg = TipSourceConfig(**T.from_json(TRACE[f"{scene}/cfg"]))
    got, fusion = T.replay_tip_fusion(TipFusion, cfg, TRACE, scene)
    T.assert_close(TRACE[f"{scene}/out_returns"], got["returns"], rtol=0, atol=0, what=f"{scene}: returns")
    T.assert_close(TRACE[f"{scene}/out_estimates"], got["estimates"], rtol=0, atol=ATOL_M, what=f"{scene}: estimates")
    counts = T.from_json(TRACE[f"{scene}/out_counts"])
    assert counts == {
        "accepted": fusion.accepted,
        "rejected": fusion.rejected,
        "ignored": fusion.ignored,
        "vision_in_flight": fusion.vision_in_flight,
    }
    x, P = TRACE[f"{scene}/out_kf_x"], TRACE[f"{scene}/out_kf_P"]
    T.assert_close(x, fusion.kf.x, rtol=0, atol=ATOL_M, what=f"{scene}: kf.x")
    T.assert_close(P, fusion.kf.P, rtol=RTOL_P, atol=RTOL_P * float(np.max(np.abs(P))), what=f"{scene}: kf.P")
    if scene == "no-em":
        assert counts["accepted"]["em"] == 0
    if scene == "late-vision":
        assert counts["accepted"]["vision"] > 0


@pytest.mark.parametrize("kind", KINDS)
def test_estimator_replays_the_recorded_held_sequence(kind):
    history = float(TRACE[f"{kind}/history_s"])
    kf = ToolKalmanFilter(TRACE["held/p0"].copy(), r_kinematics=3e-4, q_acc=0.01, history_s=history)
    est = FusionEstimator(kf, em=False)
    got = T.replay_estimator(est, FusionEstimatorInputs, T.held_steps(TRACE, kind), TRACE["held/R_vision_m2"])
    for f in ("vision_accepted", "vision_in_flight"):
        T.assert_close(TRACE[f"{kind}/out_{f}"], got[f], rtol=0, atol=0, what=f"{kind}: {f}")
    for f in ("p_tip_world", "v_tip_world", "offset_world"):
        T.assert_close(TRACE[f"{kind}/out_{f}"], got[f], rtol=0, atol=ATOL_M, what=f"{kind}: {f}")
    T.assert_close(TRACE[f"{kind}/out_t_filter_s"], got["t_filter_s"], rtol=0, atol=0, what=f"{kind}: t_filter_s")
    counts = T.from_json(TRACE[f"{kind}/out_counts"])
    assert counts == {
        "n_accepted": est.kf.n_accepted,
        "n_rejected": est.kf.n_rejected,
        "n_out_of_sequence": est.kf.n_out_of_sequence,
    }
    n_vision = int((got["vision_accepted"] >= 0).sum())
    assert n_vision >= 14  # 0.5 s of 30 Hz vision
    if kind == "late-without-history":
        assert est.kf.n_rejected["vision"] >= 14  # late and no history: stale
    if kind == "late-with-history":
        assert est.kf.n_out_of_sequence >= 14
    if kind == "bad-samples":
        assert est.kf.n_rejected["kinematics"] > 0  # the NaN kinematic samples refused
