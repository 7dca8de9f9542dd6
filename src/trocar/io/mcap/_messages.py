"""The foxglove messages of trocar's scene, built from plain values (pure: no channel, no file, no clock).

Timestamps from simulation time, JSON cells of the ``/state`` table, quaternions (the wall's normal, the
camera's rotation), the port, the wall and its surface, the tracked-surface mesh and the stereo endoscope's
transforms, images and calibrations. ``m`` is the ``foxglove.messages`` module (the ``mcap`` extra), passed
in by the writer (:mod:`trocar.io.mcap._writer`), which decides where and when each message is logged.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from trocar.io.mcap._channels import STATE_SCHEMA_NAME


def ns_from_s(t_s: float) -> int:
    """Log time (ns) of a simulation time (s), rounded to the nearest ns."""
    return int(round(float(t_s) * 1e9))


def plain(v: Any) -> Any:
    """A JSON value of one cell (non-finite floats -> None)."""
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        x = float(v)
        return x if math.isfinite(x) else None
    return str(v)


def quat_z_to(n) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) rotating e_z onto the unit vector ``n`` (the shortest arc)."""
    n = np.asarray(n, dtype=float)
    n = n / np.linalg.norm(n)
    w = 1.0 + n[2]
    if w < 1e-12:  # n = -e_z: half a turn about x
        return (1.0, 0.0, 0.0, 0.0)
    q = np.array([-n[1], n[0], 0.0, w])  # cross(e_z, n), 1 + e_z . n
    q /= np.linalg.norm(q)
    return tuple(float(c) for c in q)


def quat_from_matrix(R) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method: the largest of w, x, y, z first)."""
    R = np.asarray(R, dtype=float)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > max(R[0, 0], R[1, 1], R[2, 2]):
        w = 0.5 * math.sqrt(1.0 + tr)
        x, y, z = (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        x = 0.5 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w, y, z = (R[2, 1] - R[1, 2]) / (4 * x), (R[0, 1] + R[1, 0]) / (4 * x), (R[0, 2] + R[2, 0]) / (4 * x)
    elif R[1, 1] >= R[2, 2]:
        y = 0.5 * math.sqrt(1.0 - R[0, 0] + R[1, 1] - R[2, 2])
        w, x, z = (R[0, 2] - R[2, 0]) / (4 * y), (R[0, 1] + R[1, 0]) / (4 * y), (R[1, 2] + R[2, 1]) / (4 * y)
    else:
        z = 0.5 * math.sqrt(1.0 - R[0, 0] - R[1, 1] + R[2, 2])
        w, x, y = (R[1, 0] - R[0, 1]) / (4 * z), (R[0, 2] + R[2, 0]) / (4 * z), (R[1, 2] + R[2, 1]) / (4 * z)
    q = np.array([x, y, z, w])
    q = q / np.linalg.norm(q)
    return tuple(float(c) for c in (q if q[3] >= 0 else -q))


def state_schema(columns) -> bytes:
    """The JSON schema of the ``/state`` channel: one property a column (number, boolean, string or null)."""
    props = {c: {"type": ["number", "boolean", "string", "null"]} for c in columns}
    return json.dumps({"type": "object", "title": STATE_SCHEMA_NAME, "properties": props}, sort_keys=True).encode()


def timestamp(m, ns: int):
    """A foxglove ``Timestamp`` of a log time in ns."""
    return m.Timestamp(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def vector3(m, p):
    """A foxglove ``Vector3`` of the first three values of ``p``."""
    return m.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def port_entity(m, ns: int, port):
    """The port (fulcrum) as a grey 8 mm sphere in the world frame (``/scene/static``)."""
    return m.SceneEntity(
        timestamp=timestamp(m, ns),
        frame_id="world",
        id="port",
        spheres=[
            m.SpherePrimitive(
                pose=m.Pose(position=vector3(m, port), orientation=m.Quaternion(w=1.0)),
                size=m.Vector3(x=0.008, y=0.008, z=0.008),
                color=m.Color(r=0.6, g=0.6, b=0.6, a=1.0),
            )
        ],
    )


def port_transform(m, ns: int, port):
    """The ``port`` frame: the port's position in the world, unrotated."""
    return m.FrameTransform(
        timestamp=timestamp(m, ns),
        parent_frame_id="world",
        child_frame_id="port",
        translation=vector3(m, port),
        rotation=m.Quaternion(w=1.0),
    )


def _square(m, ns: int, entity_id: str, position, rot, side_m: float, color):
    """A thin square (a 0.2 mm cube of side ``side_m``) in the world frame, one scene entity."""
    return m.SceneEntity(
        timestamp=timestamp(m, ns),
        frame_id="world",
        id=entity_id,
        cubes=[
            m.CubePrimitive(
                pose=m.Pose(position=vector3(m, position), orientation=rot),
                size=m.Vector3(x=side_m, y=side_m, z=0.0002),
                color=color,
            )
        ],
    )


