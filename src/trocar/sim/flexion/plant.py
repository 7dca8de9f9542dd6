"""The physical side of Beasley & Howe's flexion bench (section II-F): its parameters, port, silicone, faults.

World frame: origin on the robot base axis, ``x`` forward (toward the port and the silicone), ``z`` up.

- :class:`BenchConfig` -- every parameter of the bench and its source (``docs/flexion-study.md``);
  :class:`BenchGeometry` -- the port, the silicone's surface and the virtual wall in the world frame.
- :class:`SiliconeTarget` -- the soft silicone (RTV 6166, E = 3.4 kPa) in its Petri dish, facing the
  robot at 740 mm; the tip's interaction is an elastic-plastic spring to an anchor point in the
  material (Dahl-type tearing: the material holds the tip elastically until the spring force reaches
  the tearing force, then the tip cuts through and the anchor follows). Stiffness and tearing force grow
  with the embedded depth. See ``docs/flexion-study.md`` for every parameter and its source.
- :class:`SensorFault` -- a fault of the EM tracker over a time window.
- :class:`PortFriction` -- stick-slip friction of the rod in the port (the wrist's axial compliance).

The rod, the silicone's load and the EM sensors stepped as one block at the tracker rate are
:class:`trocar.sim.flexion.rod_sensors.RodAndSensors`; the diagram built on them is in
:mod:`trocar.sim.flexion.bench`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trocar._validation import check_positive
from trocar.errors import ValidationError
from trocar.instruments import STAINLESS_STEEL_YOUNGS_MODULUS_PA, flexural_rigidity
from trocar.sim.flexion.rod import STEEL_DENSITY_KG_M3, TipLoad
from trocar.sim.flexion.sensors import EMErrorModel

NOISE_AXES = ("3d", "per_axis")
MAX_LATENCY_PERIODS = 4


@dataclass(frozen=True)
class BenchConfig:
    """Parameters of the bench (SI). Sources: P = the paper (II-F), D = data sheet, A = our assumption.

    Attributes
    ----------
    rod_length_m : 0.600 (P)
    rod_diameter_m : 2.38e-3 (P), solid
    youngs_modulus_pa : 193e9 (D: AISI 304/316)
    density_kg_m3 : 7900 (D)
    include_gravity : True (A: the rod's own weight, 0.21 N; the controllers' model ignores it)
    port_x_m : 0.460 (P: gimbal 460 mm in front of the robot base axis)
    silicone_x_m : 0.740 (P: Petri dish facing the robot 740 mm from the base axis)
    rod_inclination_deg : 30 (A: angle of the nominal rod below the horizontal, i.e. from the dish
        normal; negative: the rod rises to the dish). The paper gives no angle; its distances fit any
        inclination with the wrist at ``740 - 600 cos psi`` mm. The flexion study passes its named bench's
        (default ``"identified"``: -30 deg, identified from Straight-Calculate alone by the
        ``flexion-identification`` study; ``"horizontal"``: 0; ``"inclined_30"``: 30); 30 stays the class
        default because the image-guided scene (:mod:`trocar.sim.image_guided.bench`) was built and measured
        with it.
    silicone_modulus_pa : 3.4e3 (P)
    silicone_poisson : 0.5 (A: rubber, incompressible)
    lateral_stiffness_factor : 3.0 (A: lateral stiffness of an embedded rod ``~ 3 E d`` per depth ``d``)
    tear_distance_m : 2.38e-3 (A: the tip tears free after moving one diameter relative to the material)
    dish_depth_m : 0.015 (P: 15 mm deep; the dish bottom is rigid)
    wall_depth_m : 0.006 (P: the virtual wall 6 mm beneath the surface)
    circle_diameter_m : 0.040 (P)
    sensor_rate_hz : 144 (P)
    position_noise_m : 0.13e-3 (P: "measured rms noise")
    angle_noise_rad : 0.00056 (P)
    noise_axes : "3d" (A: the two rms values are the 3-D rms of the position error and of the small
        rotation, so 0.075 mm / 0.32 mrad per axis) or ``"per_axis"`` (each coordinate and each rotation
        component has that rms, as trackers' resolution figures are usually stated). The paper does not say
        which; ``docs/flexion-study.md`` (tracker) discusses both.
    tracker_latency_s : 0 (A: the paper reports none). A sample delivered at an update is the measurement
        taken ``round(latency * sensor_rate_hz)`` tracker periods earlier (whole periods: the pulsed-DC
        tracker's measurements are clocked at its rate), stamped with its measurement time; both sensors are
        measured in the same cycle. Latencies up to 4 periods (27.8 ms) stay inside the controllers' and the
        safety monitor's 30 ms watchdogs.
    tip_sensor_offset_m : 0.020 (P: sensor 20 mm from the tip)
    servo_rate_hz : 1000 (A)
    wrist_natural_frequency_hz, wrist_damping_ratio, wrist_max_speed_m_s : 8, 1, 0.2 (A: lead's WristPDPlant)
    controller_gain : 1.0 (P: eq. (1) has no gain)
    max_wrist_step_m : 5e-3 (A: per 144 Hz update, 0.72 m/s; 1 mm capped the wrist at about 25 mm/s through
        the 8 Hz PD loop and made every controller lag the subject, docs/flexion-study.md)
    straight_tolerance_rad : 3 * 0.00056 * sqrt(2) (A: 3x the noise of the turning angle)
    segments_wrist_side, segments_tip_side : 10, 10 (A: discretisation, verified against the elastica)
    method : "inverse" (P: eq. (1))
    sensor_misalignment_rad : 0 (A: rms per axis of a fixed mounting rotation of each EM sensor on the
        rod, drawn once per trial; the paper reports noise only, so the default is none)
    sensor_errors : EMErrorModel or None : None (the paper's noise only). Static EM-tracker errors
        (field distortion, mounting, estimated registration; :mod:`trocar.sim.flexion.sensors`), drawn
        once per set-up from ``sensor_error_seed`` (the same lab for every trial), not from the trial's
        generator, so the per-sample noise sequence is unchanged.
    sensor_error_seed : 0
    port_friction_coefficient : 0 (A: the paper's "low-friction gimbal"; the hole itself is 2.49 mm x 26 mm in
        Teflon, so Coulomb friction on the rod's axial sliding with a PTFE-on-steel coefficient of about
        0.04-0.3 is plausible). With ``> 0``: stick-slip on the rod's arclength in the port, see
        :class:`PortFriction`.
    wrist_axial_stiffness_n_m : 3500 (A: the robot's servo stiffness along the rod, the compliance that lets
        the rod stick while the servo moves on; order of a Phantom Premium's closed-loop stiffness, range
        1-10 N/mm considered). Used only with port friction.
    wrist_position_source : "em" (today's bench: ``p_w`` of eq. (1) is the EM wrist sensor's position) or
        ``"robot"`` (the robot's own encoder position of the wrist, the frame its PD loop servos in; the EM
        wrist sensor then supplies only the wrist orientation). With static EM errors the two differ: an EM
        wrist bias ``b`` in eq. (1) is re-applied every update by the encoder-servoed inner loop and leaves a
        steady tip offset ``J b`` even for the tracked controllers (docs section 4).
    """

    rod_length_m: float = 0.600
    rod_diameter_m: float = 2.38e-3
    youngs_modulus_pa: float = STAINLESS_STEEL_YOUNGS_MODULUS_PA
    density_kg_m3: float = STEEL_DENSITY_KG_M3
    include_gravity: bool = True
    port_x_m: float = 0.460
    silicone_x_m: float = 0.740
    rod_inclination_deg: float = 30.0
    silicone_modulus_pa: float = 3.4e3
    silicone_poisson: float = 0.5
    lateral_stiffness_factor: float = 3.0
    tear_distance_m: float = 2.38e-3
    dish_depth_m: float = 0.015
    wall_depth_m: float = 0.006
    circle_diameter_m: float = 0.040
    sensor_rate_hz: float = 144.0
    position_noise_m: float = 0.13e-3
    angle_noise_rad: float = 0.00056
    noise_axes: str = "3d"
    tracker_latency_s: float = 0.0
    tip_sensor_offset_m: float = 0.020
    servo_rate_hz: float = 1000.0
    wrist_natural_frequency_hz: float = 8.0
    wrist_damping_ratio: float = 1.0
    wrist_max_speed_m_s: float = 0.2
    controller_gain: float = 1.0
    max_wrist_step_m: float = 5e-3
    straight_tolerance_rad: float = 3 * 0.00056 * math.sqrt(2.0)
    segments_wrist_side: int = 10
    segments_tip_side: int = 10
    method: str = "inverse"
    sensor_misalignment_rad: float = 0.0
    sensor_errors: EMErrorModel | None = None
    sensor_error_seed: int = 0
    wrist_position_source: str = "em"
    port_friction_coefficient: float = 0.0
    wrist_axial_stiffness_n_m: float = 3500.0

    def __post_init__(self):
        if self.wrist_position_source not in ("em", "robot"):
            raise ValidationError(
                f"Expected wrist_position_source in ('em', 'robot'), got {self.wrist_position_source!r}"
            )
        if self.noise_axes not in NOISE_AXES:
            raise ValidationError(f"Expected noise_axes in {NOISE_AXES}, got {self.noise_axes!r}")
        for name in ("tracker_latency_s", "port_friction_coefficient"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValidationError(f"Expected {name} finite and >= 0, got {v!r}")
        if self.tracker_latency_s * self.sensor_rate_hz > MAX_LATENCY_PERIODS + 0.5:
            raise ValidationError(
                f"Expected tracker_latency_s in [0, {MAX_LATENCY_PERIODS / self.sensor_rate_hz:.4g}] s "
                f"({MAX_LATENCY_PERIODS} tracker periods, "
                f"inside the 30 ms watchdogs), got {self.tracker_latency_s!r}"
            )
        check_positive(self.wrist_axial_stiffness_n_m, "wrist_axial_stiffness_n_m")
        check_positive(self.wrist_natural_frequency_hz, "wrist_natural_frequency_hz")
        check_positive(self.lateral_stiffness_factor, "lateral_stiffness_factor")
        check_positive(self.tear_distance_m, "tear_distance_m")

    @property
    def latency_periods(self) -> int:
        """The tracker latency in whole tracker periods."""
        return int(round(self.tracker_latency_s * self.sensor_rate_hz))

    @property
    def EI(self) -> float:
        return flexural_rigidity(self.youngs_modulus_pa, self.rod_diameter_m)

    @property
    def EA(self) -> float:
        return self.youngs_modulus_pa * math.pi * self.rod_diameter_m**2 / 4.0

    @property
    def linear_mass_kg_m(self) -> float:
        return self.density_kg_m3 * math.pi * self.rod_diameter_m**2 / 4.0 if self.include_gravity else 0.0


@dataclass(frozen=True)
class BenchGeometry:
    """Derived positions (m, world): port, silicone surface centre and axes, the nominal wrist and tip."""

    p_port: np.ndarray
    surface_center: np.ndarray
    normal_out: np.ndarray  # unit, out of the silicone (toward the robot)
    e_lateral: np.ndarray  # unit, horizontal in the surface
    e_vertical: np.ndarray  # unit, vertical in the surface
    p_wrist_nominal: np.ndarray  # the wrist that puts the straight rod's tip at the surface centre
    p_tip_nominal: np.ndarray

    @classmethod
    def from_config(cls, cfg: BenchConfig) -> BenchGeometry:
        psi = math.radians(cfg.rod_inclination_deg)
        t = np.array([math.cos(psi), 0.0, -math.sin(psi)])
        port = np.array([cfg.port_x_m, 0.0, 0.0])
        b = (cfg.silicone_x_m - cfg.port_x_m) / math.cos(psi)
        if not (0.0 < b < cfg.rod_length_m):
            raise ValidationError(
                f"Expected the silicone within reach of the rod beyond the port, got {b:.4g} m of {cfg.rod_length_m:g} "
                "m"
            )
        tip = port + b * t
        wrist = port - (cfg.rod_length_m - b) * t
        return cls(
            port,
            tip.copy(),
            np.array([-1.0, 0.0, 0.0]),
            np.array([0.0, 1.0, 0.0]),
            np.array([0.0, 0.0, 1.0]),
            wrist,
            tip,
        )

    def depth(self, p) -> float:
        """Depth (m) of a point beneath the silicone surface (negative outside)."""
        return float(-(np.asarray(p) - self.surface_center) @ self.normal_out)

    def lateral(self, p) -> tuple[float, float]:
        d = np.asarray(p) - self.surface_center
        return float(d @ self.e_lateral), float(d @ self.e_vertical)


class SiliconeTarget:
    """The soft silicone: an elastic-plastic (tearing) spring on the tip, stiffer with depth.

    For embedded depth ``d > 0``: stiffness ``k(d) = k_punch + c E d`` with the flat-punch stiffness
    ``k_punch = 2 E r / (1 - nu^2)`` of the rod's end (radius ``r``, Boussinesq) and ``c E d`` the lateral
    resistance of the embedded length; the spring force ``F_t tanh(s / r_tear)`` (``s`` the tip's
    displacement from the anchor) saturates at the tearing force ``F_t = k r_tear``; once ``s > 2 r_tear``
    the anchor is dragged along (the silicone is cut: damage). The dish bottom at
    ``dish_depth_m`` is a stiff wall (1e4 N/m). Outside (``d <= 0``) there is no force and no anchor.
    The stiffness is frozen at the start of each tick (quasi-static, lagged by one 7 ms tick).
    """

    def __init__(self, cfg: BenchConfig, geometry: BenchGeometry):
        self.cfg, self.geo = cfg, geometry
        E, nu, r = cfg.silicone_modulus_pa, cfg.silicone_poisson, cfg.rod_diameter_m / 2
        self.k_punch = 2.0 * E * r / (1.0 - nu * nu)
        self.k_per_depth = cfg.lateral_stiffness_factor * E
        self.anchor: np.ndarray | None = None
        self.depth_m = -1.0

    def set_time(self, t_s: float) -> None:
        """The tissue's time before a solve: the bench's silicone does not move (no-op; see
        :class:`~trocar.sim.image_guided.scene.BreathingSilicone`)."""

    def load(self) -> TipLoad:
        """Tip load for the next rod solve (from the current anchor and depth)."""
        if self.anchor is None or self.depth_m <= 0.0:
            return TipLoad(np.zeros(3))
        d = min(self.depth_m, self.cfg.dish_depth_m)
        k = self.k_punch + self.k_per_depth * d
        F = np.zeros(3)
        if self.depth_m > self.cfg.dish_depth_m:  # rigid bottom of the dish
            F = 1e4 * (self.depth_m - self.cfg.dish_depth_m) * self.geo.normal_out
        return TipLoad(F, k, self.anchor, self.cfg.tear_distance_m)

    def update(self, p_tip: np.ndarray) -> None:
        """After the solve: move the anchor where the material tore, or create/remove it at the surface."""
        d = self.geo.depth(p_tip)
        self.depth_m = d
        if d <= 0.0:
            self.anchor = None
            return
        if self.anchor is None:  # entering: the material point under the tip at the surface
            self.anchor = p_tip + d * self.geo.normal_out
            return
        r = p_tip - self.anchor
        n = math.sqrt(float(r @ r))
        lim = 2.0 * self.cfg.tear_distance_m  # spring force tanh(2) = 96 % of the tearing force
        if n > lim:
            self.anchor = p_tip - r * (lim / n)


@dataclass(frozen=True)
class SensorFault:
    """A fault of the tip tracker over ``[t_start_s, t_end_s)``.

    kind : {"nan", "freeze", "gap", "wrist_spike"}
        ``"nan"``: the tip sample is NaN; ``"freeze"``: the tip sample repeats its last value with new
        time stamps; ``"gap"``: no new tip sample (the old one, with its old time stamp, stays);
        ``"wrist_spike"``: the wrist position reads ``spike_m`` off along y.
    """

    kind: str
    t_start_s: float
    t_end_s: float
    spike_m: float = 0.02

    def __post_init__(self):
        if self.kind not in ("nan", "freeze", "gap", "wrist_spike"):
            raise ValidationError(f"Expected kind in ('nan', 'freeze', 'gap', 'wrist_spike'), got {self.kind!r}")


class PortFriction:
    """Coulomb friction on the rod's axial sliding in the port (stick-slip), around the frictionless rod solver.

    The rod solver's port (:class:`~trocar.sim.flexion.rod.DiscreteRod`) is a frictionless sliding pin: for a
    given wrist, the rod's arclength ``a`` from the wrist to the port balances the axial forces, and with
    steel's real ``EA`` it is fixed by the wrist's position to within nanometres. A rod held by friction in
    the port can therefore stick only if the wrist yields: the robot's servo is taken as a spring ``k``
    (``wrist_axial_stiffness_n_m``) between where the servo is (``p_servo``, what the encoders read) and where
    the wrist is. Per tracker tick, with the port's normal force ``N`` of the previous solve (lagged one tick,
    like the silicone's stiffness) and ``u`` the unit vector from the servo toward the port:

    - **stick**: the wrist stays where the rod's stuck arclength ``a_s`` puts it on the wrist-port line,
      at distance ``a_s - c`` from the port (``c = a - |p_port - p_wrist|``, the wrist-side segment's bow
      from the previous solve); the servo spring then carries ``k delta`` with
      ``delta = |p_port - p_servo| - (a_s - c)``, which the port holds while ``k |delta| <= mu N``;
    - **slip**: otherwise the rod slides against the kinetic friction ``mu N`` (Coulomb, one coefficient):
      ``delta = sign(delta) mu N / k``, and ``a_s`` becomes the arclength the solve finds.

    The wrist is ``p_servo + delta u``. The friction is axial, so it reaches the tip side of the rod only as an
    axial force, which changes that segment's bending by about ``mu N / (pi^2 EI / b^2)`` (1e-3 here):
    neglected. The servo's compliance under the other rod loads (tissue, weight) is not modelled (the
    bench's wrist is a position source, :class:`trocar.sim.WristPDPlant`); with the default stiffness it
    would move the wrist by at most ``0.34 N / 3.5 N/mm = 0.1 mm``.
    """

    def __init__(self, coefficient: float, stiffness_n_m: float):
        self.mu = float(coefficient)
        self.k = check_positive(stiffness_n_m, "stiffness_n_m")
        self.a_stuck: float | None = None
        self.bow_m = 0.0
        self.normal_force_n = 0.0
        self.sticking = False
        self.delta_m = 0.0
        self.slips = 0
        self.ticks_stuck = 0

    def wrist(self, p_servo: np.ndarray, p_port: np.ndarray) -> np.ndarray:
        """The wrist's true position for a servo position (call once per tick, before the solve)."""
        p_servo = np.asarray(p_servo, dtype=float)
        if self.a_stuck is None:  # first tick: the rod rests where the servo put it
            self.sticking, self.delta_m = False, 0.0
            return p_servo.copy()
        d = p_port - p_servo
        dist = math.sqrt(float(d @ d))
        delta = dist - (self.a_stuck - self.bow_m)
        lim = self.mu * self.normal_force_n / self.k
        self.sticking = abs(delta) <= lim * (
            1.0 + 1e-9
        )  # at the limit (just after a slip, same load): stuck, not a rounding coin flip
        if self.sticking:
            self.ticks_stuck += 1
        else:
            delta = math.copysign(lim, delta)
            self.slips += 1
        self.delta_m = delta
        return p_servo + (delta / dist) * d

    def update(
        self, port_arclength_m: float, port_force_n: np.ndarray, p_wrist: np.ndarray, p_port: np.ndarray
    ) -> None:
        """After the solve: the stuck arclength (kept while sticking), the bow and the port's normal force."""
        if self.a_stuck is None or not self.sticking:
            self.a_stuck = float(port_arclength_m)
        self.bow_m = float(port_arclength_m) - float(np.linalg.norm(np.asarray(p_port) - np.asarray(p_wrist)))
        self.normal_force_n = float(np.linalg.norm(port_force_n))
