"""Synthetic subjects for the flexion study: the protocol of Beasley & Howe II-G.

The protocol: move the master so that the rod's tip moves around in the silicone, staying within a
40 mm circle drawn on the monitor, keep the tip as deep as possible, damage as much silicone inside
the circle as possible, and rely on the virtual wall (6 mm beneath the surface) to stop the tip.

A :class:`SyntheticSubject` does that with a few behavioural traits (:class:`SubjectTraits`):

- *lateral motion*: the intended tip position in the surface wanders between random targets inside
  the circle (uniform over a disc of radius ``reach * R``), approached at the subject's ``speed`` with a
  second-order (critically damped) hand motion of bandwidth ``hand_bandwidth_hz``;
- *digging*: the master is pushed ``press_depth_m`` beyond the wall (the subject relies on the wall);
  at random times (rate ``lift_rate_hz``) the subject lifts the tip to 2 mm depth for ``lift_s`` and
  digs again (the rhythm of blunt dissection);
- *reaction*: the subject sees the true tip on the monitor ``reaction_time_s`` late and corrects the
  master laterally with an integral gain ``correction_gain`` (1/s) on the seen lateral error from the
  intended position (so a tip that lags, held by the silicone, is chased), and steers the intended
  path back inside the circle when the seen tip leaves it.

Everything random comes from the :class:`numpy.random.Generator` given to the subject (the path, the
lifts) or to :func:`sample_traits` (the traits). Controller order is counterbalanced with a Williams
Latin square (:func:`controller_order`).

The subject is a :mod:`trocar.system` leaf system (``step(t, SeenTip) -> MasterPosition``): a diagram adds it
as it is.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from trocar._contract import NAN3
from trocar._validation import check_positive
from trocar.errors import ValidationError
from trocar.system import GeneratorSnapshot, LeafSystem, Record

__all__ = [
    "SubjectTraits",
    "sample_traits",
    "SyntheticSubject",
    "controller_order",
    "WILLIAMS_SQUARE_4",
    "SeenTip",
    "MasterPosition",
    "check_subject",
]


WILLIAMS_SQUARE_4 = ((0, 1, 3, 2), (1, 2, 0, 3), (2, 3, 1, 0), (3, 0, 2, 1))
"""Williams design for four conditions: each condition once in every position and immediately
preceding every other condition once (balanced for first-order carry-over)."""


def controller_order(subject: int, controllers: tuple) -> tuple:
    """The order in which ``subject`` (0-based) uses the four ``controllers`` (Williams square row
    ``subject mod 4``)."""
    if len(controllers) != 4:
        raise ValidationError(f"Expected 4 controllers to counterbalance, got {len(controllers)}")
    if int(subject) != subject or subject < 0:
        raise ValidationError(f"Expected subject a non-negative integer, got {subject!r}")
    return tuple(controllers[i] for i in WILLIAMS_SQUARE_4[int(subject) % 4])


@dataclass(frozen=True)
class SubjectTraits:
    """Behavioural traits of a synthetic subject (SI).

    Attributes
    ----------
    speed_m_s : float
        Lateral speed of the intended tip path.
    press_depth_m : float
        How far beyond the wall the subject pushes the master ("aggressiveness").
    reaction_time_s : float
        Visual latency before the subject reacts to what the monitor shows.
    correction_gain : float, 1/s
        Integral gain of the lateral correction on the seen tip error.
    reach : float
        Fraction of the circle's radius the intended path uses.
    lift_rate_hz : float
        Mean rate of lifting the tip to re-dig.
    lift_s : float
        Duration of a lift.
    hand_bandwidth_hz : float
        Bandwidth of the hand's second-order motion.
    """

    speed_m_s: float
    press_depth_m: float
    reaction_time_s: float
    correction_gain: float
    reach: float
    lift_rate_hz: float
    lift_s: float
    hand_bandwidth_hz: float


def sample_traits(rng: np.random.Generator) -> SubjectTraits:
    """Draw a subject (graduate-student volunteers; ranges are our assumptions, see docs/flexion-study.md)."""
    return SubjectTraits(
        speed_m_s=float(rng.uniform(0.010, 0.030)),
        press_depth_m=float(rng.uniform(0.002, 0.010)),
        reaction_time_s=float(rng.uniform(0.15, 0.30)),
        correction_gain=float(rng.uniform(0.5, 2.0)),
        reach=float(rng.uniform(0.6, 0.9)),
        lift_rate_hz=float(rng.uniform(0.05, 0.3)),
        lift_s=float(rng.uniform(0.3, 0.8)),
        hand_bandwidth_hz=float(rng.uniform(1.5, 3.0)),
    )


@dataclass(frozen=True)
class SeenTip(Record):
    """What the subject sees: the tip on the monitor (m, world)."""

    p_tip_seen_world: np.ndarray


@dataclass(frozen=True)
class MasterPosition(Record):
    """Where the subject puts the master: the desired tip before any fixture (m, world)."""

    p_master_world: np.ndarray


class SyntheticSubject(LeafSystem):
    """An operator doing the II-G protocol, a periodic leaf system: ``step(t, SeenTip) -> MasterPosition``.

    A leaf system itself, not a class wrapped by a block: the subject is stateful (the delay line of what the
    monitor showed, the intended path, the hand's filter, the lift schedule and the generator behind them), and
    a block holding that state on its behalf only copied it. It steps at ``rate_hz`` (its filters and delay line
    assume that rate). ``reset()`` puts it back where it was built, its generator included, so a reset subject
    repeats the first run. NaN: a non-finite seen tip propagates into the master (a subject model has no
    fallback; the fixture downstream refuses it). Stale samples do not arise: the subject sees the monitor at
    every update, delayed by its own reaction time. Before its first step the master is NaN.

    Parameters
    ----------
    traits : SubjectTraits
    rng : numpy.random.Generator
        Path targets and lift times.
    surface_center, normal_out, e_lateral, e_vertical : array-like, shape (3,)
        The silicone surface: centre of the circle, outward normal, and two in-surface axes.
    wall_depth_m : float
        Depth of the virtual wall beneath the surface.
    circle_radius_m : float
        Radius of the outline (20 mm).
    rate_hz : float
        The rate the subject is stepped at (for its filters and delay line; the EM rate on the bench).
    """

    Inputs = SeenTip
    Outputs = MasterPosition

    def __init__(
        self,
        traits: SubjectTraits,
        rng: np.random.Generator,
        *,
        surface_center,
        normal_out,
        e_lateral,
        e_vertical,
        wall_depth_m: float = 0.006,
        circle_radius_m: float = 0.020,
        rate_hz: float = 144.0,
    ):
        self.tr = traits
        self.rng = rng
        self.c = np.asarray(surface_center, dtype=float)
        self.n = np.asarray(normal_out, dtype=float)
        self.e1 = np.asarray(e_lateral, dtype=float)
        self.e2 = np.asarray(e_vertical, dtype=float)
        self.wall = check_positive(wall_depth_m, "wall_depth_m")
        self.R = check_positive(circle_radius_m, "circle_radius_m")
        self.rate_hz = check_positive(rate_hz, "rate_hz")
        self.dt = 1.0 / self.rate_hz
        self.delay_n = max(1, int(round(traits.reaction_time_s / self.dt)))
        self._rng0 = GeneratorSnapshot(rng)
        self.reset()

    def reset(self) -> None:
        """Back to the subject as built: its generator, then the first target and lift time drawn again."""
        self._rng0.restore()
        self.seen = deque(maxlen=self.delay_n)
        self.pos = np.zeros(2)  # intended lateral position (m, in-surface coordinates)
        self.hand = np.zeros(2)  # hand (master) lateral position, second-order follower
        self.hand_v = np.zeros(2)
        self.corr = np.zeros(2)
        self.target = self._new_target()
        self.depth_cmd = -0.005  # start 5 mm in front of the surface
        self.lift_until = -1.0
        self.next_lift = float(self.rng.exponential(1.0 / self.tr.lift_rate_hz))

    def initial_output(self) -> MasterPosition:
        return MasterPosition(NAN3)

    def _new_target(self) -> np.ndarray:
        r = self.tr.reach * self.R * math.sqrt(float(self.rng.uniform()))
        a = float(self.rng.uniform(0.0, 2.0 * math.pi))
        return np.array([r * math.cos(a), r * math.sin(a)])

    def step(self, t: float, inputs: SeenTip) -> MasterPosition:
        dt = self.dt
        tip = np.asarray(inputs.p_tip_seen_world, dtype=float)
        self.seen.append(tip)
        seen = self.seen[0]  # what the monitor showed reaction_time_s ago
        d = seen - self.c
        seen_lat = np.array([d @ self.e1, d @ self.e2])
        # intended path: toward the target at the subject's speed; new target when reached
        to = self.target - self.pos
        dist = math.hypot(*to)
        if dist < 1e-3:
            self.target = self._new_target()
        else:
            self.pos = self.pos + to * min(1.0, self.tr.speed_m_s * dt / dist)
        # reaction: chase the intended position with the seen tip; steer back inside the outline
        if len(self.seen) == self.delay_n:
            err = self.pos - seen_lat
            self.corr = self.corr + self.tr.correction_gain * err * dt
            lim = self.R
            nc = math.hypot(*self.corr)
            if nc > lim:
                self.corr *= lim / nc
            rs = math.hypot(*seen_lat)
            if rs > self.R:  # the seen tip is outside the circle: aim back at the centre
                self.target = self.pos * 0.3
        goal = self.pos + self.corr
        wn = 2.0 * math.pi * self.tr.hand_bandwidth_hz
        acc = wn * wn * (goal - self.hand) - 2.0 * wn * self.hand_v
        self.hand_v = self.hand_v + acc * dt
        self.hand = self.hand + self.hand_v * dt
        # depth: dig (press beyond the wall), with occasional lifts
        if t >= self.next_lift:
            self.lift_until = t + self.tr.lift_s
            self.next_lift = t + self.tr.lift_s + float(self.rng.exponential(1.0 / self.tr.lift_rate_hz))
        goal_depth = 0.002 if t < self.lift_until else self.wall + self.tr.press_depth_m
        rate = 0.02  # m/s: the hand pushes in or lifts at 20 mm/s
        self.depth_cmd += float(np.clip(goal_depth - self.depth_cmd, -rate * dt, rate * dt))
        return MasterPosition(self.c + self.hand[0] * self.e1 + self.hand[1] * self.e2 - self.depth_cmd * self.n)


def check_subject(operator, rate_hz: float) -> SyntheticSubject:
    """``operator`` if it is a subject a bench can step at ``rate_hz`` (Hz), else ValidationError.

    The builders (:func:`~trocar.sim.flexion.bench.build_flexion_diagram`,
    :func:`~trocar.sim.image_guided.bench.build_image_guided_diagram`) add the subject as it is (it is a leaf
    system); its filters were built for its own ``rate_hz``, so it must be the bench's tracker rate.
    """
    if not isinstance(operator, SyntheticSubject):
        raise ValidationError(f"Expected operator a SyntheticSubject (a leaf system), got {type(operator).__name__}")
    if float(rate_hz) != operator.rate_hz:
        raise ValidationError(
            f"Expected the subject built for the bench's rate_hz = {float(rate_hz):g} Hz (its filters assume its own), "
            f"got a subject of rate_hz = {operator.rate_hz:g} Hz"
        )
    return operator
