"""The channels of trocar's MCAP logs: one list for every study and for ``trocar live`` (stable names).

A trace (:class:`trocar.runner.Trace`) is a per-tick table. Its columns map onto channels by name:

- pose columns ``<name>_x, _y, _z`` (metres, world frame) listed in :data:`FRAMES` become
  ``foxglove.FrameTransform`` messages ``world -> <frame>`` on ``/tf/<frame>`` (identity rotation: the traces
  carry positions), one per tick whose position is finite;
- every other column (scalars, flags, states) becomes one field of the JSON message on ``/state``, one per
  tick (non-finite floats are ``null``);
- :data:`EVENT_COLUMNS` become ``foxglove.Log`` messages on ``/events``, one at the first tick and one at
  every tick where the value changes (a controller fallback taken or cleared, a safety-state change, the
  tracked fixture entering or leaving conservative mode, a hold);
- the scene (``foxglove.SceneUpdate``): ``/scene/static`` once (port, tissue surface), ``/scene/wall`` once,
  or every tick if the trace's wall moves (``scene["wall_moving"]``), ``/scene/rod`` every tick (the rod as a
  line strip wrist -> port -> tip and spheres at the true, measured and desired tips).
- ``/tf/port``: ``world -> port`` once, at the first tick.
- a wall's ``/scene/wall`` (and bench-sim's true wall, ``/scene/wall_true``): once if ``scene["wall_moving"]`` is
  false, every tick if it is true, and, when the scene does not say (``trocar live``), at the first tick and at
  every tick where the wall changed (the tracked wall moves, the nominal one does not).

A trace's camera ``frames`` (and a live loop's :meth:`~trocar.io.mcap.McapSink.image`) become
``/camera/<side>/image`` (``foxglove.RawImage``, mono8 or rgb8) with ``/camera/<side>/calibration``
(``foxglove.CameraCalibration``) per frame, ``/tf/camera_left`` (world -> camera_left) and
``/tf/camera_right`` (camera_left -> camera_right) once, and the tracked surface as a triangle mesh on
``/scene/surface`` per frame where it was tracked.
"""

from __future__ import annotations

#: frame id -> the trace's position column (``<column>_x/_y/_z``)
FRAMES: dict[str, str] = {
    "tip": "p_tip_true_world",
    "tip_measured": "p_tip_measured_world",
    "tip_desired": "p_tip_desired_world",
    "tip_used": "p_tip_used_world",
    "master": "p_master_world",
    "wrist": "p_wrist_world",
    "wrist_measured": "p_wrist_measured_world",
    "wrist_setpoint": "p_wrist_setpoint_world",
}
#: wall topic -> (its point column, its normal columns: the first present is used, the entity id suffix); the
#: study traces' normal is ``n_wall_world``, ``trocar live``'s ``n_wall_out_world`` (the allowed-side normal of the
#: wall it enforced); ``/scene/wall_true`` is the bench's true wall (bench-sim's truth, evaluation only)
WALLS: dict[str, tuple[str, tuple[str, ...], str]] = {
    "/scene/wall": ("p_wall_world", ("n_wall_world", "n_wall_out_world"), ""),
    "/scene/wall_true": ("p_wall_true_world", ("n_wall_true_world",), "_true"),
}
#: columns that are positions but not frames (the walls' points and normals: the scene uses them)
SCENE_VECTORS = tuple(dict.fromkeys(c for p, ns, _ in WALLS.values() for c in (p, *ns)))
#: columns whose changes are events (``/events``), with the level of a non-default value
EVENT_COLUMNS: dict[str, str] = {
    "tip_valid": "warning",
    "fallback": "warning",
    "safety_state": "error",
    "safety_event": "warning",
    "conservative": "warning",
    "hold": "warning",
    "fixture_mode": "info",
}
STATE_TOPIC = "/state"
EVENTS_TOPIC = "/events"
PORT_TOPIC = "/tf/port"
SCENE_TOPICS = ("/scene/static", "/scene/wall", "/scene/rod")
STATE_SCHEMA_NAME = "trocar.State"
#: topic -> schema name, for the channels a study trace can produce (images: only when a loop supplies them)
SCHEMAS: dict[str, str] = {
    **{f"/tf/{f}": "foxglove.FrameTransform" for f in FRAMES},
    PORT_TOPIC: "foxglove.FrameTransform",
    **{t: "foxglove.SceneUpdate" for t in SCENE_TOPICS},
    STATE_TOPIC: STATE_SCHEMA_NAME,
    EVENTS_TOPIC: "foxglove.Log",
    # a trace with camera frames (the image-guided study's endoscope) or a live loop's images
    "/tf/camera_left": "foxglove.FrameTransform",
    "/tf/camera_right": "foxglove.FrameTransform",
    "/camera/left/image": "foxglove.RawImage",
    "/camera/right/image": "foxglove.RawImage",
    "/camera/left/calibration": "foxglove.CameraCalibration",
    "/camera/right/calibration": "foxglove.CameraCalibration",
    "/scene/surface": "foxglove.SceneUpdate",
    # bench-sim's live view (its truth): the true wall beneath the moving surface
    "/scene/wall_true": "foxglove.SceneUpdate",
}
#: topics whose latest message a live view sends again to a client that subscribes late (they change rarely)
LATCHED_TOPICS = ("/scene/static", PORT_TOPIC, "/tf/camera_left", "/tf/camera_right")


def frame_topic(frame: str) -> str:
    return f"/tf/{frame}"