def wall_entities(m, ns: int, p_wall, n_wall, side_m: float, depth_m: float, suffix: str = "") -> list:
    """The virtual wall (a red square of side ``side_m`` through ``p_wall``, normal ``n_wall``) and the
    tissue surface ``depth_m`` beyond it along the normal (``/scene/wall``); with ``suffix`` ``"_true"``, the
    bench's true wall (entities ``wall_true``, ``surface_true``; purple, ``/scene/wall_true``)."""
    qx, qy, qz, qw = quat_z_to(n_wall)
    rot = m.Quaternion(x=qx, y=qy, z=qz, w=qw)
    n = np.asarray(n_wall, dtype=float) / np.linalg.norm(n_wall)
    p_surf = np.asarray(p_wall, dtype=float) + depth_m * n
    wall = m.Color(r=0.9, g=0.1, b=0.1, a=0.35) if not suffix else m.Color(r=0.6, g=0.2, b=0.9, a=0.3)
    return [
        _square(m, ns, "wall" + suffix, p_wall, rot, side_m, wall),
        _square(m, ns, "surface" + suffix, p_surf, rot, side_m, m.Color(r=0.95, g=0.75, b=0.6, a=0.25)),
    ]


def surface_mesh(m, ns: int, grid_world: np.ndarray, identity):
    """The tracked surface, a ``(R, C, 3)`` grid of world points, as a triangle list (two triangles a grid
    cell) in one ``SceneUpdate`` (``/scene/surface``)."""
    g = grid_world
    a, b, c, d = g[:-1, :-1], g[:-1, 1:], g[1:, :-1], g[1:, 1:]
    tri = np.stack([a, b, c, b, d, c], axis=2).reshape(-1, 3)  # two triangles per grid cell
    pts = [m.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in tri]
    return m.SceneUpdate(
        entities=[
            m.SceneEntity(
                timestamp=timestamp(m, ns),
                frame_id="world",
                id="tracked_surface",
                triangles=[
                    m.TriangleListPrimitive(
                        pose=m.Pose(position=m.Vector3(x=0.0, y=0.0, z=0.0), orientation=identity),
                        points=pts,
                        color=m.Color(r=0.2, g=0.7, b=0.9, a=0.45),
                    )
                ],
            )
        ]
    )


def camera_transforms(m, ns: int, cam: dict, identity) -> tuple:
    """The ``camera_left`` frame in the world (``center_world``, ``R_world_cam``) and ``camera_right`` in it
    (``baseline_m`` along its x-axis): ``(left, right)`` FrameTransforms."""
    qx, qy, qz, qw = quat_from_matrix(cam["R_world_cam"])
    left = m.FrameTransform(
        timestamp=timestamp(m, ns),
        parent_frame_id="world",
        child_frame_id="camera_left",
        translation=vector3(m, cam["center_world"]),
        rotation=m.Quaternion(x=qx, y=qy, z=qz, w=qw),
    )
    right = m.FrameTransform(
        timestamp=timestamp(m, ns),
        parent_frame_id="camera_left",
        child_frame_id="camera_right",
        translation=m.Vector3(x=float(cam["baseline_m"]), y=0.0, z=0.0),
        rotation=identity,
    )
    return left, right


def camera_matrix(cam: dict) -> list[list[float]]:
    """The intrinsic matrix ``K`` (px) of ``f_px``, ``cx_px``, ``cy_px``."""
    f, cx, cy = float(cam["f_px"]), float(cam["cx_px"]), float(cam["cy_px"])
    return [[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]]


def right_projection(K, cam: dict) -> list[float]:
    """The right camera's 3x4 projection (row-major), ROS convention: ``Tx = -f B``; its principal point
    ``cx_right_px`` may differ from the left's."""
    cxr = float(cam.get("cx_right_px") if cam.get("cx_right_px") is not None else cam["cx_px"])
    return [
        K[0][0],
        0.0,
        cxr,
        -K[0][0] * float(cam["baseline_m"]),
        0.0,
        K[1][1],
        K[1][2],
        0.0,
        0.0,
        0.0,
        1.0,
        0.0,
    ]


def raw_image(m, ns: int, cam: str, px: np.ndarray):
    """An 8-bit frame (``H x W`` mono8 or ``H x W x 3`` rgb8) of camera ``cam`` as a RawImage."""
    h, w = px.shape[:2]
    enc, step = ("mono8", w) if px.ndim == 2 else ("rgb8", 3 * w)
    return m.RawImage(
        timestamp=timestamp(m, ns),
        frame_id=f"camera_{cam}",
        width=w,
        height=h,
        encoding=enc,
        step=step,
        data=np.ascontiguousarray(px).tobytes(),
    )


def camera_calibration(m, ns: int, cam: str, width: int, height: int, K, P=None):
    """The CameraCalibration of camera ``cam`` (no distortion; ``P = [K | 0]`` unless given)."""
    K = np.asarray(K, dtype=float)
    if P is None:
        P = [K[0, 0], 0.0, K[0, 2], 0.0, 0.0, K[1, 1], K[1, 2], 0.0, 0.0, 0.0, 1.0, 0.0]
    return m.CameraCalibration(
        timestamp=timestamp(m, ns),
        frame_id=f"camera_{cam}",
        width=width,
        height=height,
        distortion_model="plumb_bob",
        D=[0.0] * 5,
        K=[float(v) for v in K.ravel()],
        R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
        P=[float(v) for v in P],
    )
