"""RigidShaft.jacobian + one controller step per servo tick, beside a plain reference.

Run: ``.venv/bin/python -m pytest benchmarks/bench_rigid.py``
"""

import numpy as np

from trocar.control import JacobianTipController, TipControlInputs
from trocar.instruments import RigidShaft

P_PORT = np.array([0.46, 0.0, 0.0])
P_WRIST = np.array([0.18, 0.01, 0.1])
L = 0.6
TARGET = RigidShaft(L).tip_position(P_WRIST, P_PORT) + np.array([0.0, 0.002, -0.001])


def reference_step(p_d, p_w, p_p, max_step=1e-3):
    """Textbook version: norms, outer products and a general matrix inverse."""
    d = p_p - p_w
    n = np.linalg.norm(d)
    u = d / n
    tip = p_w + L * u
    J = np.eye(3) - (L / n) * (np.eye(3) - np.outer(u, u))
    dw = np.linalg.inv(J) @ (p_d - tip)
    s = np.linalg.norm(dw)
    if s > max_step:
        dw = dw * max_step / s
    return p_w + dw


def test_reference_matches_ours():
    ours = (
        JacobianTipController(RigidShaft(L), gain=1.0)
        .update(TipControlInputs(TARGET, P_WRIST, P_PORT))
        .p_wrist_desired_world
    )
    assert np.allclose(ours, reference_step(TARGET, P_WRIST, P_PORT), atol=1e-12)


def test_ours_jacobian_and_step(benchmark, ratios):
    shaft = RigidShaft(L)
    ctrl = JacobianTipController(shaft, gain=1.0)
    inputs = TipControlInputs(TARGET, P_WRIST, P_PORT)
    benchmark(ctrl.update, inputs)  # the update computes tip, Jacobian, solve and step bound
    ratios.record("rigid jacobian + controller step", "ours", benchmark)


def test_reference_jacobian_and_step(benchmark, ratios):
    benchmark(lambda: reference_step(TARGET, P_WRIST, P_PORT))
    ratios.record("rigid jacobian + controller step", "reference", benchmark)
