"""A surgical tool rendered by exact ray casting of its axis (Hager et al. IV-C), and its templates.

The tool is a cylinder of :class:`ToolModel` appearance (optionally with two jaws, a dark wrist ring and a
Phong-like highlight) whose axis runs from the centre of its end face toward the shaft. :func:`render_tool`
draws it over a background in one camera of a :class:`~trocar.perception.StereoCamera`: a pixel's ray is
tested against the tool axis segment (closest approach distance vs the radius, axial coordinate of the
closest point in ``[0, L]``), with a one-pixel linear antialiasing ramp across both edges; shading is
Lambertian with the light at the camera (endoscope), plus the highlight for the metal. In steps: the
bounding box of the projected segment (:func:`_tool_box`), the ray-axis geometry per pixel
(:func:`_axis_geometry`), the coverage (:func:`_coverage`), the shading (:func:`_shading`) and the
composite (:func:`_composite`).

:func:`render_templates` renders the calibration-phase templates of the template tracker (IV-C.2). The
sequences that move the tool over tissue are :mod:`trocar.sim.render.tool_sequences`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trocar.perception import StereoCamera
from trocar.perception.tool_pipeline import axis_from_angles, foreshortening

__all__ = [
    "ToolModel",
    "RETINA_TOOL",
    "DAVINCI_TOOL",
    "render_tool",
    "render_templates",
]


@dataclass(frozen=True)
class ToolModel:
    """Appearance of a tool.

    Attributes
    ----------
    radius_m, length_m : float
        Shaft radius and rendered length from the tip, m.
    colour : tuple of float
        Albedo, RGB in 0-255 (grey tools: three equal values).
    specular : float
        Peak highlight added, grey levels (0: matte).
    specular_width : float
        Width of the highlight across the shaft, as a fraction of the radius.
    specular_offset : float
        Position of the highlight across the shaft (-1..1 of the radius).
    jaw_length_m : float
        Length of the two jaws at the tip (0: a plain cylinder).
    jaw_gap : float
        Half-width of the gap between the jaws at roll 0, fraction of the radius (the visible
        gap is ``jaw_gap * |cos(roll)|``).
    ring : tuple of float
        Axial extent ``(start, end)`` in m of a dark wrist ring, and its albedo factor.
    """

    radius_m: float
    length_m: float
    colour: tuple[float, float, float]
    specular: float = 0.0
    specular_width: float = 0.15
    specular_offset: float = 0.3
    jaw_length_m: float = 0.0
    jaw_gap: float = 0.0
    ring: tuple[float, float, float] = (0.0, 0.0, 1.0)


#: The eye-surgery tool: a 2 mm mono-coloured (green) cylinder.
RETINA_TOOL = ToolModel(radius_m=1.0e-3, length_m=0.05, colour=(40.0, 190.0, 90.0))
#: A 5 mm metallic laparoscopic tool with jaws and a dark wrist ring.
DAVINCI_TOOL = ToolModel(
    radius_m=2.5e-3,
    length_m=0.05,
    colour=(150.0, 150.0, 150.0),
    specular=120.0,
    specular_width=0.12,
    specular_offset=0.35,
    jaw_length_m=5e-3,
    jaw_gap=0.35,
    ring=(6.5e-3, 9.0e-3, 0.25),
)


def render_tool(
    camera: StereoCamera,
    background: np.ndarray,
    p_tip_m,
    axis,
    roll_rad: float,
    model: ToolModel,
    *,
    right: bool = False,
    specular_spread: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Render the tool over ``background`` (float, (H, W) or (H, W, 3)) in one camera.

    Parameters
    ----------
    p_tip_m : array-like, shape (3,)
        Centre of the tool's end face, left camera frame, m.
    axis : array-like, shape (3,)
        Unit axis from the tip toward the shaft.
    roll_rad : float
        Roll about the axis (sets the visible jaw gap).
    right : bool
        Render the right camera (centre at ``+B`` along x).
    specular_spread : float
        Multiplies the highlight width (specular dropout: > 3 floods the tool).

    Returns
    -------
    image : ndarray, float64, the shape of ``background``
    coverage : ndarray, (H, W), in [0, 1]
    """
    bg = np.asarray(background, dtype=np.float64)
    H, W = bg.shape[:2]
    P = np.asarray(p_tip_m, dtype=np.float64)
    a = np.asarray(axis, dtype=np.float64)
    box = _tool_box(camera, P, a, model, right, H, W)
    out = bg.copy()
    cov_full = np.zeros((H, W))
    u0, u1, v0, v1 = box
    if u1 <= u0 or v1 <= v0:
        return out, cov_full
    s, signed, px_m, along = _axis_geometry(camera, P, a, right, box)
    w = np.clip(signed / model.radius_m, -1.0, 1.0)
    cov = _coverage(model, roll_rad, s, signed, w, px_m, along)
    albedo, shade, spec = _shading(model, s, w, px_m, along, specular_spread)
    _composite(out, box, cov, albedo, shade, spec, model.colour)
    cov_full[v0:v1, u0:u1] = cov
    return out, cov_full


