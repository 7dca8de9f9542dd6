"""Before ``trocar live``'s clock starts: the compiled kernels its loop runs are compiled (or loaded from numba's
cache) on synthetic inputs, so that a cold cache does not cost the first ticks (1.5-4.5 s on a loaded machine:
a lost tracker).

- :func:`warm_up_codec`: the OpenIGTLink codec (a TRANSFORM round trip);
- :func:`warm_up_surface`: the surface tracker (``--wall tracked``) and the IMAGE codec;
- :func:`warm_up_controller`: the tip controller's flexed fit, Jacobian and straight fallback.
"""

from __future__ import annotations

import math

import numpy as np

from trocar.bench._live_geometry import LiveGeometry

__all__ = ["warm_up_codec", "warm_up_controller", "warm_up_surface"]


def warm_up_codec() -> None:
    """Encode and decode one TRANSFORM (header version 2, with metadata): the codec's kernels."""
    from trocar.io.igtl import Message, Transform, decode, encode

    decode(
        encode(Message("WarmUp", Transform(np.eye(4)), header_version=2, metadata={"TransformStatus": "OK"}))
    )  # the codec's kernels


def warm_up_surface() -> None:
    """The surface tracker's kernels on a synthetic textured pair (a throwaway tracker): its first update
    takes 0.25-0.45 s cold, against 1.5 ms warm, and must not happen inside the loop."""
    from trocar.io.igtl import Image, Message, decode, encode
    from trocar.perception import SurfaceTracker

    tex = np.random.default_rng(0).integers(0, 256, (120, 200)).astype(np.uint8)  # a fixed pattern, not a trial's draw
    # a fronto-parallel plane at 24 px disparity (right = left shifted); C-contiguous and writable as SurfaceFeed
    # hands them over (numba compiles one kernel per array layout: a view here would warm up the wrong one)
    left, right = np.ascontiguousarray(tex[:, 24:184]), np.ascontiguousarray(tex[:, :160])
    decode(encode(Message("WarmUp", Image.from_array(left), header_version=2)))
    tr = SurfaceTracker((30, 8, 104, 104), knots=(6, 6), disparity_range=(-32.0, -16.0), levels=2)
    for _ in range(2):
        tr.update(left, right)


def warm_up_controller(controller, geometry: LiveGeometry) -> dict:
    """Step ``controller`` on synthetic samples of ``geometry``'s rod, resetting it after each; returns the
    fallbacks seen (``{}`` when the wrist's start is not within a rod's length of the port).

    The samples: a rod through the port bent by a small port force (the small-deflection beam of eq. (5)-(6):
    end slopes ``beam_slope``), which the flexed model fits, a straight one (the port prior's rigid answer), and
    one whose tip tangent points back along the shaft, an invalid sample (``fit_failed``: the straight fallback).
    """
    from trocar.control import TipControllerInputs
    from trocar.instruments._flexible import beam_slope

    g = geometry
    p_w = (
        g.p_wrist_initial_world
        if g.p_wrist_initial_world is not None
        else g.p_port_world + 0.5 * g.rod_length_m * g.normal_out_world
    )
    a = float(np.linalg.norm(g.p_port_world - p_w))
    if not 0.0 < a < g.rod_length_m:
        return {}
    ex = (g.p_port_world - p_w) / a
    ey = np.cross([0.0, 0.0, 1.0], ex)
    if np.linalg.norm(ey) < 0.1:
        ey = np.cross([1.0, 0.0, 0.0], ex)
    ey /= np.linalg.norm(ey)
    seen: dict[str, int] = {}
    for k, force_n in enumerate((0.2, 0.0, 0.5)):
        s0, sL = beam_slope([0.0, g.rod_length_m], a, force_n, g.rod_length_m, g.EI_n_m2)
        t_w = (ex + s0 * ey) / math.hypot(1.0, s0)
        t_t = (ex + sL * ey) / math.hypot(1.0, sL)
        if force_n == 0.0:
            t_t = -t_t  # a tip tangent pointing back along the shaft: an invalid sample, the straight fallback
        p_t = p_w + g.rod_length_m * ex
        out = controller.step(
            1e-3 * k,
            TipControllerInputs(
                p_t + 1e-3 * ex, p_w, t_w, g.p_port_world, p_t + 1e-6 * k * ey, t_t, 1e-3 * k, 1e-3 * k
            ),
        )
        seen[out.fallback or "none"] = seen.get(out.fallback or "none", 0) + 1
        controller.reset()
    return seen
