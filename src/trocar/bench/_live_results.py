"""``trocar live``'s results: the per-tick table (one row per outer-loop update, the flexion study's column
names) and the run's summary (updates, rate, fallbacks, safety events, latency, the incursion against the
nominal wall when the bench sends the truth)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from trocar._contract import NAN3
from trocar.bench._live_config import LiveGeometry

#: When one update passed each stage, on the executor's clock (s, as ``t_rx_s``, the tip message's receipt: its
#: ``recv``): the tracker's socket seen readable (the poller's callback), its messages decoded (the client pumped
#: and drained), the sample complete (the tracker frame made), the fixture, the controller and the safety monitor
#: stepped, and ``servo_cp`` sent (the command sink's ``t_sent_s``, after the robot encoded and wrote it; NaN when
#: this update sent none). ``t_readable_s`` can be later than ``t_rx_s`` when a burst held two tips: the second
#: one's update reuses the callback's stamps. Stage durations are differences of consecutive columns (docs/live.md,
#: "Where an update's time goes").
STAGE_COLUMNS = (
    "t_readable_s",
    "t_decoded_s",
    "t_sample_s",
    "t_fixture_s",
    "t_controller_s",
    "t_safety_s",
    "t_sent_s",
)

#: The columns of a row of the live table (:func:`table_row`; the ``ticks`` table of a run), in order.
LIVE_COLUMNS = (
    "t_s",
    "t_rx_s",
    "t_tip_sample_s",
    "t_wrist_sample_s",
    "p_tip_true_world",
    "p_tip_measured_world",
    "p_tip_desired_world",
    "p_master_world",
    "p_wrist_measured_world",
    "p_wrist_desired_world",
    "p_wrist_setpoint_world",
    "fallback",
    "safety_state",
    "safety_event",
    "hold",
    "tip_status",
    "latency_ms",
    "conservative",
    "p_wall_world",
    "n_wall_out_world",
    "depth_beyond_enforced_wall_m",
    "depth_beyond_true_wall_m",
    "p_wrist_aligned_world",
    "wrist_alignment_s",
    "port_prior_weight",
    "p_tip_model_world",
    "port_distance_m",
    *STAGE_COLUMNS,
)
#: A row's stage stamps when the update was not stamped (:func:`table_row`'s default).
_NO_STAGES = (math.nan,) * len(STAGE_COLUMNS)
_TEXT = ("fallback", "safety_state", "safety_event", "tip_status")
_FLAGS = ("hold", "conservative")


def table_row(t: float, r, latency_ms: list[float], wall=None, true_wall=None, stages=_NO_STAGES) -> tuple:
    """One row of the table from the ``record`` sink's inputs ``r`` (tracker, robot, region, control, safety,
    command: :class:`~trocar.bench._live_diagram.LiveRecordInputs`) at ``t``; the latency is the newest of
    ``latency_ms`` (NaN before the first ``servo_cp``). ``wall``: the Plane the run enforces at ``t`` (its point
    and allowed-side normal, and the true tip's depth beyond it); ``true_wall``: the bench's true wall (evaluation
    only; None: not streamed), and the true tip's depth beyond it (NaN without); ``stages``: the update's
    :data:`STAGE_COLUMNS` values, in order (NaN: not stamped)."""
    tr, rb, reg, c, so = r.tracker, r.robot, r.region, r.control, r.safety
    p_true = tr.p_tip_true_world
    return (
        t,
        tr.t_rx_s,
        tr.t_tip_s,
        rb.t_wrist_s,
        p_true,
        tr.p_tip_world,
        reg.p_tip_adjusted_world,
        tr.p_master_world,
        rb.p_wrist_world,
        c.p_wrist_desired_world,
        so.p_wrist_setpoint_world,
        c.fallback,
        so.state.value,
        so.event,
        bool(c.hold),
        tr.tip_status,
        latency_ms[-1] if latency_ms else math.nan,
        bool(reg.conservative),
        wall.point if wall is not None else NAN3,
        wall.normal if wall is not None else NAN3,
        _depth_beyond(wall, p_true),
        _depth_beyond(true_wall, p_true),
        rb.p_wrist_aligned_world,
        rb.wrist_alignment_s,
        c.port_prior_weight,
        c.p_tip_model_world,
        c.port_distance_m,
        *stages,
    )


def _depth_beyond(plane, p) -> float:
    """How far ``p`` is beyond ``plane`` on its forbidden side (> 0 inside; NaN without a plane or a point)."""
    if plane is None or p is None:
        return math.nan
    return float(plane.offset - plane.normal @ np.asarray(p, dtype=float))


def live_table(rows: list[tuple], geometry: LiveGeometry, controller: str):
    """The :class:`~trocar.runner.Trace` of ``rows`` (:data:`LIVE_COLUMNS`), with the depth of the true tip beyond the
    nominal wall and whether the measured tip was valid; its scene is the geometry's and the controller's."""
    from trocar.runner import Trace

    cols: dict[str, Any] = {}
    for k, name in enumerate(LIVE_COLUMNS):
        vals = [r[k] for r in rows]
        if name.startswith(("p_", "n_")):
            cols[name] = np.array(vals, dtype=float).reshape(-1, 3)
        else:
            cols[name] = np.array(vals, dtype=str if name in _TEXT else (bool if name in _FLAGS else float))
    p_true = cols["p_tip_true_world"]
    cols["depth_beyond_wall_m"] = (
        np.array([geometry.depth_beyond_wall_m(p) for p in p_true]) if len(p_true) else np.zeros(0)
    )
    cols["tip_valid"] = (
        np.isfinite(cols["p_tip_measured_world"]).all(axis=1) if len(p_true) else np.zeros(0, dtype=bool)
    )
    return Trace.from_arrays(dict(geometry.scene(), controller=controller), cols)


def live_summary(loop, trace) -> dict:
    """Headline numbers of ``loop`` (a :class:`~trocar.bench.LiveLoop` after its run) and its ``trace``."""
    c = trace.columns
    n = len(trace)
    d = c["depth_beyond_wall_m"]
    finite = np.isfinite(d)
    duration = float(loop.executor.t)
    out = {
        "ended": loop.reason,
        "exit_code": loop.exit_code,
        "controller": loop.options.controller,
        "duration_s": duration,
        "updates": n,
        "update_rate_hz": n / duration if duration > 0 else 0.0,
        "servo_sent": loop.servo_sent,
        "servo_failed": loop.servo_failed,
        "tips_superseded": loop.tips_superseded,
        "fallbacks": dict(loop.fallbacks),
        "safety_events": dict(loop.safety_events),
        "safety_state_final": str(c["safety_state"][-1]) if n else None,
        "robot_state_final": loop.robot.last_state.value,
        "robot_fault_reason": loop.robot.fault_reason,
        "fault_monotonic_s": loop.fault_t_monotonic_s,
        "last_fault_reason": loop.last_fault_reason
        if loop.reason is None or not loop.reason.startswith("fault")
        else loop.reason[7:],
        "fault_acknowledged": loop.fault_acknowledged,
        "latency_rx_to_servo_ms": _latency(np.array(loop.latency_ms)),
        "truth_available": bool(finite.any()),
        "igtl_tracker": {k: int(v) for k, v in loop.tracker.stats.items()},
        "publish": (loop.watch_stats or {}).get("publish"),
        "foxglove": (loop.watch_stats or {}).get("foxglove"),
    }
    out["fit"] = _fit_stats(c, n)
    if loop.surface_feed is not None:
        out["surface"] = _surface(loop, c, n)
    if finite.any():
        out["incursion"] = _incursion(d[finite])
    for key, col, wall in (
        ("incursion_enforced", "depth_beyond_enforced_wall_m", "enforced"),
        ("incursion_true", "depth_beyond_true_wall_m", "true"),
    ):
        dd = c[col] if col in c else np.zeros(0)
        ok = np.isfinite(dd)
        if ok.any():
            out[key] = dict(_incursion(dd[ok]), wall=wall)
    return out


def _vec3(c: dict, name: str) -> np.ndarray:
    """A (K, 3) column of a trace (stored as ``<name>_x/_y/_z``)."""
    return np.column_stack([c[f"{name}_{axis}"] for axis in "xyz"])


def _fit_stats(c: dict, n: int) -> dict:
    """What the controller's fit did: its fallback rate, the port prior's weight, the model tip's error against
    the bench's true tip (when streamed), and the wrist alignment's span (ms; > 0 extrapolated forward)."""
    held = c["hold"] if n else np.zeros(0, dtype=bool)
    fitted = ~held
    fb = c["fallback"] if n else np.zeros(0, dtype=str)
    w = c["port_prior_weight"][fitted] if n else np.zeros(0)
    span = 1e3 * c["wrist_alignment_s"][fitted] if n else np.zeros(0)
    err = (
        np.linalg.norm(_vec3(c, "p_tip_model_world") - _vec3(c, "p_tip_true_world"), axis=1)[fitted]
        if n
        else np.zeros(0)
    )
    err = err[np.isfinite(err)]

    def stats(v):
        return (
            {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "max": float(v.max())}
            if v.size
            else None
        )

    return {
        "updates": int(fitted.sum()),
        "fit_failed": int(np.sum(fb == "fit_failed")),
        "fit_failed_pct": 100.0 * float(np.mean(fb[fitted] == "fit_failed")) if fitted.any() else None,
        "tip_invalid": int(np.sum(fb == "tip_invalid")),
        "port_prior_weight": stats(w[np.isfinite(w)]),
        "model_tip_error_mm": stats(1e3 * err),
        "wrist_alignment_ms": stats(span[np.isfinite(span)]),
    }


def _latency(lat: np.ndarray) -> dict:
    """Tracker message received -> ``servo_cp`` sent (ms): median, p99, max, count."""
    return {
        "median": float(np.median(lat)) if lat.size else None,
        "p99": float(np.percentile(lat, 99)) if lat.size else None,
        "max": float(lat.max()) if lat.size else None,
        "n": int(lat.size),
    }


def _surface(loop, c: dict, n: int) -> dict:
    """``--wall tracked``: the surface feed's counts and how often the tracked wall was conservative."""
    return dict(
        loop.surface_feed.stats(),
        conservative_updates=loop.conservative_updates,
        conservative_exits=loop.conservative_exits,
        conservative_final=bool(c["conservative"][-1]) if n else None,
    )


def _incursion(dd: np.ndarray) -> dict:
    """The true tip's depth beyond the nominal wall (``dd``, m, finite samples only)."""
    return {
        "max_depth_mm": 1e3 * max(float(dd.max()), 0.0),
        "time_in_region_pct": 100.0 * float(np.mean(dd > 0)),
        "samples": int(dd.size),
        # the true tip against the bench's fixed (nominal) wall; with a moving surface (bench-sim --surface
        # breathing) see incursion_enforced (the wall the run enforced: the tracked one) and incursion_true (the
        # wall beneath the true moving surface, bench-sim's WallTrueToTracker)
        "wall": "nominal",
    }