def _camera_centre(camera: StereoCamera, right: bool) -> tuple[float, float]:
    """The camera's centre along x (0 left, ``+B`` right, m) and its principal point's column (px)."""
    ox = camera.baseline_m if right else 0.0
    cx = camera.cx_right_px if (right and camera.cx_right_px is not None) else camera.cx_px
    return ox, cx


def _tool_box(camera: StereoCamera, P, a, model: ToolModel, right: bool, H: int, W: int):
    """Pixel box ``(u0, u1, v0, v1)`` of the projected axis segment, padded by the radius and 3 px, clipped
    to the image (empty when ``u1 <= u0`` or ``v1 <= v0``)."""
    f = camera.f_px
    Q = P + model.length_m * a
    pts = [camera.pixels(np.array([X[0], X[1], max(X[2], 1e-3)]), right) for X in (P, Q)]  # depth clamped
    pad = model.radius_m * f / max(min(P[2], Q[2]), 1e-3) + 3
    u0 = int(max(0, math.floor(min(pts[0][0], pts[1][0]) - pad)))
    u1 = int(min(W, math.ceil(max(pts[0][0], pts[1][0]) + pad) + 1))
    v0 = int(max(0, math.floor(min(pts[0][1], pts[1][1]) - pad)))
    v1 = int(min(H, math.ceil(max(pts[0][1], pts[1][1]) + pad) + 1))
    return u0, u1, v0, v1


def _axis_geometry(camera: StereoCamera, P, a, right: bool, box):
    """Closest approach between the axis ``P + s a`` and each pixel's ray ``o + t d``, ``d = (dx, dy, 1)``,
    over the box: ``(s, signed, px_m, along)`` -- the axial coordinate of the closest point (m), the signed
    distance of the ray from the axis (m), metres per pixel there, and the foreshortening of the axis."""
    u0, u1, v0, v1 = box
    f = camera.f_px
    ox, cx = _camera_centre(camera, right)
    cy = camera.cy_px
    vv, uu = np.mgrid[v0:v1, u0:u1].astype(np.float64)
    dx = (uu - cx) / f
    dy = (vv - cy) / f
    w0 = P - np.array([ox, 0.0, 0.0])
    b = a[0] * dx + a[1] * dy + a[2]
    c = dx * dx + dy * dy + 1.0
    dd = a @ w0
    e = dx * w0[0] + dy * w0[1] + w0[2]
    den = np.maximum(c - b * b, 1e-12)
    s = (b * e - c * dd) / den
    t = (e - b * dd) / den
    ex = t * dx - (w0[0] + s * a[0])
    ey = t * dy - (w0[1] + s * a[1])
    ez = t - (w0[2] + s * a[2])
    m = np.stack([a[1] * 1.0 - a[2] * dy, a[2] * dx - a[0] * 1.0, a[0] * dy - a[1] * dx], axis=-1)
    mn = np.linalg.norm(m, axis=-1) + 1e-15
    signed = (ex * m[..., 0] + ey * m[..., 1] + ez * m[..., 2]) / mn
    px_m = np.maximum(t, 1e-4) / f  # metres per pixel at the closest point
    along = np.sqrt(np.maximum(1.0 - (b * b) / c, 1e-6))  # foreshortening of the axis
    return s, signed, px_m, along


def _coverage(model: ToolModel, roll_rad: float, s, signed, w, px_m, along):
    """Share of each pixel covered by the tool: the one-pixel ramps across the shaft's edges and its two ends,
    less the gap between the jaws (``jaw_gap * |cos(roll)|`` of the radius, ``w`` the position across the
    shaft in radii)."""
    r = model.radius_m
    cov_r = np.clip((r - np.abs(signed)) / px_m + 0.5, 0.0, 1.0)
    cov_s = np.clip(s * along / px_m + 0.5, 0.0, 1.0) * np.clip((model.length_m - s) * along / px_m + 0.5, 0.0, 1.0)
    cov = cov_r * cov_s
    if model.jaw_length_m > 0 and model.jaw_gap > 0:
        g = model.jaw_gap * abs(math.cos(roll_rad))
        in_jaw = np.clip((model.jaw_length_m - s) * along / px_m + 0.5, 0.0, 1.0)
        gap = np.clip((g - np.abs(w)) * r / px_m + 0.5, 0.0, 1.0)
        cov = cov * (1.0 - in_jaw * gap)
    return cov


