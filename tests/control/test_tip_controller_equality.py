"""The tip controllers replay their recorded reference trace (``tests/data/reference_traces/tip_controllers.npz``).

The trace holds seeded input sequences with every kind of bad sample (NaN, missing, stale, frozen and spiking
samples, the port at the wrist, a failed fit, a far target) for the flexion controller in 24 configurations
(both shaft models, both tip sources, every option), and 300 random cases (a tenth refused, near-singular
ports) for the strict ``JacobianTipController`` in 4; with the outputs of each. ``record.py`` there made it
and checked it bitwise equal to the frozen copies of the two classes before the instrument-model refactor
(except the intended change: the straight model's ``port_distance_m`` is ``|p_p - p_w|``, was NaN); those
copies are gone, the trace guards the same outputs.

Branches, flags, labels and refusals (type and message) are compared exactly; floats within a tolerance,
not bitwise: the arithmetic runs through BLAS ``dot`` / ``matmul`` and libm, whose kernels are chosen per
CPU at run time (OpenBLAS ``DYNAMIC_ARCH``, numpy's SIMD dispatch, glibc's FMA variants), so a trace recorded
on one x86-64 CPU is not bitwise reproducible on another. Measured by replaying the trace here under the
other kernels (``OPENBLAS_CORETYPE=Nehalem`` / ``Sandybridge``, ``NPY_DISABLE_CPU_FEATURES=AVX,AVX2,FMA3``,
glibc without FMA): positions and errors within 1e-15 relative, but

- ``sigma_min`` within 2e-13 relative: it is the closed-form smallest eigenvalue of ``J^T J``, whose
  ``acos`` step loses digits near a repeated eigenvalue (the rigid shaft's two lateral singular values are
  nearly equal): ``RTOL_SIGMA`` = 1e-10;
- outputs of a near-singular update (the port within 1e-6 of the tip; undamped when ``max_damping = 0``)
  within 2.6e-11: the solve amplifies rounding by the condition number ``1 / sigma_min``, so such a row's
  tolerance is ``RTOL / sigma_min``.

Elsewhere ``RTOL`` = 1e-12 relative, ``ATOL`` = 1e-15 absolute (m, or 1 for ``sigma_min``): a few thousand
ulps, far below any change a refactor could make on purpose.
"""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from trocar.control import JacobianTipController, TipControlInputs, TipController
from trocar.control.flexion import FlexionControlInputs, FlexionTipController
from trocar.instruments import RigidShaft

_spec = importlib.util.spec_from_file_location(
    "trocar_reference_traces", Path(__file__).resolve().parents[1] / "data" / "reference_traces" / "traces.py"
)
T = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = T
_spec.loader.exec_module(T)

TRACE = T.load("tip_controllers")
L = float(TRACE["L_m"])
EI = float(TRACE["EI_Nm2"])
P_WRIST = np.array([0.22, 0.0, 0.139])
RTOL, ATOL, RTOL_SIGMA = 1e-12, 1e-15, 1e-10
FLEX_CONFIGS = T.from_json(TRACE["flex_configs"])
JAC_CONFIGS = T.from_json(TRACE["jac_configs"])


def _id(config: dict) -> str:
    return "-".join(f"{k}={v}" for k, v in config.items()) or "defaults"


def _assert_floats_close(trace, prefix, i, got, fields, what):
    """Each float output within its tolerance (the module docstring), row by row."""
    sigma = trace[f"{prefix}_sigma_min"][i]
    rtol_row = RTOL / np.clip(np.nan_to_num(sigma, nan=1.0), 1e-12, 1.0)  # 1 / sigma_min: the solve's amplification
    for f in fields:
        recorded = trace[f"{prefix}_{f}"][i]
        if f == "sigma_min":
            T.assert_close(recorded, got[f], rtol=RTOL_SIGMA, atol=ATOL, what=f"{what}: {f}")
            continue
        for k in range(len(recorded)):
            T.assert_close(recorded[k], got[f][k], rtol=rtol_row[k], atol=ATOL, what=f"{what}: {f}[{k}]")


