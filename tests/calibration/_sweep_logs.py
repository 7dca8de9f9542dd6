"""An independent generator of homing sweep logs, written for the tests of ``analyse_log``.

Not the tendon bench (``trocar.sim.homing.bench``, on which the state machine was designed): no
time stepping, no servo model. The log is built kinematically, sweep by sweep, from closed-form
piecewise-linear current profiles along the motor position:

- Motor kinematics: rests, then sweeps at a constant speed ``speed_deg_s`` reached with a constant
  acceleration (assumption: 2000 deg/s^2, of the order of the MX-106 profile acceleration); a sweep
  ends (reverses, or holds) when the current has risen ``stop_rise_a`` above free motion, or holds
  at ``current_limit_a`` for ``stall_s`` (current-based position mode, Yi 4.2.3).
- Transmission (lumped, Yi 2.2.1 and docs/homing.md): backlash half width ``b``, tendon stiffness
  ``k_d`` per direction, sheath friction ``tau_d = K_t (L_d - I0)`` (Yi 4.2.4). In free sliding the
  motor leads the distal pulley by ``lag_d = b + tau_d / k_d``; the tip meets wall ``d`` at motor
  position ``wall_d + d lag_d``. In contact the current rises with the series stiffness of tendon
  and wall, ``s_d = k_d k_w / (k_d + k_w) / K_t``.
- Free-motion current ``L_d(q) = L_d + g_d (q - home)`` (direction signed; the capstan friction
  varies along the sweep), after a reversal the transient of the tendons unloading (series
  stiffness, then tendon), crossing the backlash at ``I0`` and reloading (tendon stiffness).
- Measurement: Gaussian current noise ``noise_a`` quantised to 3.36 mA, position quantised to
  4096 ticks per turn; raw registers as logged by trocar (u32 position, u16 current) with a
  multi-turn offset, or single-turn (wrapping at 4096), or degrees and amperes.

The true home is ``home_deg``: the motor position at which the distal pulley is centred between
the walls with the transmission unloaded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

KT_NM_PER_A = 1.27  # Yi 4.1.1
I0_A = 0.4  # Yi 4.2.4
DEG_PER_TICK = 360.0 / 4096
A_PER_UNIT = 3.36e-3
ACCEL_DEG_S2 = 2000.0  # assumption


@dataclass(frozen=True)
class SweepLogSpec:
    home_deg: float = 0.0
    half_width_deg: float = 45.0
    backlash_deg: float = 0.5  # half width b
    level_a: tuple[float, float] = (0.6, 0.6)  # free current at home toward +, toward -
    level_slope_a_per_deg: tuple[float, float] = (0.0, 0.0)
    stiffness_nm_per_rad: tuple[float, float] = (2.88, 2.88)
    wall_ratio: float = 20.0  # k_wall / k
    speed_deg_s: float = 10.0
    rate_hz: float = 100.0
    jitter: float = 0.0  # uniform timing jitter, fraction of the period
    noise_a: float = 0.02
    sweeps: int = 2  # number of contact sweeps (alternating)
    first_direction: int = 1
    start_deg: float | None = None  # default: home
    lead_in_s: float = 0.0
    rest_between_s: float = 0.0
    trail: str = "none"  # "none", "rest" (hold at the last wall), "home" (move to home, then rest)
    trail_s: float = 0.5
    stop_rise_a: float = 0.9
    current_limit_a: float | None = None
    stall_s: float = 0.0
    rest_current_a: float = 0.05
    register: str = "multi"  # "multi" (u32, offset turns), "single" (wraps at 4096), "si"
    offset_ticks: int = 0
    current_sign: int = 1
    goal: bool = True
    speeds_deg_s: tuple[float, ...] = field(default=())  # per sweep (overrides speed_deg_s)


def random_spec(rng: np.random.Generator, **overrides) -> SweepLogSpec:
    """A random log: 5-30 deg/s, 50-200 Hz, 20-60 mA, 1-3 pairs, either wall first; a third stall at a current limit.

    Free levels 0.5-0.85 A (Yi 4.2.3: 0.5, 0.7, 0.8 A), the sheath friction ``L - I0`` and the tendon stiffness
    asymmetric by up to +/-15 % between the directions (assumption, docs/homing.md parameter table).
    """
    k = float(np.exp(rng.uniform(math.log(2.0), math.log(12.0))))
    asym = rng.uniform(-0.15, 0.15, size=2)
    level = float(rng.uniform(0.5, 0.85))
    pairs = int(rng.integers(1, 4))
    spec = SweepLogSpec(
        home_deg=float(rng.uniform(-170.0, 170.0)),
        half_width_deg=float(rng.uniform(35.0, 60.0)),
        backlash_deg=float(rng.uniform(0.0, 1.0)),
        # the asymmetry is the sheath friction's, tau_d = K_t (L_d - I0) (Do et al. 2014 via docs/homing.md: +/-15 %);
        # I0 is the motor's own no-load current, the same both ways
        level_a=(I0_A + (level - I0_A) * (1 + asym[0]), I0_A + (level - I0_A) * (1 - asym[0])),
        level_slope_a_per_deg=tuple(float(x) for x in rng.uniform(-1e-3, 1e-3, size=2)),
        stiffness_nm_per_rad=(k * (1 + asym[1]), k * (1 - asym[1])),
        wall_ratio=float(rng.uniform(10.0, 50.0)),
        speed_deg_s=float(rng.uniform(5.0, 30.0)),
        rate_hz=float(rng.uniform(50.0, 200.0)),
        jitter=float(rng.choice([0.0, 0.1])),
        noise_a=float(rng.uniform(0.02, 0.06)),
        sweeps=2 * pairs,
        first_direction=int(rng.choice([-1, 1])),
        lead_in_s=float(rng.choice([0.0, rng.uniform(0.2, 1.0)])),
        rest_between_s=float(rng.choice([0.0, rng.uniform(0.05, 0.5)])),
        trail=str(rng.choice(["none", "rest", "home"])),
        stop_rise_a=float(rng.uniform(0.4, 1.0)),
        register=str(rng.choice(["multi", "single", "si"])),
        offset_ticks=int(rng.integers(-3, 4)) * 4096 + int(rng.integers(0, 4096)),
        goal=bool(rng.integers(0, 2)),
    )
    if rng.uniform() < 1.0 / 3.0:  # current-based position mode: held at the current limit for a while
        spec = replace(
            spec,
            current_limit_a=float(max(spec.level_a) + spec.stop_rise_a * rng.uniform(0.6, 0.95)),
            stall_s=float(rng.uniform(0.2, 1.0)),
        )
    start = spec.home_deg + float(rng.uniform(-0.5, 0.5)) * spec.half_width_deg
    return replace(spec, start_deg=start, **overrides)


def _lag_deg(spec: SweepLogSpec, d: int, level_a: float) -> float:
    k = spec.stiffness_nm_per_rad[0 if d > 0 else 1]
    tau = KT_NM_PER_A * (level_a - I0_A)
    return spec.backlash_deg + math.degrees(tau / k)


def _level(spec: SweepLogSpec, d: int, q_deg):
    j = 0 if d > 0 else 1
    return spec.level_a[j] + spec.level_slope_a_per_deg[j] * (np.asarray(q_deg, float) - spec.home_deg)


def _slopes(spec: SweepLogSpec, d: int) -> tuple[float, float]:
    """(tendon, series tendon+wall) slopes of the current against motor position, A/deg."""
    k = spec.stiffness_nm_per_rad[0 if d > 0 else 1]
    kw = spec.wall_ratio * k
    return math.radians(k / KT_NM_PER_A), math.radians(k * kw / (k + kw) / KT_NM_PER_A)


def onset_deg(spec: SweepLogSpec, d: int) -> float:
    """Motor position at which the tip touches wall ``d`` (the true onset)."""
    wall = spec.home_deg + d * spec.half_width_deg
    q = wall
    for _ in range(5):
        q = wall + d * _lag_deg(spec, d, float(_level(spec, d, q)))
    return q


def generate(spec: SweepLogSpec, rng: np.random.Generator) -> dict:
    """Build the log: ``{"time_s", "present_position", "present_current", "goal_position", "truth"}``.

    Positions/goals are raw ticks (u32, or single-turn) or degrees (``register="si"``), currents raw
    u16 or amperes. ``truth`` has ``home_deg``, ``onsets_deg``, ``rise_samples`` (per contact sweep).
    """
    period = 1.0 / spec.rate_hz
    # phases: (duration, q(tau) function, y(tau) direction-signed current function, direction, goal)
    phases = []
    q_now = spec.home_deg if spec.start_deg is None else spec.start_deg
    rest_i = spec.rest_current_a
    phases.append(("rest", spec.lead_in_s, q_now, 0, rest_i, q_now))
    d = spec.first_direction
    prev = None  # (direction, end current, tendon slope, series slope, free level)
    rise_info = []
    for k in range(spec.sweeps):
        v = spec.speeds_deg_s[k] if spec.speeds_deg_s else spec.speed_deg_s
        s_t, s_w = _slopes(spec, d)
        q_on = onset_deg(spec, d)
        L_on = float(_level(spec, d, q_on))
        i_lim = spec.current_limit_a
        y_stop = L_on + spec.stop_rise_a
        stall = i_lim is not None and i_lim < y_stop
        y_top = i_lim if stall else y_stop
        u0 = d * q_now
        u_on = d * q_on
        u_end = u_on + (y_top - L_on) / s_w
        if u_end <= u0 + 5.0:
            raise ValueError("start too close to the wall for this generator")
        # transient breakpoints along u from u0 (piecewise linear current, direction signed)
        pts_u = [u0]
        if prev is None:
            # from rest: somewhere inside the hysteresis band (half the backlash left), then loading
            pts_y = [I0_A]
            pts_u.append(u0 + spec.backlash_deg)
            pts_y.append(I0_A)
        else:
            _, y_end, st_p, sw_p, L_p = prev
            pts_y = [2 * I0_A - y_end]
            pts_u.append(pts_u[-1] + max(y_end - L_p, 0.0) / sw_p)
            pts_y.append(2 * I0_A - L_p)
            pts_u.append(pts_u[-1] + (L_p - I0_A) / st_p)
            pts_y.append(I0_A)
            pts_u.append(pts_u[-1] + 2 * spec.backlash_deg)
            pts_y.append(I0_A)
        L_start = float(_level(spec, d, d * pts_u[-1]))
        pts_u.append(pts_u[-1] + (L_start - I0_A) / s_t)
        pts_y.append(L_start)
        if pts_u[-1] >= u_on - 1.0:
            raise ValueError("transient reaches the wall")
        phases.append(("sweep", d, v, u0, u_end, (np.array(pts_u), np.array(pts_y)), u_on, L_on, s_w))
        rise_info.append((d, u_on, u_end, v))
        q_now = d * u_end
        if stall and spec.stall_s > 0:
            phases.append(("rest", spec.stall_s, q_now, d, y_top, q_now + d * 20.0))
        if spec.rest_between_s > 0 and k < spec.sweeps - 1:
            phases.append(("rest", spec.rest_between_s, q_now, d, y_top, q_now))
        prev = (d, y_top, s_t, s_w, L_on)
        d = -d
    if spec.trail == "rest":
        phases.append(("rest", spec.trail_s, q_now, prev[0], prev[1], q_now))
    elif spec.trail == "home":
        _, y_end, st_p, sw_p, L_p = prev
        s_t, _ = _slopes(spec, d)
        u0 = d * q_now
        pts_u = [u0, u0 + max(y_end - L_p, 0) / sw_p, 0.0, 0.0, 0.0]
        pts_u[2] = pts_u[1] + (L_p - I0_A) / st_p
        pts_u[3] = pts_u[2] + 2 * spec.backlash_deg
        L_s = float(_level(spec, d, d * pts_u[3]))
        pts_u[4] = pts_u[3] + (L_s - I0_A) / s_t
        pts_y = [2 * I0_A - y_end, 2 * I0_A - L_p, I0_A, I0_A, L_s]
        u_end = d * spec.home_deg
        phases.append(
            (
                "sweep",
                d,
                spec.speed_deg_s,
                u0,
                max(u_end, u0 + 1.0),
                (np.array(pts_u), np.array(pts_y)),
                np.inf,
                0.0,
                1.0,
            )
        )
        q_now = d * max(u_end, u0 + 1.0)
        phases.append(("rest", spec.trail_s, q_now, 0, rest_i, q_now))

    # sample every phase
    ts, qs, ys, gs = [], [], [], []
    t0 = 0.0
    rise_samples = []
    for ph in phases:
        if ph[0] == "rest":
            _, dur, q, dd, y, goal = ph
            if dur <= 0:
                continue
            tau = _times(t0, dur, period, spec.jitter, rng)
            ts.append(tau)
            qs.append(np.full(tau.size, q))
            ys.append(np.full(tau.size, (dd if dd else 1) * y))
            gs.append(np.full(tau.size, goal))
            t0 += dur
        else:
            _, dd, v, u0, u_end, (pu, py), u_on, L_on, s_w = ph
            tr = v / ACCEL_DEG_S2
            d_acc = 0.5 * ACCEL_DEG_S2 * tr * tr
            if u_end - u0 > d_acc:
                dur = tr + (u_end - u0 - d_acc) / v
            else:
                dur = math.sqrt(2 * (u_end - u0) / ACCEL_DEG_S2)
            tau = _times(t0, dur, period, spec.jitter, rng)
            rel = tau - t0
            u = np.where(rel < tr, u0 + 0.5 * ACCEL_DEG_S2 * rel**2, u0 + d_acc + v * (rel - tr))
            u = np.minimum(u, u_end)
            y = np.interp(u, pu, py)
            freei = u > pu[-1]
            y = np.where(freei, _level(spec, dd, dd * u), y)
            con = u > u_on
            y = np.where(con, L_on + s_w * (u - u_on), y)
            if np.isfinite(u_on):
                rise_samples.append(int(np.count_nonzero(con)))
            ts.append(tau)
            qs.append(dd * u)
            ys.append(dd * y)
            gs.append(np.full(tau.size, dd * (u0 + 200.0)))
            t0 += dur
    t = np.concatenate(ts)
    q = np.concatenate(qs)
    i_true = np.concatenate(ys) * spec.current_sign
    g = np.concatenate(gs)
    i_meas = np.round((i_true + rng.normal(0.0, spec.noise_a, t.size)) / A_PER_UNIT)
    ticks = np.round(q / DEG_PER_TICK).astype(np.int64) + spec.offset_ticks
    gticks = np.round(g / DEG_PER_TICK).astype(np.int64) + spec.offset_ticks
    out = {"time_s": np.round(t, 6)}
    if spec.register == "si":
        out["present_position"] = (ticks - spec.offset_ticks) * DEG_PER_TICK
        out["present_current"] = i_meas * A_PER_UNIT
        out["goal_position"] = (gticks - spec.offset_ticks) * DEG_PER_TICK
        home_out = spec.home_deg
    else:
        mod = 2**32 if spec.register == "multi" else 4096
        out["present_position"] = np.mod(ticks, mod).astype(float)
        out["present_current"] = np.mod(i_meas.astype(np.int64), 2**16).astype(float)
        out["goal_position"] = np.mod(gticks, mod).astype(float)
        home_out = spec.home_deg + spec.offset_ticks * DEG_PER_TICK
    if not spec.goal:
        out["goal_position"] = None
    out["truth"] = {
        "home_deg": home_out,
        "onsets_deg": (onset_deg(spec, 1), onset_deg(spec, -1)),
        "rise_samples": rise_samples,
        "home_frame_offset_deg": home_out - spec.home_deg,
    }
    return out


def _times(t0: float, dur: float, period: float, jitter: float, rng: np.random.Generator) -> np.ndarray:
    n = max(int(math.floor(dur / period)), 1)
    tau = t0 + (np.arange(n) + 0.5) * period
    if jitter > 0:
        tau = tau + rng.uniform(-jitter / 2, jitter / 2, n) * period
    return tau


def home_error_deg(result_home_deg: float, truth: dict) -> float:
    """Signed error, modulo whole turns (a single-turn register only knows the home modulo 360 deg)."""
    e = result_home_deg - truth["home_deg"]
    return float(e - 360.0 * round(e / 360.0))
