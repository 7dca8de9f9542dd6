"""The image-guided bench's tip sources and their Kalman fusion: which sources are on and their noise models
(:class:`TipSourceConfig`), the kinematic source, and the fusion of all three (one concept: the tip the
controller uses, from the sensors that see it).

- **EM tracker, 144 Hz** (Beasley & Howe II-F): the bench's tip sensor
  (:class:`trocar.sim.flexion.rod_sensors.RodAndSensors`: sensor 20 mm from the tip, 0.13 mm / 0.56 mrad rms,
  tracked tip = sensor + 20 mm along its tangent). Unbiased: ``update_tracker(..., source="em")``.
- **Stereo tool tracker, 30 Hz** (Hager et al. IV-C), :mod:`trocar.sim.image_guided.vision`: by default the
  colour tracker on the rod rendered into the endoscope frames
  (:class:`~trocar.sim.image_guided.vision.RenderedToolTracker`); or
  :class:`~trocar.sim.image_guided.vision.VisionToolModel`, a *measurement model*: the true tip plus Gaussian
  noise with the 3-D rms the vision-tool study measured for the vision-only tracker (0.19 mm), and a frame
  dropped (match rejected) with that study's rejected-frame rate (9.1 %).
  Unbiased: ``update_vision``. Its **latency** (``vision_latency_s``, one frame period by default:
  the tracking of a frame takes about a frame, as the surface tracker's) is modelled: a frame's tip
  reaches the filter ``vision_latency_s`` after capture, when the EM and kinematic streams have moved
  the filter on, and is fused at its capture time by the filter's exact out-of-sequence update
  (:class:`~trocar.perception.ToolKalmanFilter` ``history_s``).
- **Kinematics, 1 kHz** (here: :func:`kinematic_tip`, :class:`KinematicsSystem`): the robot's encoder wrist
  through the *straight* rod model (eq. (4), :class:`~trocar.instruments.RigidShaft`):
  ``p_kin = p_w + L (p_p - p_w) / |p_p - p_w|`` plus 0.05 mm noise (assumption). Its error is the rod's
  flexion -- the offset ``b`` of the filter's ``z = p + b + n`` model (Hager et al.'s "kinematic offset"), here
  not constant: it follows the tissue load, so its random walk is fast (``q_bias`` 1e-4 m^2/s: 10 mm in one
  second, the size and speed of the flexion under load; assumption).

:class:`TipFusion` feeds whichever are switched on into one :class:`trocar.perception.FusionEstimator`
(a :class:`trocar.perception.ToolKalmanFilter` with the vision latency queue; world frame; registration
perfect: assumption) and returns the fused tip.

Blocks of the image-guided diagram (:mod:`trocar.system`): :class:`KinematicsSystem` (the robot's straight-rod
tip at 1 kHz) and :class:`TipFusionSystem` (the estimator, stepped at the servo rate in the order the filter's
numbers depend on). The endoscope's shutter is :class:`~trocar.sim.image_guided.scene.EndoscopeCapture`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trocar._contract import NAN3, freeze_array
from trocar._validation import check_positive, check_vector
from trocar.errors import ValidationError
from trocar.instruments import RigidShaft
from trocar.perception import FusionEstimator, FusionEstimatorInputs, ToolKalmanFilter
from trocar.system import GeneratorSnapshot, LeafSystem, Record, check_finite, check_rate

__all__ = [
    "TipSourceConfig",
    "TipFusion",
    "kinematic_tip",
    "WristPosition",
    "KinematicTipSample",
    "KinematicsSystem",
    "TipFusionOutputs",
    "TipFusionSystem",
]


@dataclass(frozen=True)
class TipSourceConfig:
    """Which tip sources exist and their noise models (SI).

    Attributes
    ----------
    em, vision, kinematics : bool
        Switch each source on/off (at least one must be on).
    vision_rate_hz : 30 (the endoscope's frame rate)
    vision_rms_m : 0.19e-3 (3-D rms; vision-tool study, vision-only tracker)
    vision_dropout : 0.091 (share of rejected frames, vision-tool study)
    vision_latency_s : 1/30 (a frame's tip reaches the filter one frame period after capture; assumption,
        as the surface tracker's latency)
    kinematics_rate_hz : 1000
    kinematics_noise_m : 5e-5 (per axis; assumption: encoder resolution through 0.6 m of rod)
    em_rms_m : 0.13e-3 (the bench's EM noise, as the filter's R, 3-D rms)
    q_acc : 0.5 m^2/s^3 (assumption: the subjects' tip accelerations reach ~0.5 m/s^2 over ~0.3 s moves)
    q_bias : 1e-4 m^2/s (assumption: flexion offsets of ~10 mm appear within ~1 s)
    """

    em: bool = True
    vision: bool = True
    kinematics: bool = True
    vision_rate_hz: float = 30.0
    vision_rms_m: float = 0.19e-3
    vision_dropout: float = 0.091
    vision_latency_s: float = 1.0 / 30.0
    kinematics_rate_hz: float = 1000.0
    kinematics_noise_m: float = 5e-5
    em_rms_m: float = 0.13e-3
    q_acc: float = 0.5
    q_bias: float = 1e-4

    def __post_init__(self):
        if not (self.em or self.vision or self.kinematics):
            raise ValidationError("Expected at least one tip source (em, vision, kinematics) switched on, got none")
        if not (0.0 <= self.vision_dropout < 1.0):
            raise ValidationError(f"Expected vision_dropout in [0, 1), got {self.vision_dropout!r}")
        for k in ("vision_rate_hz", "vision_rms_m", "kinematics_rate_hz", "kinematics_noise_m", "em_rms_m"):
            check_positive(getattr(self, k), k)
        check_positive(self.vision_latency_s, "vision_latency_s", allow_zero=True)
        if self.vision_latency_s > 0.5:
            raise ValidationError(f"Expected vision_latency_s in [0, 0.5] s, got {self.vision_latency_s!r}")

    @property
    def label(self) -> str:
        return "+".join(
            n for n, on in (("em", self.em), ("vision", self.vision), ("kinematics", self.kinematics)) if on
        )


def kinematic_tip(shaft: RigidShaft, p_wrist_world, p_port_world) -> np.ndarray:
    """The straight-rod tip of eq. (4) from the robot's wrist and the port."""
    return shaft.tip_and_jacobian(
        np.asarray(p_wrist_world, dtype=np.float64), np.asarray(p_port_world, dtype=np.float64)
    )[0]


class TipFusion:
    """The bench's switched-on sources fused by a :class:`~trocar.perception.FusionEstimator` (world frame),
    called one source at a time.

    A front-end of the estimator for loops that call per source: :meth:`em`, :meth:`vision`,
    :meth:`kinematics` and :meth:`estimate` each first deliver the vision measurements that are due
    (the estimator's latency queue), then fuse their own sample. The filter is built from the config
    (``history_s = max(0.2, 3 vision_latency_s)``, so a vision measurement is fused at its capture time,
    out of sequence, exactly). Calls for a switched-off source are ignored (counted in :attr:`ignored`).
    Time must run forward across calls. In a diagram: :class:`TipFusionSystem` (this front-end, called in the
    order the image-guided bench's numbers depend on) or the estimator itself (:attr:`estimator`, a leaf system).
    """

    def __init__(self, cfg: TipSourceConfig, p0_m, t0_s: float = 0.0):
        self.cfg = cfg
        kf = ToolKalmanFilter(
            p0_m,
            t0_s=t0_s,
            sigma_p0_m=0.01,
            sigma_b0_m=0.02,
            q_acc=cfg.q_acc,
            q_bias=cfg.q_bias,
            r_kinematics=cfg.kinematics_noise_m,
            r_vision=cfg.vision_rms_m / math.sqrt(3.0),
            history_s=max(0.2, 3.0 * cfg.vision_latency_s),
        )
        self.R_em = np.eye(3) * (cfg.em_rms_m**2 / 3.0)
        self.R_vis = np.eye(3) * (cfg.vision_rms_m**2 / 3.0)
        #: The estimator (the component of a diagram).
        self.estimator = FusionEstimator(
            kf,
            vision_latency_s=cfg.vision_latency_s,
            R_em_m2=self.R_em,
            R_vision_m2=self.R_vis,
            em=cfg.em,
            vision=cfg.vision,
            kinematics=cfg.kinematics,
        )

    @property
    def kf(self) -> ToolKalmanFilter:
        return self.estimator.kf

    @property
    def accepted(self) -> dict:
        return self.estimator.accepted

    @property
    def rejected(self) -> dict:
        return self.estimator.rejected

    @property
    def ignored(self) -> dict:
        return self.estimator.ignored

    def em(self, t_s: float, p_m) -> bool:
        self.estimator.deliver(t_s)
        return self.estimator.fuse_em(t_s, p_m)

    def vision(self, t_s: float, p_m, R_m2=None) -> None:
        """A stereo tool measurement captured at ``t_s`` (None: the tracker rejected the frame); fused
        ``vision_latency_s`` later at ``t_s``. ``R_m2``: its covariance (default the model's)."""
        if self.estimator.queue_vision(t_s, p_m, R_m2):
            self.estimator.deliver(t_s)

    @property
    def vision_in_flight(self) -> int:
        """Vision measurements captured but not yet delivered to the filter."""
        return self.estimator.vision_in_flight

    def kinematics(self, t_s: float, p_m) -> bool:
        self.estimator.deliver(t_s)
        return self.estimator.fuse_kinematics(t_s, p_m)

    def estimate(self, t_s: float) -> np.ndarray:
        """Fused tip at ``t_s`` (predicted forward without changing the filter)."""
        self.estimator.deliver(t_s)
        return self.kf.position_at(t_s)


# ---------------------------------------------------------------------------------------------- blocks
@dataclass(frozen=True)
class WristPosition(Record):
    """The robot's wrist (m, world), as its encoders give it."""

    p_wrist_world: np.ndarray


@dataclass(frozen=True)
class KinematicTipSample(Record):
    """The robot's straight-rod tip (m, world) at ``t_sample_s`` (s)."""

    p_tip_world: np.ndarray
    t_sample_s: float


class KinematicsSystem(LeafSystem):
    """The robot's kinematic tip report: eq. (4) of the straight rod on the encoder wrist, plus Gaussian noise
    of ``noise_m`` per axis, stamped with the step time (1 kHz).

    ``reset()`` restores the generator. NaN: a non-finite wrist is refused (``ValidationError`` naming
    ``p_wrist_world``; the wrist plant never gives one for a finite setpoint).
    """

    Inputs = WristPosition
    Outputs = KinematicTipSample
    on_nan = "raise"

    def __init__(
        self, shaft: RigidShaft, p_port_world, noise_m: float, rng: np.random.Generator, *, rate_hz: float = 1000.0
    ):
        self.shaft = shaft
        self.p_port_world = check_vector(p_port_world, "p_port_world").copy()
        self.noise_m = check_positive(noise_m, "noise_m", allow_zero=True)
        self.rng = rng
        self.rate_hz = check_rate(rate_hz)
        self._rng0 = GeneratorSnapshot(rng)

    def reset(self) -> None:
        self._rng0.restore()

    def initial_output(self) -> KinematicTipSample:
        return KinematicTipSample(NAN3, -math.inf)

    def step(self, t: float, inputs: WristPosition) -> KinematicTipSample:
        check_finite(inputs, "p_wrist_world")
        p = kinematic_tip(self.shaft, inputs.p_wrist_world, self.p_port_world) + self.rng.normal(0.0, self.noise_m, 3)
        return KinematicTipSample(freeze_array(p, copy=False), float(t))


@dataclass(frozen=True)
class TipFusionOutputs(Record):
    """The fused tip at the step time ``t_s`` (s): after this step's EM sample (``p_tip_world``, what the
    controller uses) and before it (``p_tip_predicted_world``: the prediction that places the stereo tool
    tracker's window on a frame captured at ``t_s``), m, world."""

    p_tip_world: np.ndarray
    p_tip_predicted_world: np.ndarray
    t_s: float


class TipFusionSystem(LeafSystem):
    """The tip-fusion estimator of the image-guided bench (:class:`TipFusion`, over
    :class:`~trocar.perception.FusionEstimator`) as one periodic block at the servo rate.

    Inputs are the sources' latest samples (:class:`~trocar.perception.FusionEstimatorInputs`, each stamped
    with its own time; held samples are fused once). One step at ``t``, in the order the filter's numbers
    depend on (and in which the legacy per-source loop called it):

    1. a new vision sample (a frame captured earlier) is queued for delivery ``vision_latency_s`` after its
       capture (the tool tracker steps after this block in an instant, so its frame arrives here at the next
       step);
    2. a new kinematic sample (taken after the wrist's update of the previous instant) is fused at its time;
    3. the vision samples due at ``t`` are fused at their capture times; the prediction at ``t`` is
       ``p_tip_predicted_world`` (for the tool tracker's window);
    4. a new EM sample is fused at its time; the estimate at ``t`` is ``p_tip_world``.

    With a vision latency of less than one servo tick a frame therefore reaches the filter one tick after its
    capture (fused at its capture time). A kinematic sample of the last instant of a run is not fused (no
    later step). ``reset()`` restores the filter as constructed and forgets the queue and counters.

    Contract: a non-finite sample is rejected by the filter (counted; the estimate holds, outputs finite); a
    sample not newer than its source's last is not fused again; an out-of-order vision sample is fused at
    its capture time (history) or rejected as stale.
    """

    Inputs = FusionEstimatorInputs
    Outputs = TipFusionOutputs
    on_nan = "fallback"

    def __init__(self, fusion: TipFusion, *, rate_hz: float = 1000.0):
        if not isinstance(fusion, TipFusion):
            raise ValidationError(f"Expected fusion a TipFusion, got {type(fusion).__name__}")
        self.fusion = fusion
        self.rate_hz = check_rate(rate_hz)
        self.reset()

    def reset(self) -> None:
        self.fusion.estimator.reset()
        self._t_last = {"em": -math.inf, "vision": -math.inf, "kinematics": -math.inf}

    def initial_output(self) -> TipFusionOutputs:
        kf = self.fusion.kf
        return TipFusionOutputs(freeze_array(kf.p_m, copy=False), freeze_array(kf.p_m, copy=False), kf.t_s)

    def _new(self, name: str, t_s) -> bool:
        if t_s is None or not float(t_s) > self._t_last[name]:
            return False
        self._t_last[name] = float(t_s)
        return True

    def step(self, t: float, inputs: FusionEstimatorInputs) -> TipFusionOutputs:
        f = self.fusion
        if self._new("vision", inputs.t_vision_capture_s):
            f.vision(float(inputs.t_vision_capture_s), inputs.p_vision_world, inputs.R_vision_m2)
        if inputs.p_kinematics_world is not None and self._new("kinematics", inputs.t_kinematics_s):
            f.kinematics(float(inputs.t_kinematics_s), inputs.p_kinematics_world)
        predicted = f.estimate(t)
        if inputs.p_em_world is not None and self._new("em", inputs.t_em_s):
            f.em(float(inputs.t_em_s), inputs.p_em_world)
            p = f.estimate(t)
        else:
            p = predicted
        return TipFusionOutputs(freeze_array(p, copy=False), freeze_array(predicted, copy=False), float(t))