@pytest.mark.parametrize("i", range(len(FLEX_CONFIGS)), ids=[_id(c) for c in FLEX_CONFIGS])
def test_flexion_controller_replays_its_reference_trace(i):
    config = FLEX_CONFIGS[i]
    ctrl = FlexionTipController(L, EI, **config)
    assert isinstance(ctrl, TipController)
    sequence = T.flexion_sequence(TRACE, int(TRACE["flex_sequence_of_config"][i]))
    got = T.replay_flexion(ctrl, FlexionControlInputs, sequence)
    for f in T.FLEX_EXACT:
        T.assert_close(TRACE[f"flex_out_{f}"][i], got[f], rtol=0, atol=0, what=f"{_id(config)}: {f}")
    _assert_floats_close(TRACE, "flex_out", i, got, T.FLEX_FLOATS, _id(config))
    # the sequence reaches the fallbacks and the hold, not only the nominal path
    assert len(set(got["fallback"].tolist()) - {""}) >= 2 and got["hold"].any()
    # a reset controller gives the same outputs again (its state does not leak from the first pass)
    again = T.replay_flexion(ctrl, FlexionControlInputs, sequence)
    assert all(np.array_equal(got[f], again[f], equal_nan=got[f].dtype.kind == "f") for f in got)


@pytest.mark.parametrize("j", range(len(JAC_CONFIGS)), ids=[_id(c) for c in JAC_CONFIGS])
def test_jacobian_controller_replays_its_reference_trace(j):
    kw = JAC_CONFIGS[j]
    ctrl = JacobianTipController(RigidShaft(L), **kw)
    got = T.replay_jacobian(lambda t, inputs: ctrl.update(inputs), TipControlInputs, T.jacobian_cases(TRACE))
    recorded_error = TRACE["jac_out_error"][j]
    T.assert_close(recorded_error, got["error"], rtol=0, atol=0, what=f"{_id(kw)}: refusals")
    for f in T.JAC_EXACT:
        T.assert_close(TRACE[f"jac_out_{f}"][j], got[f], rtol=0, atol=0, what=f"{_id(kw)}: {f}")
    _assert_floats_close(TRACE, "jac_out", j, got, T.JAC_FLOATS, _id(kw))
    n_refused = int((recorded_error != "").sum())
    assert len(recorded_error) - n_refused > 150 and n_refused > 15, n_refused


def _rigid_case(rng):
    p_w = P_WRIST + 0.02 * rng.normal(size=3)
    p_p = np.array([0.46, 0.0, 0.0]) + 0.02 * rng.normal(size=3)
    p_d = RigidShaft(L).tip_position(p_w, p_p) + 0.003 * rng.normal(size=3)
    meas = p_d + 0.002 * rng.normal(size=3) if rng.uniform() < 0.8 else None
    r = rng.uniform()
    if r < 0.05:
        p_w = np.array([np.nan, 0.0, 0.0])
    elif r < 0.08:
        p_p = p_w.copy()  # port at the wrist: refused
    elif r < 0.11 and meas is not None:
        meas = np.array([0.0, np.inf, 0.0])
    elif r < 0.2:
        p_p = p_w + L * (p_p - p_w) / np.linalg.norm(p_p - p_w) * (1 + 1e-6 * rng.normal())  # port at the tip: singular
    return TipControlInputs(p_d, p_w, p_p, meas)


def test_the_rigid_and_the_strict_controller_agree_on_finite_inputs():
    """The stateful TipController over a RigidShaft gives the strict front-end's setpoint bitwise."""
    strict = JacobianTipController(RigidShaft(L), gain=0.7, max_wrist_step_m=2e-3)
    ctrl = TipController(RigidShaft(L), gain=0.7, max_wrist_step_m=2e-3, max_wrist_jump_m=1.0)
    rng = np.random.default_rng(3)
    for _ in range(500):
        i = _rigid_case(rng)
        if not (np.all(np.isfinite(i.p_wrist_world)) and np.linalg.norm(i.p_port_world - i.p_wrist_world) > 1e-3):
            continue
        a = strict.update(TipControlInputs(i.p_tip_desired_world, i.p_wrist_world, i.p_port_world))
        ctrl.reset()
        b = ctrl.step(0.0, FlexionControlInputs(i.p_tip_desired_world, i.p_wrist_world, None, i.p_port_world))
        assert np.array_equal(a.p_wrist_desired_world, b.p_wrist_desired_world) and a.sigma_min == b.sigma_min
