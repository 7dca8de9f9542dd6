"""How many messages per topic the MCAP writer logs for a trace (:func:`expected_counts`: the documented rules,
checked against the files in the tests)."""

from __future__ import annotations

import numpy as np

from trocar.io.mcap._channels import EVENT_COLUMNS, EVENTS_TOPIC, FRAMES, PORT_TOPIC, STATE_TOPIC, WALLS


def expected_counts(trace) -> dict[str, int]:
    """Messages per topic that :func:`write_trace_mcap` writes for ``trace`` (the documented rules)."""
    cols = trace.columns
    n = len(trace)
    out: dict[str, int] = {}
    if n == 0:
        return out
    for frame, col in FRAMES.items():
        if f"{col}_x" in cols:
            fin = np.isfinite(cols[f"{col}_x"]) & np.isfinite(cols[f"{col}_y"]) & np.isfinite(cols[f"{col}_z"])
            if fin.any():
                out[f"/tf/{frame}"] = int(fin.sum())
    out["/scene/static"] = 1
    if trace.scene.get("p_port_world") is not None:
        out[PORT_TOPIC] = 1
    for topic, (pcol, ncols, _) in WALLS.items():
        ncol = next((c for c in ncols if all(f"{c}_{a}" in cols for a in "xyz")), None)
        if ncol is None or not all(f"{pcol}_{a}" in cols for a in "xyz"):
            continue
        v = np.stack([cols[f"{c}_{a}"] for c in (pcol, ncol) for a in "xyz"], axis=1).astype(float)
        fin = np.isfinite(v).all(axis=1)
        moving = trace.scene.get("wall_moving")
        if moving is None:  # at the first finite wall and at every finite change
            w = v[fin]
            k = int(len(w) > 0) + int(np.count_nonzero((w[1:] != w[:-1]).any(axis=1)))
        else:
            k = int(fin.sum()) if moving else int(fin[0])
        if k:
            out[topic] = k
    out["/scene/rod"] = n
    out[STATE_TOPIC] = n
    ev = 0
    for c in EVENT_COLUMNS:
        if c in cols:
            v = cols[c]
            ev += 1 + int(np.count_nonzero(v[1:] != v[:-1]))
    if ev:
        out[EVENTS_TOPIC] = ev
    frames = getattr(trace, "frames", None)
    if frames is not None and len(frames["t_s"]):
        nf = len(frames["t_s"])
        cam = bool(trace.scene.get("camera"))
        if cam:
            out["/tf/camera_left"] = out["/tf/camera_right"] = 1
        for side in ("left", "right"):
            if side in frames:
                out[f"/camera/{side}/image"] = nf
                if cam:
                    out[f"/camera/{side}/calibration"] = nf
        if "surface_world" in frames:
            g = np.asarray(frames["surface_world"], dtype=float)
            k = (
                int(np.isfinite(g.reshape(nf, -1)).all(axis=1).sum())
                if g.ndim == 4 and g.shape[1] >= 2 and g.shape[2] >= 2
                else 0
            )
            if k:
                out["/scene/surface"] = k
    return out