def _shading(model: ToolModel, s, w, px_m, along, specular_spread: float):
    """``(albedo, shade, spec)``: the dark wrist ring's albedo, Lambertian shading with the light at the camera,
    and the highlight (grey levels; none on the plastic ring; ``0.0`` for a matte tool)."""
    shade = 0.35 + 0.65 * np.sqrt(np.maximum(1.0 - w * w, 0.0))
    albedo = np.ones_like(s)
    r0, r1, rk = model.ring
    if r1 > r0:
        ring = np.clip((s - r0) * along / px_m + 0.5, 0, 1) * np.clip((r1 - s) * along / px_m + 0.5, 0, 1)
        albedo = albedo * (1.0 - (1.0 - rk) * ring)
    spec = 0.0
    if model.specular > 0:
        sw = model.specular_width * specular_spread
        spec = (
            model.specular
            * min(1.0 + 0.5 * (specular_spread - 1.0), 2.2)
            * np.exp(-(((w - model.specular_offset) / sw) ** 2))
        )
        # the ring is plastic: no highlight there
        if r1 > r0:
            spec = spec * (1.0 - ring)
    return albedo, shade, spec


def _composite(out: np.ndarray, box, cov, albedo, shade, spec, colour) -> None:
    """Blend the shaded tool into ``out`` (in place) over the box by its coverage (RGB, or grey: the
    colour's mean)."""
    u0, u1, v0, v1 = box
    col = np.asarray(colour, dtype=np.float64)
    sub = out[v0:v1, u0:u1]
    if out.ndim == 3:
        tool = (
            (albedo * shade)[..., None] * col[None, None, :] + np.asarray(spec)[..., None]
            if np.ndim(spec)
            else (albedo * shade)[..., None] * col
        )
        out[v0:v1, u0:u1] = sub * (1.0 - cov[..., None]) + tool * cov[..., None]
    else:
        tool = albedo * shade * col.mean() + spec
        out[v0:v1, u0:u1] = sub * (1.0 - cov) + tool * cov


def render_templates(
    camera: StereoCamera,
    model: ToolModel,
    *,
    elevation_edges_deg=(15.0, 26.0, 34.0, 45.0),
    roll_edges_deg=(-5.0, 30.0, 60.0, 95.0),
    depth_ref_m: float = 0.095,
    shape=(72, 56),
    tip_row: int = 10,
    background_level: float = 110.0,
    specular_level: float = 235.0,
):
    """Calibration-phase templates: the tool rendered at the centre of each (elevation, roll) bin.

    The tool's tip is put on the optical axis at ``depth_ref_m`` pointing up the image
    (``phi = -90 deg``), rendered over a flat background, and the canonical window is cut out
    at its exact tip (so the template's tip is at ``tip_row``, centre column); the mask keeps
    pixels fully covered by the tool (coverage > 0.98) and not saturated.

    Returns
    -------
    list of :class:`trocar.perception.tool_template.ToolTemplate`
    """
    from trocar.perception.tool_template import ToolTemplate, warp_scaled_window

    e_edges = np.radians(np.asarray(elevation_edges_deg, dtype=np.float64))
    r_edges = np.radians(np.asarray(roll_edges_deg, dtype=np.float64))
    bg = np.full((camera.height, camera.width), float(background_level))
    P = np.array([0.0, 0.0, float(depth_ref_m)])
    out = []
    for e0, e1 in zip(e_edges[:-1], e_edges[1:]):
        for r0, r1 in zip(r_edges[:-1], r_edges[1:]):
            axis = axis_from_angles(-np.pi / 2, 0.5 * (e0 + e1))
            img, cov = render_tool(camera, bg, P, axis, 0.5 * (r0 + r1), model)
            img = np.clip(img, 0, 255).astype(np.float32)
            uv = camera.pixels(P)
            d = camera.pixels(P + 0.01 * axis) - uv
            ang = float(np.arctan2(d[1], d[0]))
            win = warp_scaled_window(img, uv, ang, 1.0, shape, tip_row)
            cw = warp_scaled_window(cov.astype(np.float32), uv, ang, 1.0, shape, tip_row)
            mask = (cw > 0.98) & (win < specular_level)
            out.append(
                ToolTemplate(
                    win,
                    mask,
                    (float(e0), float(e1)),
                    (float(r0), float(r1)),
                    float(depth_ref_m),
                    int(tip_row),
                    foreshortening(P, axis),
                )
            )
    return out
