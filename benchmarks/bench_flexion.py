"""The supervised Flex-Track tick (fixture + fit + Jacobian + damped solve + step bound), beside a bare numpy reference.

*ours*: one tick of the flexion bench's chain as the diagram runs it: the forbidden-region fixture on the master, the
controller's input record built from read-only arrays (as the diagram hands a producer's frozen arrays on), and
:class:`~trocar.control.TipController`'s step with every supervision check (finite inputs, sample ages, the wrist
spike, the frozen-tip counter, the fallbacks) and its output record. *reference*: the same maths in plain numpy on
writeable arrays, no checks: the half-space clamp, :meth:`~trocar.instruments.FlexibleShaft.fit` with the same port
prior, :meth:`~trocar.instruments.FlexibleShaft.jacobian`, ``np.linalg.solve`` and the norm bound.

Both step through the same eight tracker samples in turn (the tip moved by 0.1 um from one to the next, so the
controller's frozen-tip detector sees a live tracker and the flexed model runs, as on the bench) and agree to 1e-12 m
(checked first).

Goal (issue 31): ours at least 1.5x faster than the reference (speed-up >= x1.5). The 144 Hz outer loop leaves about
7 ms per tick; the controller is a small part of it.
Run: ``.venv/bin/python -m pytest benchmarks/bench_flexion.py -s``
"""

import numpy as np

from trocar.control.flexion import PORT_PRIOR_SIGMA_M, FlexionControlInputs, controller_for_variant
from trocar.control.forbidden_region import ForbiddenRegionFixture
from trocar.geometry import clamp_to_half_space
from trocar.instruments import FlexibleShaft, flexural_rigidity
from trocar.instruments.elastica import elastica_measurements, solve_elastica

L = 0.6
EI = flexural_rigidity(193e9, 2.38e-3)
TANGENT_NOISE_RAD = 0.00056  # the controller's default tangent noise, which the port prior is weighed against
MAX_STEP_M = 5e-3
P_WRIST = np.array([0.22, 0.0, 0.139])
_x = np.array([np.cos(np.radians(30)), 0.0, -np.sin(np.radians(30))])
_y = np.array([np.sin(np.radians(30)), 0.0, np.cos(np.radians(30))])
R = np.column_stack([_x, _y, np.cross(_x, _y)])
M = elastica_measurements(solve_elastica(L, EI, 0.28, 0.25), P_WRIST, R)
FIXTURE = ForbiddenRegionFixture.below_surface([0.74, 0.0, -0.1617], [-1.0, 0.0, 0.0], 0.006)
MASTER = M.p_tip + np.array([0.01, 0.002, -0.001])  # beyond the wall: the fixture projects it
N_SAMPLES = 8
TIPS = [M.p_tip + np.array([1e-7 * k, 0.0, 0.0]) for k in range(N_SAMPLES)]


def _frozen(a):
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


# what the diagram hands the controller: the rod's frozen output arrays
FROZEN = dict(
    p_wrist=_frozen(M.p_wrist),
    wrist_direction=_frozen(M.wrist_direction),
    p_port=_frozen(M.p_port),
    tip_direction=_frozen(M.tip_direction),
    tips=[_frozen(p) for p in TIPS],
    master=_frozen(MASTER),
)


class Ours:
    """The supervised tick, stepping through the samples."""

    def __init__(self):
        self.ctrl = controller_for_variant("flex_track", L, EI, max_wrist_step_m=MAX_STEP_M)
        self.k = 0

    def __call__(self):
        f, k = FROZEN, self.k
        self.k = (k + 1) % N_SAMPLES
        p_des = FIXTURE.apply(f["master"]).p_tip_adjusted_world
        inputs = FlexionControlInputs(
            p_des, f["p_wrist"], f["wrist_direction"], f["p_port"], f["tips"][k], f["tip_direction"], 0.0, 0.0
        )
        return self.ctrl.step(0.0, inputs)


class Reference:
    """Textbook version: array projection, fit (with the port prior), Jacobian, general linear solve, norm bound."""

    def __init__(self):
        self.shaft = FlexibleShaft(L, EI)
        self.k = 0

    def __call__(self):
        k = self.k
        self.k = (k + 1) % N_SAMPLES
        p_des = clamp_to_half_space(FIXTURE.plane, MASTER)
        st = self.shaft.fit(
            M.p_wrist,
            M.wrist_direction,
            M.tip_direction,
            p_tip=TIPS[k],
            p_port=M.p_port,
            port_sigma_m=PORT_PRIOR_SIGMA_M,
            tangent_noise_rad=TANGENT_NOISE_RAD,
        )
        J = self.shaft.jacobian(st)
        dw = np.linalg.solve(J, p_des - TIPS[k])
        n = np.linalg.norm(dw)
        if n > MAX_STEP_M:
            dw = dw * MAX_STEP_M / n
        return M.p_wrist + dw


def test_reference_matches_ours():
    ours, ref = Ours(), Reference()
    for _ in range(2 * N_SAMPLES):
        out = ours()
        assert not out.hold and out.fallback == "" and out.shaft_model_used == "flexible"
        assert np.allclose(out.p_wrist_desired_world, ref(), rtol=0.0, atol=1e-12)


GROUP = "supervised flex-track tick (fixture + fit + jacobian + solve)"


def test_ours_flex_track_tick(benchmark, ratios):
    ours = Ours()
    benchmark(ours)
    median, p99 = ratios.record(GROUP, "ours", benchmark, goal=1.5)
    print(f"\nsupervised flex-track tick: median {median * 1e6:.1f} us, p99 {p99 * 1e6:.1f} us")


def test_reference_flex_track_tick(benchmark, ratios):
    benchmark(Reference())
    ratios.record(GROUP, "reference", benchmark, goal=1.5)


def test_flex_track_tick_ratio_interleaved(ratios):
    ours, ref = Ours(), Reference()
    print("\n" + ratios.interleaved(GROUP, ours, ref, 1.5, rounds=7, repeat=500))
