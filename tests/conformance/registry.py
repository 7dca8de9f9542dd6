"""Representative inputs of every component of the package: what ``trocar.system.testing`` cannot derive.

The components themselves are discovered (:func:`trocar.system.testing.discover_leaf_systems`)
and declare on their class what they do with NaN and stale inputs (``on_nan``, ``on_stale``);
this registry holds, per component, only how to build it from a seeded generator and a valid
input record at time ``t``, plus scenario functions for documented behaviours that a generic
check cannot state (a frame delivered after its latency, a setpoint kept by the monitor).

``test_conformance.py`` runs every check of ``trocar.system.testing`` over each entry, and fails
if a discovered component has no entry here: a new component cannot go unchecked. To register
one, add an :class:`Entry` to a list below (and to ``REGISTRY``).

``PROPOSED`` holds declarations for components in files owned by other work in progress: they
are set on the class for the conformance tests only, until the class declares them itself.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trocar.control import JacobianTipController, TipControlInputs
from trocar.control.fixtures import (
    FixtureGains,
    FixtureInputs,
    FreeMotion,
    GuidanceFixtureSystem,
    PlaneSurface,
    SurfaceFollowing,
    Targeting,
    ToolAlignment,
    ToolInsertion,
)
from trocar.geometry import Plane
from trocar.instruments import RigidShaft
from trocar.sim import cooperative as C
from trocar.sim import demo as D
from trocar.system import (
    ConstantSource,
    ExternalSource,
    FunctionSource,
    Record,
    Recorder,
    StampedPose,
    StampedWrench,
    freeze_array,
    records_equal,
)
from trocar.system.testing import Case


@dataclass(frozen=True)
class Entry:
    """One component to check: ``make(rng)`` builds it, ``inputs(rng, t)`` makes a valid input record
    at ``t`` (``None`` for a source; an ExternalSource's injected samples), ``scenarios`` are
    functions ``(rng) -> None`` asserting documented behaviours (named in their docstrings)."""

    name: str
    make: Callable[[np.random.Generator], Any]
    inputs: Callable[[np.random.Generator, float], Any]
    scenarios: tuple = field(default=())

    def case(self) -> Case:
        """The entry as a :class:`trocar.system.testing.Case` (inputs from a generator seeded 99)."""

        def inputs(times_s):
            rng = np.random.default_rng(99)
            return [self.inputs(rng, t) for t in times_s]

        return Case(self.make, inputs, self.name)


def _unit(rng, around=(0.0, 0.0, -1.0), spread=0.2):
    z = np.asarray(around) + spread * rng.normal(size=3)
    return z / np.linalg.norm(z)


def _rot(rng):
    from trocar.geometry import matrix_from_rotation_vector

    return matrix_from_rotation_vector(0.3 * rng.normal(size=3))


# ----------------------------------------------------------------------------- trocar.system


@dataclass(frozen=True)
class _P(Record):
    p_tip_world: np.ndarray
    flag: bool


def _recorder_inputs(rng, t):
    return Recorder({"p_tip_world": np.ndarray, "flag": bool}).input_type()(rng.normal(size=3), bool(rng.integers(2)))


SYSTEM = [
    Entry(
        "Recorder(100 Hz)",
        lambda rng: Recorder({"p_tip_world": np.ndarray, "flag": bool}, rate_hz=100.0),
        _recorder_inputs,
    ),
    Entry(
        "Recorder(event)",
        lambda rng: Recorder({"p_tip_world": np.ndarray, "flag": bool}),
        _recorder_inputs,
    ),
    Entry(
        "ConstantSource",
        lambda rng: ConstantSource(_P(np.ones(3), True), rate_hz=10.0),
        lambda rng, t: None,
    ),
    Entry(
        "ExternalSource",
        lambda rng: ExternalSource(_P(np.full(3, np.nan), False)),
        lambda rng, t: _P(rng.normal(size=3), bool(rng.integers(2))),
    ),
    Entry(
        "FunctionSource",
        lambda rng: FunctionSource(lambda t: _P(np.array([t, 0.0, 0.0]), t > 0.5), _P, rate_hz=50.0),
        lambda rng, t: None,
    ),
]


# ----------------------------------------------------------------------------- cooperative bench


def _scene(task="targeting"):
    return C.make_scene(task, "plane", np.random.default_rng(123))


def _operator_inputs(rng, t):
    sc = _scene("alignment")
    p = sc.p0 + 1e-3 * rng.normal(size=3)
    g, a = sc.goal(t, p)
    return C.SyntheticOperator.Inputs(p, _unit(rng), g, a)


def _vision_inputs(rng, t):
    return C.VisionInputs(1e-2 * rng.normal(size=3), _unit(rng))


def _vision_outputs(rng, t, new=True, t_capture=None):
    return C.VisionOutputs(
        t - 0.08 if t_capture is None else t_capture,
        1e-2 * rng.normal(size=3),
        _unit(rng),
        _rot(rng) if new else np.eye(3),
        1e-3 * rng.normal(size=3),
        new,
    )


def _controller(task, fixture=True, pose_source="vision"):
    def make(rng):
        sc = _scene(task)
        return C.FixtureController(sc, FixtureGains(), fixture, _rot(np.random.default_rng(5)) @ np.eye(3), pose_source)

    return make


def _controller_inputs(rng, t):
    wrench = C.HandleSensor.Inputs(rng.normal(size=3), 0.01 * rng.normal(size=3))
    return C.ControllerInputs(wrench, _vision_outputs(rng, t, new=bool(rng.integers(2))), 1e-2 * rng.normal(size=3))


def _command(ctrl, t, wrench, est, p_robot):
    return ctrl.step(t, C.ControllerInputs(wrench, est, p_robot))


def scenario_controller_ignores_out_of_order_frame(rng):
    """FixtureController: a frame captured before the one in use is ignored (the estimate in use is kept)."""
    make = _controller("surface_following")
    a, b = make(rng), make(rng)
    wrench = C.HandleSensor.Inputs(np.array([0.2, -0.1, -0.5]), np.zeros(3))
    p = np.array([0.0, 0.0, 0.004])
    f1 = C.VisionOutputs(1.0, p + 1e-4, np.array([0.0, 0.0, -1.0]), _rot(rng), np.array([0.0, 0.0, 1e-3]), True)
    f0 = C.VisionOutputs(0.5, p - 3e-3, np.array([0.0, 0.0, -1.0]), np.eye(3), np.array([0.0, 0.0, -2e-3]), True)
    _command(a, 1.1, wrench, f1, p)
    _command(b, 1.1, wrench, f1, p)
    late = _command(a, 1.2, wrench, f0, p)  # older capture arrives later
    held = _command(
        b, 1.2, wrench, C.VisionOutputs(1.0, f1.p_tip_world, f1.z_tool_world, f1.R_surface, f1.t_surface_m, False), p
    )
    assert records_equal(late, held)


def scenario_controller_holds_stale_estimate_and_ignores_nan_frame(rng):
    """FixtureController: a stale estimate (no new frame) is held; a non-finite frame is ignored."""
    make = _controller("targeting")
    a, b = make(rng), make(rng)
    wrench = C.HandleSensor.Inputs(np.array([0.0, 0.3, -0.2]), np.zeros(3))
    p = np.array([0.0, 0.0, 0.01])
    f1 = C.VisionOutputs(0.0, p, np.array([0.0, 0.0, -1.0]), np.eye(3), np.zeros(3), True)
    bad = C.VisionOutputs(0.5, np.full(3, np.nan), np.array([0.0, 0.0, -1.0]), np.eye(3), np.zeros(3), True)
    stale = C.VisionOutputs(0.0, p, np.array([0.0, 0.0, -1.0]), np.eye(3), np.zeros(3), False)
    _command(a, 0.1, wrench, f1, p)
    _command(b, 0.1, wrench, f1, p)
    out_a = _command(a, 5.0, wrench, bad, p)
    out_b = _command(b, 5.0, wrench, stale, p)  # 5 s stale: still used
    assert records_equal(out_a, out_b) and np.all(np.isfinite(out_a.v_world)) and np.linalg.norm(out_b.v_world) > 0


def scenario_controller_holds_still_on_nan_wrench(rng):
    """FixtureController: a non-finite handle wrench gives a zero twist."""
    ctrl = _controller("alignment")(rng)
    out = _command(
        ctrl,
        0.0,
        C.HandleSensor.Inputs(np.array([np.nan, 0.0, 0.0]), np.zeros(3)),
        _vision_outputs(rng, 0.0),
        np.zeros(3),
    )
    assert (
        np.array_equal(out.v_world, np.zeros(3))
        and np.array_equal(out.omega_world, np.zeros(3))
        and out.switched is False
    )


def scenario_vision_delivers_after_latency_and_holds(rng):
    """VisionSystem: a frame captured at t is delivered at t + latency (new once), then held."""
    cam = C.VisionSystem(C.VisionParams(rate_hz=10.0, latency_s=0.05), rng, np.zeros(3), np.array([0.0, 0.0, -1.0]))
    outs = [cam.step(k / 100.0, C.VisionInputs(np.zeros(3), np.array([0.0, 0.0, -1.0]))) for k in range(20)]
    new_at = [k for k, o in enumerate(outs) if o.new]
    assert new_at == [5, 15]
    assert (
        outs[4].t_capture_s == -np.inf
        and outs[5].t_capture_s == 0.0
        and outs[14].t_capture_s == 0.0
        and outs[15].t_capture_s == 0.1
    )


COOPERATIVE = [
    Entry(
        "TaskGoal(alignment)",
        lambda rng: C.TaskGoal(_scene("alignment")),
        lambda rng, t: C.GoalInputs(1e-2 * rng.normal(size=3)),
    ),
    Entry(
        "TaskGoal(surface_following)",
        lambda rng: C.TaskGoal(_scene("surface_following")),
        lambda rng, t: C.GoalInputs(1e-2 * rng.normal(size=3)),
    ),
    Entry(
        "SyntheticOperator",
        lambda rng: C.SyntheticOperator(C.OperatorParams(), rng, 0.01),
        _operator_inputs,
    ),
    Entry(
        "HandleSensor",
        lambda rng: C.HandleSensor(C.RobotParams(), rng),
        lambda rng, t: C.HandleSensor.Inputs(rng.normal(size=3), 0.01 * rng.normal(size=3)),
    ),
    Entry(
        "VisionSystem",
        lambda rng: C.VisionSystem(C.VisionParams(), rng, np.zeros(3), np.array([0.0, 0.0, -1.0])),
        _vision_inputs,
        scenarios=(scenario_vision_delivers_after_latency_and_holds,),
    ),
    Entry(
        "FixtureController(surface_following)",
        _controller("surface_following"),
        _controller_inputs,
        scenarios=(
            scenario_controller_ignores_out_of_order_frame,
            scenario_controller_holds_stale_estimate_and_ignores_nan_frame,
            scenario_controller_holds_still_on_nan_wrench,
        ),
    ),
    Entry(
        "FixtureController(targeting, vision+kinematics)",
        _controller("targeting", pose_source="vision+kinematics"),
        _controller_inputs,
    ),
    Entry("FixtureController(alignment)", _controller("alignment"), _controller_inputs),
    Entry("FixtureController(free motion)", _controller("targeting", fixture=False), _controller_inputs),
    Entry(
        "AdmittanceRobot",
        lambda rng: C.AdmittanceRobot(C.RobotParams(), np.zeros(3), np.eye(3)),
        lambda rng, t: C.RobotInputs(0.01 * rng.normal(size=3), 0.2 * rng.normal(size=3)),
    ),
]


# ----------------------------------------------------------------------------- demo (rigid shaft, Beasley & Howe Fig. 2)


def _wrist_outputs(rng, t):
    from trocar.sim._wrist import WristOutputs

    return WristOutputs(D.WRIST_INITIAL_WORLD + 1e-3 * rng.normal(size=3), 1e-3 * rng.normal(size=3))


def _wrist_sensor(rng):
    from trocar.sim._wrist import WristSensor

    return WristSensor(rng, D.WRIST_INITIAL_WORLD)


def _tip_inputs(rng, t):
    return TipControlInputs(
        D.default_targets()[0] + 1e-3 * rng.normal(size=3),
        D.WRIST_INITIAL_WORLD + 1e-3 * rng.normal(size=3),
        D.PORT_WORLD.copy(),
    )


# ----------------------------------------------------------------------------- the cooperative scenario, live (issue 30)


class _FakeArm:
    """A still robot with measured_cp / measured_cf / servo_cv for the boundary blocks (no I/O; what it reports
    does not change, so a reset block reads what a fresh one reads)."""

    def __init__(self, rng):
        self.sent = []
        self.T = np.eye(4)
        self.T[:3, 3] = 1e-2 * rng.normal(size=3)
        self.f, self.tq = rng.normal(size=3), 0.01 * rng.normal(size=3)

    def measured_cp(self):
        return StampedPose(1.0, self.T)

    def measured_cf(self):
        return StampedWrench(1.0, self.f, self.tq)

    def servo_cv(self, v, w):
        self.sent.append((np.array(v), np.array(w)))


def _arm(task="alignment"):
    return C.make_cooperative_arm(task, "plane", 4, grip_s=0.02)


COOPERATIVE_LIVE = [
    Entry(
        "BiasedHandleSensor",
        lambda rng: C.BiasedHandleSensor(C.RobotParams(), C.HandleModel(), rng, np.eye(3)),
        lambda rng, t: C.BiasedHandleSensor.Inputs(rng.normal(size=3), 0.01 * rng.normal(size=3), np.eye(3)),
    ),
    Entry(
        "HandleCompensation",
        lambda rng: C.HandleCompensation(C.HandleModel(), np.array(C.HandleModel().bias_sensor)),
        lambda rng, t: C.HandleCompensationInputs(rng.normal(size=3), 0.01 * rng.normal(size=3), np.eye(3)),
    ),
    Entry(
        "DeadmanGate",
        lambda rng: C.DeadmanGate(),
        lambda rng, t: C.DeadmanInputs(0.01 * rng.normal(size=3), 0.1 * rng.normal(size=3), bool(rng.integers(2))),
    ),
    Entry(
        "GrippingOperator",
        lambda rng: _arm().operator,
        lambda rng, t: C.GripInputs(_arm().scene.p0 + 1e-3 * rng.normal(size=3), _arm().scene.R0[:, 2]),
    ),
    Entry(
        "ArmSensing", lambda rng: C.ArmSensing(_FakeArm(np.random.default_rng(7)), lambda: True), lambda rng, t: None
    ),
    Entry(
        "ArmServoCv",
        lambda rng: C.ArmServoCv(_FakeArm(np.random.default_rng(7))),
        lambda rng, t: C.ArmServoCv.Inputs(0.01 * rng.normal(size=3), 0.1 * rng.normal(size=3)),
    ),
]


DEMO = [
    Entry("WristSensor", _wrist_sensor, _wrist_outputs),
    Entry(
        "TipControllerSystem",
        lambda rng: D.TipControllerSystem(JacobianTipController(RigidShaft(0.6), gain=0.3), D.WRIST_INITIAL_WORLD),
        _tip_inputs,
    ),
    Entry(
        "DemoProbe",
        lambda rng: D.DemoProbe(RigidShaft(0.6), D.PORT_WORLD),
        lambda rng, t: D.ProbeInputs(
            int(rng.integers(4)), D.default_targets()[0], D.WRIST_INITIAL_WORLD + 1e-3 * rng.normal(size=3)
        ),
    ),
]


# ----------------------------------------------------------------------------- guidance fixtures (Hager et al. IV-A)


def _fixture_inputs(rng, t):
    return FixtureInputs(
        np.array([0.0, 0.0, 0.005]) + 1e-3 * rng.normal(size=3),
        _unit(rng),
        rng.normal(size=3),
        0.01 * rng.normal(size=3),
    )


_PLANE = PlaneSurface(Plane(np.array([0.0, 0.0, 1.0]), 0.0))
FIXTURES = [
    Entry(
        f"GuidanceFixtureSystem({type(fx).__name__})",
        (lambda fx: lambda rng: GuidanceFixtureSystem(fx))(fx),  # noqa: B023 -- bound by the outer lambda
        _fixture_inputs,
    )
    for fx in (
        FreeMotion(),
        ToolInsertion(axis=np.array([0.0, 0.0, -1.0]), entry_point_m=np.zeros(3)),
        ToolAlignment(surface=_PLANE, offset_m=3e-3),
        Targeting(target_m=np.array([0.01, 0.0, 0.003])),
        SurfaceFollowing(_PLANE, offset_m=3e-3),
    )
]

# ----------------------------------------------------------------------------- stereo trackers (Hager et al. IV-B, IV-C)


@functools.cache
def _surface_frames():
    """Eight rendered frames of the slanted plane (320 x 240, quantised), read-only."""
    from trocar.sim.render.stereo_scenes import deforming_surface_scene

    scene = deforming_surface_scene(np.random.default_rng(0))
    frames = []
    for k in range(8):
        fr = scene.render(k / 30.0, np.random.default_rng(k), noise_sigma=1.0, quantize=True)
        frames.append((freeze_array(np.asarray(fr.left)), freeze_array(np.asarray(fr.right))))
    return frames


def _surface_tracker(rng):
    from trocar.perception import SurfaceTracker, SurfaceTrackerSystem

    return SurfaceTrackerSystem(
        SurfaceTracker((60, 20, 240, 200), knots=(6, 5), disparity_range=(-64.0, -16.0), iterations=5)
    )


def _surface_inputs(rng, t):
    from trocar.perception import StereoPair, TrackerInputs

    left, right = _surface_frames()[int(rng.integers(8))]
    return TrackerInputs(StereoPair(t, left, right))


@functools.cache
def _tool_sequences():
    """Short rendered tool sequences (retina: colour tracker; tissue: template tracker), frames read-only."""
    from trocar.sim.render.tool_render import render_templates
    from trocar.sim.render.tool_sequences import retina_tool_sequence, tissue_tool_sequence

    out = {}
    for name, make in (("retina", retina_tool_sequence), ("tissue", tissue_tool_sequence)):
        seq = make(np.random.default_rng(0), duration_s=0.3, occlusions_s=())
        frames = [tuple(freeze_array(f) for f in seq.frame(k)) for k in range(len(seq))]
        out[name] = (seq, frames)
    out["templates"] = render_templates(out["tissue"][0].camera, out["tissue"][0].model)
    return out


def _colour_tracker(rng):
    from trocar.perception import ToolTrackerSystem
    from trocar.perception.tool_color import StereoColourTracker

    seq, frames = _tool_sequences()["retina"]
    sl, sr = seq.tool_masks(0)
    l0, r0 = frames[0]
    tr = StereoColourTracker(seq.camera).init(
        l0, r0, sl, sr, seq.uv_left[0], seq.angle_left[0], seq.uv_right[0], seq.angle_right[0]
    )
    return ToolTrackerSystem(tr)


def _template_tracker(rng):
    from trocar.perception import ToolTrackerSystem
    from trocar.perception.tool_template import StereoTemplateTracker

    seq, _ = _tool_sequences()["tissue"]
    tpl = _tool_sequences()["templates"]
    return ToolTrackerSystem(StereoTemplateTracker(seq.camera, tpl, tpl, epsilon=0.3))


def _tool_inputs(name):
    def inputs(rng, t):
        from trocar.perception import StereoPair, ToolPrediction, TrackerInputs

        seq, frames = _tool_sequences()[name]
        k = int(rng.integers(len(frames)))
        e = 0.5 * rng.normal(size=4)
        pred = ToolPrediction(
            seq.uv_left[k] + e[:2],
            float(seq.angle_left[k]),
            seq.uv_right[k] + e[2:],
            float(seq.angle_right[k]),
            float(seq.p_tip_m[k][2]),
            float(seq.elevation_rad[k]),
            float(seq.roll_rad[k]),
        )
        return TrackerInputs(StereoPair(t, *frames[k]), pred)

    return inputs


def scenario_trackers_hold_on_a_repeated_or_older_frame(rng):
    """Surface and tool trackers: a frame not newer than the last one tracked is not tracked again (the output is held)."""
    for make, inputs in ((_surface_tracker, _surface_inputs), (_colour_tracker, _tool_inputs("retina"))):
        sys_ = make(rng)
        a = inputs(np.random.default_rng(1), 0.5)
        first = sys_.step(0.5, a)
        again = sys_.step(0.6, a)  # the same frame (sample-and-hold)
        older = sys_.step(0.7, dataclasses.replace(a, frame=dataclasses.replace(a.frame, t_capture_s=0.2)))
        assert again is first and older is first and first.t_capture_s == 0.5


def scenario_tool_tracker_refuses_a_missing_prediction(rng):
    """Tool trackers: no prediction is refused with a ValidationError naming it."""
    import pytest

    sys_ = _template_tracker(rng)
    a = _tool_inputs("tissue")(rng, 0.0)
    with pytest.raises(ValueError, match="prediction"):
        sys_.step(0.0, dataclasses.replace(a, prediction=None))


TRACKERS = [
    Entry(
        "SurfaceTrackerSystem",
        _surface_tracker,
        _surface_inputs,
        scenarios=(scenario_trackers_hold_on_a_repeated_or_older_frame,),
    ),
    Entry("ToolTrackerSystem(colour)", _colour_tracker, _tool_inputs("retina")),
    Entry(
        "ToolTrackerSystem(template)",
        _template_tracker,
        _tool_inputs("tissue"),
        scenarios=(scenario_tool_tracker_refuses_a_missing_prediction,),
    ),
]


# ----------------------------------------------------------------------------- tip controller, fusion, fixtures, safety (Beasley & Howe; Hager et al.)


@functools.cache
def _flexed_rod():
    """Exact elastica measurements of the paper's 600 mm rod under a 0.25 N port load."""
    from trocar.instruments import flexural_rigidity
    from trocar.instruments.elastica import elastica_measurements, solve_elastica

    L, EI = 0.6, flexural_rigidity(193e9, 2.38e-3)
    x = np.array([np.cos(np.radians(30)), 0.0, -np.sin(np.radians(30))])
    y = np.array([0.0, 0.0, 1.0]) - (np.array([0.0, 0.0, 1.0]) @ x) * x
    y /= np.linalg.norm(y)
    R = np.column_stack([x, y, np.cross(x, y)])
    return L, EI, elastica_measurements(solve_elastica(L, EI, 0.28, 0.25), np.array([0.22, 0.0, 0.139]), R)


def _tip_controller(variant):
    def make(rng):
        from trocar.control.flexion import controller_for_variant

        L, EI, _ = _flexed_rod()
        return controller_for_variant(variant, L, EI, max_wrist_step_m=1e-3)

    return make


def _tip_controller_inputs(rng, t):
    """Noisy samples of the flexed rod, stamped with their time ``t`` (the stale checks age them; a held
    input in a diagram is first a frozen tip, then a stale wrist: both hold or fall back, finite)."""
    from trocar.control import TipControllerInputs

    _, _, m = _flexed_rod()
    d_w = m.wrist_direction + 3e-4 * rng.normal(size=3)
    d_t = m.tip_direction + 5e-4 * rng.normal(size=3)
    return TipControllerInputs(
        m.p_tip + 2e-3 * rng.normal(size=3),
        m.p_wrist + 1e-4 * rng.normal(size=3),
        d_w / np.linalg.norm(d_w),
        m.p_port.copy(),
        m.p_tip + 1e-4 * rng.normal(size=3),
        d_t / np.linalg.norm(d_t),
        t,
        t,
    )


def _base_tip_controller(rng):
    from trocar.control import TipController
    from trocar.instruments import RigidShaft

    L, _, _ = _flexed_rod()
    return TipController(RigidShaft(L), tip_source="tracked", max_wrist_step_m=1e-3)


def scenario_tip_controller_holds_on_nan_and_stale_wrist(rng):
    """TipController: a NaN or stale wrist sample holds the previous setpoint (hold=True); a frozen tip sample
    falls back to Straight-Calculate (tip_invalid)."""
    c = _tip_controller("flex_track")(rng)
    good = _tip_controller_inputs(rng, 0.0)
    first = c.step(0.0, good)
    nan = c.step(0.01, dataclasses.replace(good, p_wrist_world=np.array([np.nan, 0.0, 0.0])))
    stale = c.step(0.1, dataclasses.replace(good, t_wrist_sample_s=0.0, t_tip_sample_s=0.1))
    assert (
        nan.hold
        and nan.fallback == "wrist_invalid"
        and np.array_equal(nan.p_wrist_desired_world, first.p_wrist_desired_world)
    )
    assert (
        stale.hold
        and stale.fallback == "wrist_stale"
        and np.array_equal(stale.p_wrist_desired_world, first.p_wrist_desired_world)
    )
    frozen = [
        c.step(
            0.2 + 0.01 * k, dataclasses.replace(good, t_wrist_sample_s=0.2 + 0.01 * k, t_tip_sample_s=0.2 + 0.01 * k)
        )
        for k in range(3)
    ]
    assert frozen[-1].fallback == "tip_invalid" and frozen[-1].shaft_model_used == "rigid" and not frozen[-1].hold


def _fusion(rng):
    from trocar.perception import FusionEstimator, ToolKalmanFilter

    return FusionEstimator(
        ToolKalmanFilter(np.zeros(3), r_kinematics=3e-4, history_s=0.2), vision_latency_s=0.03, R_em_m2=np.eye(3) * 1e-8
    )


def _fusion_inputs(rng, t):
    from trocar.perception import FusionEstimatorInputs

    p = np.array([0.01 * t, 0.0, 0.0])
    return FusionEstimatorInputs(
        p + 1e-4 * rng.normal(size=3),
        t,
        p + 1e-4 * rng.normal(size=3),
        t - 0.01,
        np.eye(3) * 1e-8,
        p + np.array([0.0, 0.005, 0.0]) + 3e-4 * rng.normal(size=3),
        t,
    )


def scenario_fusion_fuses_late_vision_at_capture_time_and_once(rng):
    """FusionEstimator: a vision sample is delivered vision_latency_s after capture and fused once at its
    capture time (out of sequence); a held sample is not fused again; a NaN sample is rejected (the estimate holds)."""
    from trocar.perception import FusionEstimatorInputs

    f = _fusion(rng)
    for k in range(10):
        f.step(0.01 * k, FusionEstimatorInputs(p_kinematics_world=np.zeros(3) + 1e-5 * k, t_kinematics_s=0.01 * k))
    v = FusionEstimatorInputs(p_vision_world=np.array([0.0, -0.004, 0.0]), t_vision_capture_s=0.08)
    assert f.step(0.10, v).vision_in_flight == 1  # captured at 0.08, due at 0.11
    out = f.step(0.11, v)  # the same (held) sample: delivered now, not queued again
    assert out.vision_accepted is True and out.vision_in_flight == 0 and f.kf.n_out_of_sequence == 1
    assert f.step(0.12, v).vision_accepted is None and f.accepted["vision"] == 1
    held = f.step(0.13, FusionEstimatorInputs(p_kinematics_world=np.full(3, np.nan), t_kinematics_s=0.13))
    assert f.rejected["kinematics"] == 1 and np.all(np.isfinite(held.p_tip_world))


def _tracked_surface(rng):
    from trocar.control import TrackedSurfaceSystem

    return TrackedSurfaceSystem(np.zeros(3), np.array([0.0, 0.0, 1.0]), prediction="linear")


def _patch(rng, t_capture, z=0.0):
    from trocar.control import SurfacePatch

    g = np.stack(np.meshgrid(np.linspace(-0.005, 0.005, 5), np.linspace(-0.005, 0.005, 5)), -1).reshape(-1, 2)
    pts = np.column_stack([g, np.full(len(g), z)]) + 2e-5 * rng.normal(size=(len(g), 3))
    return SurfacePatch(t_capture, pts, 0.95, False)


def _tracked_inputs(rng, t):
    """A 30 Hz surface patch, delivered one frame period after capture (none before the first arrives)."""
    from trocar.control import TrackedRegionInputs

    k = math.floor(t * 30.0 + 1e-9) - 1
    patch = None if k < 0 else _patch(rng, k / 30.0, 0.001 * math.sin(k / 5.0))
    return TrackedRegionInputs(np.array([0.0, 0.0, -0.004]) + 1e-3 * rng.normal(size=3), patch)


def scenario_tracked_surface_goes_conservative_when_stale_or_lost(rng):
    """TrackedSurfaceSystem: a good patch -> tracking; no newer patch for max_age_s -> conservative (stale);
    a lost patch -> conservative; a repeated patch is not offered again."""
    from trocar.control import TrackedRegionInputs

    s = _tracked_surface(rng)
    p = np.array([0.0, 0.0, -0.01])
    good = _patch(rng, 0.0)
    assert not s.step(0.01, TrackedRegionInputs(p, good)).conservative
    assert s.step(0.05, TrackedRegionInputs(p, good)).conservative is False and s.n_frames == 1
    assert s.step(0.2, TrackedRegionInputs(p, good)).conservative  # 0.2 s old > max_age_s
    lost = dataclasses.replace(_patch(rng, 0.2), lost=True)
    out = s.step(0.21, TrackedRegionInputs(p, lost))
    assert out.conservative and out.projected and out.p_tip_adjusted_world[2] > -0.006 + 0.005 - 1e-9


def _safety_inputs(rng, t):
    from trocar.control import SafetyInputs

    p = np.array([0.22, 0.0, 0.139])
    return SafetyInputs(p + 1e-3 * rng.normal(size=3), p + 1e-4 * rng.normal(size=3), (t - 0.002,))


def scenario_safety_holds_on_stale_sample(rng):
    """SafetyMonitor: a sample older than max_sample_age_s holds the setpoint (hold_stale); a fresh one resumes."""
    from trocar.control import SafetyInputs, SafetyMonitor, SafetyState

    m = SafetyMonitor(np.zeros(3))
    m.step(0.0, SafetyInputs(np.zeros(3), np.zeros(3), (0.0,)))
    held = m.step(0.1, SafetyInputs(np.full(3, 1e-3), np.zeros(3), (0.05,)))
    assert (
        held.state is SafetyState.HOLD
        and held.event == "hold_stale"
        and np.array_equal(held.p_wrist_setpoint_world, np.zeros(3))
    )
    assert m.step(0.11, SafetyInputs(np.full(3, 1e-3), np.zeros(3), (0.11,))).event == "resumed"


def _homing_machine(rng):
    from trocar.calibration import HomingConfig, HomingStateMachine

    return HomingStateMachine(HomingConfig())


def _homing_inputs(rng, t):
    from trocar.calibration import HomingSample

    return HomingSample(t, 0.001 * t + 1e-4 * rng.normal(), 0.4 + 0.01 * rng.normal())


def scenario_homing_machine_fails_on_a_gap_and_on_nan(rng):
    """HomingStateMachine: a gap longer than timeout_s, or a NaN sample, fails the homing (CommunicationTimeoutError)
    and the final command turns the torque off."""
    import pytest

    from trocar.calibration import CommunicationTimeoutError, HomingSample

    for bad in (HomingSample(5.0, 0.0, 0.4), HomingSample(0.02, float("nan"), 0.4)):
        m = _homing_machine(rng)
        m.step(0.0, HomingSample(0.0, 0.0, 0.4))
        m.step(0.01, HomingSample(0.01, 0.0, 0.4))
        with pytest.raises(CommunicationTimeoutError):
            m.step(bad.time_s, bad)
        assert m.state == "failed" and m.step(6.0, HomingSample(6.0, 0.0, 0.4)).torque is False


def _tendon_bench(rng):
    from trocar.sim.homing.bench import TendonBench, TendonBenchSystem, setup_config

    return TendonBenchSystem(TendonBench.at_start(setup_config("straight", 53.3, np.random.default_rng(0)), 10.0), rng)


def _tendon_inputs(rng, t):
    from trocar.calibration import HomingCommand
    from trocar.calibration.homing import ServoCommandInputs

    return ServoCommandInputs(
        HomingCommand(goal_position_rad=0.2 * rng.normal(), profile_velocity_rad_s=0.5, torque=True, t_sample_s=t)
    )


CONTROL = [
    *[
        Entry(
            f"TipController({v})",
            _tip_controller(v),
            _tip_controller_inputs,
            scenarios=(scenario_tip_controller_holds_on_nan_and_stale_wrist,) if v == "flex_track" else (),
        )
        for v in ("straight_calculate", "straight_track", "flex_calculate", "flex_track")
    ],
    Entry("TipController(rigid, tracked tip)", _base_tip_controller, _tip_controller_inputs),
    Entry(
        "FusionEstimator",
        _fusion,
        _fusion_inputs,
        scenarios=(scenario_fusion_fuses_late_vision_at_capture_time_and_once,),
    ),
    Entry(
        "ForbiddenRegionSystem",
        lambda rng: __import__("trocar.control", fromlist=["x"]).ForbiddenRegionSystem(
            __import__("trocar.control", fromlist=["x"]).ForbiddenRegionFixture.below_surface(
                np.zeros(3), np.array([0.0, 0.0, 1.0]), 0.006
            ),
            rate_hz=1000.0,
        ),
        lambda rng, t: __import__("trocar.control", fromlist=["x"]).RegionInputs(
            np.array([0.0, 0.0, -0.006]) + 1e-3 * rng.normal(size=3)
        ),
    ),
    Entry(
        "TrackedSurfaceSystem",
        _tracked_surface,
        _tracked_inputs,
        scenarios=(scenario_tracked_surface_goes_conservative_when_stale_or_lost,),
    ),
    Entry(
        "SafetyMonitor",
        lambda rng: __import__("trocar.control", fromlist=["x"]).SafetyMonitor(np.array([0.22, 0.0, 0.139])),
        _safety_inputs,
        scenarios=(scenario_safety_holds_on_stale_sample,),
    ),
]

HOMING = [
    Entry(
        "HomingStateMachine",
        _homing_machine,
        _homing_inputs,
        scenarios=(scenario_homing_machine_fails_on_a_gap_and_on_nan,),
    ),
    Entry("TendonBenchSystem", _tendon_bench, _tendon_inputs),
]


# ----------------------------------------------------------------------------- homing run (hardware blocks over a servo)


def _bench_servo(rng):
    from trocar.sim.homing.bench import BenchServo, TendonBench, setup_config

    b = TendonBench.at_start(setup_config("straight", 53.3, np.random.default_rng(0)), 10.0)
    return BenchServo(b, rng, 0.005)


def _servo_reader(rng):
    from trocar.hardware.homing_run import ServoReader

    return ServoReader(_bench_servo(rng), 200.0)


def _servo_writer(rng):
    from trocar.hardware.homing_run import ServoWriter

    return ServoWriter(_bench_servo(rng))


def _writer_inputs(rng, t):
    from trocar.calibration import HomingCommand
    from trocar.calibration.homing import ServoCommandInputs

    return ServoCommandInputs(
        HomingCommand(goal_position_rad=3.0 + 0.2 * rng.normal(), profile_velocity_rad_s=0.5, torque=True, t_sample_s=t)
    )


def _supervisor_inputs(rng, t):
    from trocar.hardware.homing_run import SupervisorInputs

    return SupervisorInputs(t, 100.0 + t, bool(t >= 0.1))


def scenario_servo_writer_sends_each_command_once(rng):
    """ServoWriter: a held command (same stamp) is not re-sent; an older (out-of-order), unstamped or NaN-stamped command is never sent."""
    from trocar.calibration import HomingCommand
    from trocar.calibration.homing import ServoCommandInputs
    from trocar.hardware.homing_run import ServoWriter

    servo = _bench_servo(rng)
    sent = []
    real = servo.command
    servo.command = lambda cmd: (sent.append(cmd.t_sample_s), real(cmd))[1]
    w = ServoWriter(servo)
    go = HomingCommand(goal_position_rad=3.1, profile_velocity_rad_s=0.5, torque=True, t_sample_s=0.5)
    first = w.step(0.5, ServoCommandInputs(go))
    assert w.step(0.505, ServoCommandInputs(go)) is first
    for stamp in (0.4, -math.inf, math.nan):
        assert w.step(0.51, ServoCommandInputs(HomingCommand(torque=False, t_sample_s=stamp))) is first
    assert sent == [0.5] and servo.bench.torque_enabled


def scenario_homing_supervisor_settles_and_times_out(rng):
    """HomingSupervisor: settled at the first sample settle_s (device time) after the machine's done; timed out after max_time_s unless settled."""
    from trocar.hardware.homing_run import HomingSupervisor, SupervisorInputs

    s = HomingSupervisor(settle_s=0.25, max_time_s=2.0)
    assert not s.step(0.0, SupervisorInputs(0.5, 10.5, True)).settled
    assert not s.step(0.0, SupervisorInputs(0.625, 10.625, True)).settled
    assert s.step(0.0, SupervisorInputs(0.75, 10.75, True)).settled
    s.reset()
    assert not s.step(0.0, SupervisorInputs(2.0, 12.0, False)).timed_out
    assert s.step(0.0, SupervisorInputs(2.005, 12.005, False)).timed_out


HOMING_RUN = [
    Entry(
        "ServoReader(BenchServo)",
        _servo_reader,
        lambda rng, t: None,
    ),
    Entry(
        "ServoWriter(BenchServo)",
        _servo_writer,
        _writer_inputs,
        scenarios=(scenario_servo_writer_sends_each_command_once,),
    ),
    Entry(
        "HomingSupervisor",
        lambda rng: __import__("trocar.hardware.homing_run", fromlist=["x"]).HomingSupervisor(0.3, 0.1),
        _supervisor_inputs,
        scenarios=(scenario_homing_supervisor_settles_and_times_out,),
    ),
]


# ----------------------------------------------------------------------------- haptic interface (tracking and wall benches)


@functools.cache
def _tracking_parts():
    from trocar.sim.haptic.tracking import TrackingConfig, make_tracking_bench

    cfg = TrackingConfig(n_laps=1, period_s=2.0, ramp_s=0.5)
    return cfg, make_tracking_bench(cfg, np.random.default_rng(0)).prep


def _joint_pid(rng):
    from trocar.sim.haptic.tracking import JointPIDController

    _, prep = _tracking_parts()
    return JointPIDController(prep["gains"], prep["tau_lim"], prep["deriv_cut"], 1000.0)


def _pid_inputs(rng, t):
    from trocar.sim.haptic.tracking import PIDInputs

    _, prep = _tracking_parts()
    q = prep["q_des"][0]
    return PIDInputs(q + 1e-3 * rng.normal(size=3), q + 1e-3 * rng.normal(size=3))


def _joint_plant(rng):
    from trocar.sim.haptic.tracking import JointDrivePlant

    cfg, prep = _tracking_parts()
    return JointDrivePlant(
        prep["x0"], prep["P"], prep["r"], cfg.payload_kg, 20, prep["counts"], rng.normal(0.0, 1e-3, 3), 1000.0
    )


def _optical_tracker(rng):
    from trocar.devices.haptic import HapticInterface
    from trocar.sim.haptic.tracking import OpticalTracker

    cfg, prep = _tracking_parts()
    return OpticalTracker(cfg, HapticInterface(), prep["reg_R"], prep["reg_t"], rng)


def _tracker_inputs(rng, t):
    from trocar.sim.haptic.tracking import TipTrackerInputs

    _, prep = _tracking_parts()
    return TipTrackerInputs(prep["q_des"][0] + 1e-3 * rng.normal(size=3))


def scenario_joint_pid_ignores_a_non_finite_reading(rng):
    """JointPIDController: a non-finite encoder reading (or setpoint) gives zero torque and leaves the state as it was (the next good reading gives the torque it would have given)."""
    import dataclasses as dc

    a, b = _joint_pid(rng), _joint_pid(rng)
    ins = [_pid_inputs(rng, k / 1000.0) for k in range(6)]
    for x in ins[:3]:
        a.step(0.0, x), b.step(0.0, x)
    bad = dc.replace(ins[3], q_encoder_rad=np.array([np.nan, 0.0, 0.0]))
    assert np.array_equal(a.step(0.003, bad).tau_nm, np.zeros(3))
    for x in ins[4:]:
        assert records_equal(a.step(0.0, x), b.step(0.0, x))


_wall_cache: dict = {}


def _wall_parts():
    if not _wall_cache:
        from trocar.sim.haptic.wall import WallConfig, make_wall_bench

        _wall_cache["bench"] = make_wall_bench(WallConfig())
    return _wall_cache["bench"]


def _wall_renderer(rng):
    from trocar.sim.haptic.wall import VirtualWallRenderer

    p = _wall_parts().prep
    return VirtualWallRenderer(1000.0, p["n_vec"], p["dwall"], p["r"], p["lim"], 1000.0)


def _renderer_inputs(rng, t):
    from trocar.sim.haptic.wall import RendererInputs

    p = _wall_parts().prep
    return RendererInputs(p["x0"] + np.array([0.05, 0.0, 0.0]) * rng.uniform(0.0, 1.0) + 1e-3 * rng.normal(size=3))


def _hand_plant(rng):
    from trocar.sim.haptic.wall import HandDevicePlant

    p = _wall_parts().prep
    return HandDevicePlant(p["x0"], p["P"], p["r"], p["hand"], 20, p["counts"], 1000.0)


def _hand_plant_inputs(rng, t):
    from trocar.sim.haptic.wall import HandPlantInputs

    p = _wall_parts().prep
    return HandPlantInputs(0.1 * rng.normal(size=3), p["ref"][0] + 1e-3 * rng.normal(size=3))


HAPTIC = [
    Entry(
        "JointTrajectorySource",
        lambda rng: __import__("trocar.sim.haptic.tracking", fromlist=["x"]).JointTrajectorySource(
            _tracking_parts()[1]["q_des"], 1000.0
        ),
        lambda rng, t: None,
    ),
    Entry(
        "JointPIDController",
        _joint_pid,
        _pid_inputs,
        scenarios=(scenario_joint_pid_ignores_a_non_finite_reading,),
    ),
    Entry(
        "JointDrivePlant",
        _joint_plant,
        lambda rng, t: __import__("trocar.sim.haptic.tracking", fromlist=["x"]).JointTorques(0.5 * rng.normal(size=3)),
    ),
    Entry("OpticalTracker", _optical_tracker, _tracker_inputs),
    Entry(
        "HandReferenceSource",
        lambda rng: __import__("trocar.sim.haptic.wall", fromlist=["x"]).HandReferenceSource(
            _wall_parts().prep["ref"], 1000.0
        ),
        lambda rng, t: None,
    ),
    Entry("VirtualWallRenderer", _wall_renderer, _renderer_inputs),
    Entry("HandDevicePlant", _hand_plant, _hand_plant_inputs),
]


# ----------------------------------------------------------------------------- flexion and image-guided benches (Beasley & Howe Fig. 3; Hager et al.)


@functools.cache
def _bench():
    from trocar.sim.flexion.bench import initial_wrist
    from trocar.sim.flexion.plant import BenchConfig, BenchGeometry

    cfg = BenchConfig()
    geo = BenchGeometry.from_config(cfg)
    return cfg, geo, initial_wrist(cfg, geo)


def _rod(misalignment=0.0):
    def make(rng):
        from trocar.sim.flexion.plant import BenchConfig, BenchGeometry, SiliconeTarget
        from trocar.sim.flexion.rod_sensors import RodAndSensors

        cfg = BenchConfig(sensor_misalignment_rad=misalignment)
        geo = BenchGeometry.from_config(cfg)
        return RodAndSensors(cfg, geo, SiliconeTarget(cfg, geo), rng)

    return make


def _servo_inputs(rng, t):
    from trocar.sim.flexion.rod_sensors import ServoWrist

    return ServoWrist(_bench()[2] + np.array([0.004 * t, 0.0, 0.0]) + 2e-4 * rng.normal(size=3))


def _subject(rng):
    from trocar.sim.flexion.operator import SyntheticSubject, sample_traits

    _, geo, _ = _bench()
    return SyntheticSubject(
        sample_traits(rng),
        rng,
        surface_center=geo.surface_center,
        normal_out=geo.normal_out,
        e_lateral=geo.e_lateral,
        e_vertical=geo.e_vertical,
    )


def _subject_inputs(rng, t):
    from trocar.sim.flexion.operator import SyntheticSubject

    return SyntheticSubject.Inputs(_bench()[1].p_tip_nominal + 1e-3 * rng.normal(size=3))


def _request_inputs(rng, t):
    from trocar.sim.tip_chain import RequestInputs

    p = _bench()[2]
    return RequestInputs(p + 1e-3 * rng.normal(size=3), bool(rng.integers(2)), p + 1e-4 * rng.normal(size=3))


def scenario_request_keeps_the_monitor_setpoint_for_a_controller_without_one(rng):
    """SetpointRequest: a controller holding with no setpoint (NaN, hold) asks for the monitor's setpoint in force;
    a holding controller with a setpoint, or one that does not hold, asks for its own."""
    from trocar.sim.tip_chain import RequestInputs, SetpointRequest

    r = SetpointRequest(rate_hz=144.0)
    sp, own = np.array([0.1, 0.0, 0.05]), np.array([0.1, 0.001, 0.05])
    assert np.array_equal(r.step(0.0, RequestInputs(np.full(3, np.nan), True, sp)).p_wrist_requested_world, sp)
    assert np.array_equal(r.step(0.01, RequestInputs(own, True, sp)).p_wrist_requested_world, own)
    assert np.array_equal(r.step(0.02, RequestInputs(own, False, sp)).p_wrist_requested_world, own)


def scenario_rod_stamps_samples_with_their_measurement_time(rng):
    """RodAndSensors: with a tracker latency of two periods each sample carries the measurement time two
    updates back (the first ones their own), delivered at the step time; sample_times_s is (t_wrist_s,)."""
    from trocar.sim.flexion.plant import BenchConfig, BenchGeometry, SiliconeTarget
    from trocar.sim.flexion.rod_sensors import RodAndSensors

    cfg = BenchConfig(tracker_latency_s=2 / 144)
    geo = BenchGeometry.from_config(cfg)
    rod = RodAndSensors(cfg, geo, SiliconeTarget(cfg, geo), rng)
    outs = [rod.step(k / 144, _servo_inputs(rng, k / 144)) for k in range(6)]
    assert [o.t_wrist_s for o in outs] == [0.0, 0.0, 0.0, 1 / 144, 2 / 144, 3 / 144]
    assert [o.t_delivered_s for o in outs] == [k / 144 for k in range(6)] and all(
        o.sample_times_s == (o.t_wrist_s,) for o in outs
    )


def _ig_sources():
    from trocar.sim.image_guided.tips import TipSourceConfig

    return TipSourceConfig()


def _rod_view(rng, t):
    from trocar.sim.image_guided.scene import RodView

    _, geo, _ = _bench()
    d = (geo.p_tip_nominal - geo.p_port) / np.linalg.norm(geo.p_tip_nominal - geo.p_port)
    p = geo.p_tip_nominal + 1e-3 * rng.normal(size=3)
    return RodView(True, p, p.copy(), d)


def _view(rng, t, visible=True):
    from trocar.sim.image_guided.scene import EndoscopeView

    v = _rod_view(rng, t)
    return EndoscopeView(t, visible, v.p_tip_true_world, v.p_tip_end_true_world, v.tip_direction_true_world)


def _vision_model(rng):
    from trocar.sim.image_guided.vision import VisionModelSystem

    return VisionModelSystem(_ig_sources(), rng)


def _rendered_tracker(rng):
    from trocar.sim.image_guided.vision import RenderedToolTrackerSystem

    return RenderedToolTrackerSystem("breathing", 1.0, 0, rng)


def _tracker_block_inputs(rng, t):
    from trocar.sim.image_guided.vision import ToolTrackerBlockInputs

    v = _view(rng, t)
    return ToolTrackerBlockInputs(v, v.p_tip_true_world + 2e-4 * rng.normal(size=3))


def scenario_vision_blocks_measure_each_new_frame_once(rng):
    """VisionModelSystem, RenderedToolTrackerSystem: a frame not newer than the last one measured, or not visible,
    is not measured again (the last sample is held); a newer one is."""
    from trocar.sim.image_guided.vision import ToolTrackerBlockInputs

    for make, inputs in (
        (_vision_model, lambda r, t, vis=True: _view(r, t, vis)),
        (_rendered_tracker, lambda r, t, vis=True: ToolTrackerBlockInputs(_view(r, t, vis), None)),
    ):
        b = make(rng)
        first = b.step(0.1, inputs(rng, 0.1))
        assert b.step(0.13, inputs(rng, 0.1)) is first and b.step(0.16, inputs(rng, 0.05)) is first  # repeated, older
        assert b.step(0.2, inputs(rng, 0.2, False)) is first  # no frame taken (rod not solved yet)
        assert b.step(0.23, inputs(rng, 0.2)).t_capture_s == 0.2


def _kinematics(rng):
    from trocar.instruments import RigidShaft
    from trocar.sim.image_guided.tips import KinematicsSystem

    _, geo, _ = _bench()
    return KinematicsSystem(RigidShaft(0.6), geo.p_port, 5e-5, rng)


def _tip_fusion(rng):
    from trocar.instruments import RigidShaft
    from trocar.sim.image_guided.tips import TipFusion, TipFusionSystem, kinematic_tip

    _, geo, p_w0 = _bench()
    return TipFusionSystem(TipFusion(_ig_sources(), kinematic_tip(RigidShaft(0.6), p_w0, geo.p_port)))


def _tip_fusion_inputs(rng, t):
    from trocar.perception import FusionEstimatorInputs

    _, geo, _ = _bench()
    p = geo.p_tip_nominal + np.array([0.005 * t, 0.0, 0.0])
    return FusionEstimatorInputs(
        p + 1e-4 * rng.normal(size=3),
        t,
        p + 1e-4 * rng.normal(size=3),
        t - 0.01,
        None,
        p + np.array([0.0, 0.003, 0.0]) + 5e-5 * rng.normal(size=3),
        t - 0.001,
    )


def scenario_tip_fusion_fuses_each_sample_once_vision_late_at_capture(rng):
    """TipFusionSystem: each sample is fused once however long it is held; a vision sample is fused
    vision_latency_s after its capture, at its capture time; the prediction precedes the step's EM sample."""
    from trocar.perception import FusionEstimatorInputs

    f = _tip_fusion(rng)
    _, geo, _ = _bench()
    p = geo.p_tip_nominal
    for k in range(60):
        t = k / 1000.0
        f.step(
            t,
            FusionEstimatorInputs(
                p_kinematics_world=p + np.array([0.0, 0.003, 0.0]),
                t_kinematics_s=t - 0.001 if k else None,
                p_em_world=p,
                t_em_s=0.0,
                p_vision_world=p + 1e-4,
                t_vision_capture_s=0.01,
            ),
        )
    acc = f.fusion.accepted
    assert acc["em"] == 1 and acc["kinematics"] == 59 and acc["vision"] == 1 and f.fusion.kf.n_out_of_sequence == 1
    out = f.step(0.06, FusionEstimatorInputs(p_em_world=p + 1e-3, t_em_s=0.06))
    assert not np.array_equal(out.p_tip_world, out.p_tip_predicted_world) and out.t_s == 0.06


def _surface_frames_block(rng):
    from trocar.sim.image_guided.scene import SurfaceFramesSystem, track_surface_sequence

    return SurfaceFramesSystem(track_surface_sequence("breathing", 1.0, 0), latency_s=1 / 30)


def _surface_frames_inputs(rng, t):
    from trocar.sim.image_guided.scene import SurfaceFramesInputs

    return SurfaceFramesInputs(_bench()[1].surface_center + 1e-3 * rng.normal(size=3))


def scenario_surface_frames_give_each_frame_once_after_its_latency(rng):
    """SurfaceFramesSystem: a frame becomes a patch latency_s after its capture, stamped with its capture time; in
    between (and at a repeated instant) the last patch is held; before the first: an empty patch at -inf."""
    s = _surface_frames_block(rng)
    outs = [s.step(k / 144, _surface_frames_inputs(rng, k / 144)) for k in range(20)]
    assert outs[0].t_capture_s == -math.inf and outs[0].points_world.shape == (0, 3)
    stamps = [o.t_capture_s for o in outs]
    assert (
        stamps[4] == -math.inf and stamps[5] == stamps[9] == 0.0 and stamps[10] == 1 / 30 and stamps[19] == 2 / 30
    )  # k/144 >= (j+1)/30
    assert outs[6] is outs[5]


def _true_fixture(moving=True, guidance=None):
    def make(rng):
        from trocar.sim.image_guided.bench import TrueSurfaceFixture
        from trocar.sim.image_guided.scene import BreathingSurface

        _, geo, _ = _bench()
        surf = BreathingSurface.for_bench(geo, "breathing" if moving else "static")
        return TrueSurfaceFixture(surf, geo, 0.006, lead_s=0.0435, guidance_depth_m=guidance, rate_hz=144.0)

    return make


def _true_fixture_inputs(rng, t):
    from trocar.control import RegionInputs

    _, geo, _ = _bench()
    return RegionInputs(geo.surface_center - 0.006 * geo.normal_out + 2e-3 * rng.normal(size=3))


def _guided_tracked(rng):
    from trocar.control import TrackedSurfaceSystem

    return TrackedSurfaceSystem(np.zeros(3), np.array([0.0, 0.0, 1.0]), prediction="linear", guidance_depth_m=0.003)


def _wrist_plant(rng):
    from trocar.sim import WristPDPlant

    return WristPDPlant(_bench()[2])


def _wrist_inputs(rng, t):
    from trocar.sim import WristInputs

    return WristInputs(_bench()[2] + 1e-3 * rng.normal(size=3))


def _lazy(module: str, name: str):
    return getattr(importlib.import_module(module), name)


BENCHES = [
    Entry(
        "RodAndSensors",
        _rod(),
        _servo_inputs,
        scenarios=(scenario_rod_stamps_samples_with_their_measurement_time,),
    ),
    Entry(
        "RodAndSensors(misaligned sensors)",
        _rod(0.01),
        _servo_inputs,
    ),
    Entry(
        "OperatorSystem(SyntheticSubject)",
        _subject,
        _subject_inputs,
    ),
    Entry(
        "SetpointRequest",
        lambda rng: _lazy("trocar.sim.tip_chain", "SetpointRequest")(rate_hz=144.0),
        _request_inputs,
        scenarios=(scenario_request_keeps_the_monitor_setpoint_for_a_controller_without_one,),
    ),
    Entry("WristPDPlant", _wrist_plant, _wrist_inputs),
    Entry(
        "EndoscopeCapture",
        lambda rng: _lazy("trocar.sim.image_guided.scene", "EndoscopeCapture")(),
        _rod_view,
    ),
    Entry(
        "VisionModelSystem",
        _vision_model,
        _view,
        scenarios=(scenario_vision_blocks_measure_each_new_frame_once,),
    ),
    Entry("RenderedToolTrackerSystem", _rendered_tracker, _tracker_block_inputs),
    Entry(
        "KinematicsSystem",
        _kinematics,
        lambda rng, t: _lazy("trocar.sim.image_guided.tips", "WristPosition")(_bench()[2] + 1e-3 * rng.normal(size=3)),
    ),
    Entry(
        "TipFusionSystem",
        _tip_fusion,
        _tip_fusion_inputs,
        scenarios=(scenario_tip_fusion_fuses_each_sample_once_vision_late_at_capture,),
    ),
    Entry(
        "SurfaceFramesSystem",
        _surface_frames_block,
        _surface_frames_inputs,
        scenarios=(scenario_surface_frames_give_each_frame_once_after_its_latency,),
    ),
    Entry("TrueSurfaceFixture(breathing)", _true_fixture(), _true_fixture_inputs),
    Entry(
        "TrueSurfaceFixture(static, guidance)",
        _true_fixture(False, 0.003),
        _true_fixture_inputs,
    ),
    Entry("TrackedSurfaceSystem(guidance)", _guided_tracked, _tracked_inputs),
]

# ----------------------------------------------------------------------------- bench/ (the bench-sim process, the live loop)


class _WireLog:
    """Stands in for the bench process behind the publishing sinks: records what they put on the wire."""

    def __init__(self):
        self.sent = []

    def _publish(self, t, sample, master):
        self.sent.append(("tracker", t))

    def _publish_frames(self, frame):
        self.sent.append(("frames", frame.t_capture_s))


def _endoscope(rng):
    from trocar.bench import EndoscopeSystem
    from trocar.sim.image_guided.scene import BreathingSurface

    return EndoscopeSystem(BreathingSurface.for_bench(_bench()[1], "static"), rng, width=64)


@functools.cache
def _rod_samples():
    """Rod sensor outputs of the flexion bench's rod at its initial wrist (a few steps)."""
    make = _rod()
    rod = make(np.random.default_rng(0))
    return [rod.step(k / 144, _servo_inputs(np.random.default_rng(k), k / 144)) for k in range(4)]


def _publish_inputs(rng, t):
    from trocar.bench._bench_sim import PublishIn
    from trocar.sim.flexion.operator import MasterPosition

    sample = _rod_samples()[int(rng.integers(4))]
    return PublishIn(sample, MasterPosition(_bench()[1].p_tip_nominal + 1e-3 * rng.normal(size=3)))


def _frame_inputs(rng, t):
    from trocar.bench import StereoFrameSample
    from trocar.bench._bench_sim import FramePublishIn

    img = freeze_array(rng.integers(0, 255, size=(12, 16), dtype=np.uint8))
    return FramePublishIn(StereoFrameSample(img, img, t, int(round(t * 30))))


def _tracker_frame(rng, t):
    """A valid tracker update at ``t`` (an injected sample) from a simulated bench (truth streamed), no wrist sensor."""
    from trocar.io.igtl._tracker_frame import TrackerFrame

    _, geo, _ = _bench()
    p = geo.p_tip_nominal + 1e-3 * rng.normal(size=3)
    return TrackerFrame(t, p, _unit(rng), t - 0.002, "OK", None, p + 1e-4, p + 1e-5, geo.surface_center, geo.normal_out)


def _tracker_frame_source(rng):
    from trocar.io.igtl._tracker_frame import TrackerFrameSource

    return TrackerFrameSource(_bench()[1].p_tip_nominal)


class _StubRobot:
    """A robot backend with a fixed clock: enabled and homed, its wrist measured where it was last commanded."""

    @staticmethod
    def make():
        from trocar.system import Robot, StampedPose

        class StubRobot(Robot):
            joint_names = ("x", "y", "z")
            joint_units = ("m", "m", "m")

            def __init__(self):
                super().__init__("stub", clock=lambda: 1.0, sleep=lambda s: None)
                self.T = np.eye(4)
                self.T[:3, 3] = _bench()[2]

            def _refresh(self):
                pass

            def _measured_cp(self):
                return StampedPose(1.0, self.T)

            def _measured_js(self):
                from trocar.system import JointState

                q = self.T[:3, 3].copy()
                return JointState(1.0, q, np.zeros(3), np.full(3, np.nan))

            def _send_cp(self, T):
                self.T = np.array(T)

            def _send_jp(self, q):
                self.T[:3, 3] = q

            def _enable(self):
                pass

            def _hold(self, kind):
                pass

        robot = StubRobot()
        robot.enable()
        return robot


def _robot_state_source(rng):
    from trocar.system import RobotStateSource

    return RobotStateSource(_StubRobot.make(), lambda t_robot_s: t_robot_s - 1.0)


def _robot_command_sink(rng):
    from trocar.system import RobotCommandSink

    return RobotCommandSink(_StubRobot.make(), lambda: 0.5)


def _robot_command_inputs(rng, t):
    from trocar.control.safety import SafetyState
    from trocar.system import RobotCommandInputs

    return RobotCommandInputs(SafetyState.ENABLED, _bench()[2] + 1e-4 * rng.normal(size=3), "", "")


def _live_record_sink(rng):
    from trocar.bench._live_diagram import LiveRecordSink

    class _Watch:
        def update(self, *args):
            pass

    return LiveRecordSink([].append, _Watch())


def _live_record_inputs(rng, t):
    from trocar.bench._live_diagram import LiveRecordInputs
    from trocar.control import RegionOutputs, TipControllerOutputs
    from trocar.control.safety import SafetyOutputs, SafetyState
    from trocar.system import OperatingState, RobotStateOutputs, ServoReport

    _, geo, p_w = _bench()
    frame = _tracker_frame(rng, t)
    p_sp = p_w + 1e-4 * rng.normal(size=3)
    n = geo.normal_out
    return LiveRecordInputs(
        frame,
        RobotStateOutputs(p_w, t - 0.001, (t - 0.001,), OperatingState.ENABLED, p_w, t - 0.001),
        RegionOutputs(frame.p_master_world, False, 0.0, n, float(n @ (geo.surface_center - 0.006 * n)), False),
        TipControllerOutputs(p_sp, frame.p_tip_world, 1e-4, "flexible", "tracked", "", False, 0.1, False, False, 0.3),
        SafetyOutputs(SafetyState.ENABLED, p_sp, "", None, ""),
        ServoReport(int(t * 100), 0, t, ""),
    )


BENCH_PROCESS = [
    Entry("TrackerFrameSource", _tracker_frame_source, _tracker_frame),
    Entry("RobotStateSource", _robot_state_source, lambda rng, t: _lazy("trocar.system", "RobotReadRequest")(t)),
    Entry("RobotCommandSink", _robot_command_sink, _robot_command_inputs),
    Entry(
        "RobotJointCommandSink",
        lambda rng: _lazy("trocar.system", "RobotJointCommandSink")(_StubRobot.make(), lambda: 0.5),
        lambda rng, t: _lazy("trocar.system", "JointCommandInputs")(_bench()[2] + 1e-4 * rng.normal(size=3)),
    ),
    Entry("LiveRecordSink", _live_record_sink, _live_record_inputs),
    Entry("EndoscopeSystem", _endoscope, lambda rng, t: None),
    Entry("_Heartbeat", lambda rng: _lazy("trocar.bench._live_diagram", "_Heartbeat")(100.0), lambda rng, t: None),
    Entry("_Publisher", lambda rng: _lazy("trocar.bench._bench_sim", "_Publisher")(_WireLog()), _publish_inputs),
    Entry(
        "_FramePublisher", lambda rng: _lazy("trocar.bench._bench_sim", "_FramePublisher")(_WireLog()), _frame_inputs
    ),
]


# ----------------------------------------------------------------------------- the haptic scenario, live (issue 30)


class _HapticWireLog:
    """Stands in for the haptic bench and the live loop behind their blocks: a command authority's holder, the
    bench's start instant, what they put on the wire."""

    authority = type("HeldAuthority", (), {"holder": "test client"})()
    t_start_s = 0.0

    def __init__(self):
        self.sent = []

    def _publish(self, t, state, applied):
        self.sent.append(("measured_js", t))

    def _send(self, t, command, energy, sample):
        self.sent.append(("servo_jf", t))


def _passivity_inputs(rng, t):
    from trocar.sim.haptic.passivity import PassivityInputs

    return PassivityInputs(_wall_parts().prep["x0"] + 1e-3 * rng.normal(size=3), 0.1 * rng.normal(size=3))


def _torque_hold_inputs(rng, t):
    from trocar.bench._haptic_bench import TorqueSample, _HoldInputs

    return _HoldInputs(TorqueSample(0.1 * rng.normal(size=3), t - 0.01 * rng.uniform()))


def _haptic_publish_inputs(rng, t):
    from trocar.bench._haptic_bench import AppliedTorque, _PublishInputs

    return _PublishInputs(_hand_plant(rng).initial_output(), AppliedTorque(0.1 * rng.normal(size=3), False))


def _torque_send_inputs(rng, t):
    from trocar.bench._haptic_live import EncoderSample, _SendInputs
    from trocar.sim.haptic.passivity import PassivityEnergy
    from trocar.sim.haptic.wall import WallCommand

    q = _wall_parts().prep["x0"] + 1e-3 * rng.normal(size=3)
    return _SendInputs(
        WallCommand(0.1 * rng.normal(size=3), 1.0, False), PassivityEnergy(1e-3, 1e-6, 0.0), EncoderSample(q, t, t)
    )


def _started_hand(rng):
    from trocar.sim.haptic.wall import HandReferenceSource

    source = HandReferenceSource(_wall_parts().prep["ref"], 1000.0)
    return _lazy("trocar.bench._haptic_bench", "_StartedHand")(source, _HapticWireLog())


HAPTIC_LIVE = [
    Entry(
        "PassivityObserver",
        lambda rng: _lazy("trocar.sim.haptic.passivity", "PassivityObserver")(1000.0),
        _passivity_inputs,
    ),
    Entry("_StartedHand", _started_hand, lambda rng, t: None),
    Entry(
        "_TorqueHold",
        lambda rng: _lazy("trocar.bench._haptic_bench", "_TorqueHold")(_HapticWireLog(), 0.05, 1000.0),
        _torque_hold_inputs,
    ),
    Entry(
        "_JointStatePublisher",
        lambda rng: _lazy("trocar.bench._haptic_bench", "_JointStatePublisher")(_HapticWireLog(), 1000.0),
        _haptic_publish_inputs,
    ),
    Entry(
        "_TorqueSender",
        lambda rng: _lazy("trocar.bench._haptic_live", "_TorqueSender")(_HapticWireLog()),
        _torque_send_inputs,
    ),
]


REGISTRY: list[Entry] = (
    SYSTEM
    + COOPERATIVE
    + DEMO
    + FIXTURES
    + TRACKERS
    + CONTROL
    + HOMING
    + BENCHES
    + HOMING_RUN
    + HAPTIC
    + BENCH_PROCESS
    + HAPTIC_LIVE
    + COOPERATIVE_LIVE
)


# ----------------------------------------------------------------------------- proposed declarations

#: ``"module.Class": {"on_nan": ..., "on_stale": ...}`` for classes in files owned by other work in
#: progress (what each does today, measured by the checks); pasted into the class, an entry here goes.
PROPOSED: dict[str, dict[str, Any]] = {}


def proposed_classes() -> dict[type, dict[str, Any]]:
    """``PROPOSED`` with the classes imported (a class renamed or gone is left out: its entry then fails)."""
    out = {}
    for path, attrs in PROPOSED.items():
        module, _, name = path.rpartition(".")
        cls = getattr(importlib.import_module(module), name, None)
        if cls is not None:
            out[cls] = {k: v for k, v in attrs.items() if k not in cls.__dict__}
    return out
