"""A small traced study for the runner's trace tests (``trocar_trace_toy:STUDY``; tests/runner on sys.path)."""

from __future__ import annotations

import numpy as np

from trocar.runner import Study, Trace, TrialOutput

COLUMNS = {
    "t_s": "time (s)",
    "p_tip_true_world_x/_y/_z": "tip (m)",
    "p_tip_desired_world_x/_y/_z": "desired tip (m)",
    "p_wall_world_x/_y/_z": "wall point (m)",
    "n_wall_world_x/_y/_z": "wall normal",
    "depth_beyond_wall_m": "depth (m)",
    "fallback": "fallback",
    "conservative": "flag",
    "safety_state": "state",
}


def _grid(quick: bool, n: int = 4, **_) -> dict:
    return {"i": list(range(n))}


def toy_trace(i: int, rng: np.random.Generator, ticks: int) -> Trace:
    t = np.arange(ticks) / 144.0
    tip = np.cumsum(rng.normal(0.0, 1e-4, (ticks, 3)), axis=0) + np.array([0.3, 0.0, 0.0])
    des = tip + rng.normal(0.0, 1e-5, (ticks, 3))
    des[ticks // 3] = np.nan  # one tick without a desired tip: no pose message there
    n = np.tile([0.0, 0.0, 1.0], (ticks, 1))
    wall = np.tile([0.3, 0.0, -0.006], (ticks, 1)) + np.outer(np.sin(t), [0.0, 0.0, 1e-3])
    fallback = np.where((np.arange(ticks) // 50) % 3 == 1, "tip_invalid", "")
    cons = (np.arange(ticks) // 70) % 2 == 1
    state = np.where(np.arange(ticks) > ticks - 5, "FAULT", "ENABLED")
    scene = {"study": "toy", "p_port_world": [0.1, 0.0, 0.05], "wall_depth_m": 0.006, "wall_moving": True, "index": i}
    return Trace.from_arrays(
        scene,
        {
            "t_s": t,
            "p_tip_true_world": tip,
            "p_tip_desired_world": des,
            "p_wall_world": wall,
            "n_wall_world": n,
            "depth_beyond_wall_m": wall[:, 2] - tip[:, 2],
            "fallback": fallback,
            "conservative": cons,
            "safety_state": state.astype(object),
        },
    )


def _trial(params: dict, rng: np.random.Generator, trace: bool = False):
    i = int(params["i"])
    if i in params.get("fail", []):
        raise RuntimeError(f"trial {i} fails by design")
    rec = {"value": i, "draw": float(rng.standard_normal())}
    if trace:
        return TrialOutput(rec, toy_trace(i, rng, int(params.get("ticks", 300))))
    return rec


def _summarize(rows: list[dict]) -> dict:
    return {"count": len(rows), "draw_sum": float(sum(r["draw"] for r in rows))}


STUDY = Study(
    name="trace-toy",
    description="toy traced study",
    grid=_grid,
    trial=_trial,
    summarize=_summarize,
    options={"n": 4, "ticks": 300, "fail": []},
    trace_columns=COLUMNS,
    trial_timeout_s=60.0,
)
