"""Overlay of tool estimates on a camera frame (Hager et al. sec. V-A, Fig. 11 and 13).

The paper displays, in the surgeon's console, the tracked tool, the position reported by the
robot kinematics (Fig. 13: "a small ellipse") and the fused estimate.  :func:`draw_tool_overlay`
draws any number of named estimates -- a tip marker, optionally the axis and an uncertainty
ellipse -- on a copy of the frame (pure: array in, array out; writing PNG/GIF files is in
:mod:`trocar.sim.render.tool_sequences`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trocar._optional import require
from trocar.errors import ValidationError

__all__ = ["OverlayMark", "draw_tool_overlay", "DEFAULT_COLOURS", "ellipse_from_covariance"]

#: RGB colours of the usual estimates.
DEFAULT_COLOURS = {
    "truth": (255, 255, 255),
    "vision": (0, 200, 255),
    "kinematics": (255, 60, 60),
    "fused": (255, 230, 0),
}


@dataclass(frozen=True)
class OverlayMark:
    """One estimate to draw.

    Attributes
    ----------
    name : str
        Label (also picks a default colour from :data:`DEFAULT_COLOURS`).
    tip_uv : (2,) pixel; non-finite -> not drawn (e.g. a rejected match).
    angle_rad : float or None
        Axis direction in the image (tip -> shaft); drawn as a 40 px segment.
    cov_uv : (2, 2) or None
        Pixel covariance; its 2-sigma ellipse is drawn.
    colour : RGB tuple or None
    """

    name: str
    tip_uv: tuple
    angle_rad: float | None = None
    cov_uv: np.ndarray | None = None
    colour: tuple | None = None


def ellipse_from_covariance(cov_uv, n_sigma: float = 2.0) -> tuple[tuple[float, float], float]:
    """Half-axes (px) and angle (deg) of the ``n_sigma`` ellipse of a 2x2 covariance."""
    C = np.asarray(cov_uv, dtype=np.float64)
    if C.shape != (2, 2) or not np.all(np.isfinite(C)):
        raise ValidationError(f"Expected a finite (2, 2) pixel covariance, got shape {C.shape}")
    w, V = np.linalg.eigh(0.5 * (C + C.T))
    w = np.maximum(w, 0.0)
    ang = math.degrees(math.atan2(V[1, 1], V[0, 1]))
    return (n_sigma * math.sqrt(w[1]), n_sigma * math.sqrt(w[0])), ang


def draw_tool_overlay(image, marks, *, label: bool = True) -> np.ndarray:
    """Draw ``marks`` on a copy of ``image`` (uint8, grey or RGB); returns an RGB uint8 frame."""
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim not in (2, 3):
        raise ValidationError(f"Expected a uint8 grey or RGB image, got dtype {img.dtype} with shape {img.shape}")
    cv2 = require("cv2", "drawing tool overlays")
    out = np.ascontiguousarray(np.repeat(img[..., None], 3, axis=2) if img.ndim == 2 else img.copy())
    for k, m in enumerate(marks):
        col = tuple(int(c) for c in (m.colour or DEFAULT_COLOURS.get(m.name, (0, 255, 0))))
        u, v = float(m.tip_uv[0]), float(m.tip_uv[1])
        if not (math.isfinite(u) and math.isfinite(v)):
            continue
        c = (int(round(u)), int(round(v)))
        cv2.drawMarker(out, c, col, markerType=cv2.MARKER_CROSS, markerSize=12, thickness=1, line_type=cv2.LINE_AA)
        if m.angle_rad is not None and math.isfinite(m.angle_rad):
            e = (int(round(u + 40 * math.cos(m.angle_rad))), int(round(v + 40 * math.sin(m.angle_rad))))
            cv2.line(out, c, e, col, 1, cv2.LINE_AA)
        if m.cov_uv is not None and np.all(np.isfinite(m.cov_uv)):
            (a, b), ang = ellipse_from_covariance(m.cov_uv)
            cv2.ellipse(out, c, (max(1, int(round(a))), max(1, int(round(b)))), ang, 0, 360, col, 1, cv2.LINE_AA)
        if label:
            cv2.putText(out, m.name, (8, 18 + 16 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.45, col, 1, cv2.LINE_AA)
    return out
