"""What people watching a live run get: the scene to 3D Slicer, the live Foxglove view, the run's MCAP log.

- the scene over OpenIGTLink (:func:`~trocar.io.igtl.open_scene_publisher`: a client of Slicer's OpenIGTLinkIF
  server, ``--publish``, and/or trocar's own scene server, ``--scene-serve``): the tip, the goal, the wrist with
  its rotation along the shaft, the wall, the tracked surface as POLYDATA, the controller's state;
- the Foxglove view and the MCAP log (:class:`~trocar.io.mcap.LiveView`, one object, two sinks: the WebSocket
  server of ``--foxglove`` and the file of ``--mcap``): every row of the per-tick table, the tracked surface,
  the stereo pair.

Each is fed once per update from the loop's thread and does its work elsewhere (the publisher's and the view's
own threads); a failure is counted, said once, and never stops the loop: they are for people watching.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


class LiveWatch:
    """The live run's watchers (see the module docstring).

    Parameters
    ----------
    publisher : IgtlScenePublisher, optional
    view : LiveView, optional
    say : callable(str)
        Where the one line of a first failure goes.
    """

    def __init__(self, publisher=None, view=None, say: Callable[[str], None] = print):
        self.publisher, self.view, self.say = publisher, view, say
        self.errors: dict[str, int] = {}
        self._last_pair_t = None
        self._surface_world = None  # the latest tracked surface points for the watchers (N x 3, m, world)

    def _failed(self, who: str, exc: BaseException) -> None:
        n = self.errors.get(who, 0) + 1
        self.errors[who] = n
        if n == 1:  # said once, counted in the summary
            self.say(f"live: {who} failed (the loop goes on): {type(exc).__name__}: {exc}")

    def warm_up(self) -> None:
        """The publisher's first POLYDATA costs a second or two of imports and compiles: now, not in the loop."""
        if self.publisher is not None:
            self.publisher.warm_up()

    def update(
        self,
        t: float,
        row: tuple,
        p_tip_world,
        tip_direction_world,
        p_wrist_world,
        wrist_direction_world,
        region,
        control,
        safety,
        wall,
    ) -> None:
        """One update: the row to the view, the scene to the publisher (the tip and its tangent None when the tip
        sample is invalid, the wrist's tangent None before the wrist sensor's first sample; m, world)."""
        if self.view is not None:
            try:
                self.view.row(t, row)
            except Exception as exc:  # noqa: BLE001 - watchers never stop the loop
                self._failed("foxglove view", exc)
        if self.publisher is None:
            return
        surface = self._surface_world
        try:
            self.publisher.publish(
                p_tip_world=p_tip_world,
                tip_direction=tip_direction_world,
                p_tip_desired_world=region.p_tip_adjusted_world,
                p_wrist_world=p_wrist_world,
                wrist_direction=wrist_direction_world,
                wall=wall,
                surface_points_world=surface if surface is not None and len(surface) else None,
                state=safety.state.value,
                fallback=control.fallback or None,
            )
        except Exception as exc:  # noqa: BLE001 - watchers never stop the loop
            self._failed("publish", exc)

    @property
    def wants_surface(self) -> bool:
        """Whether anyone watches (the surface's display points are computed only then)."""
        return self.view is not None or self.publisher is not None

    def surface(self, t: float, points_world, pair=None, calibration=None) -> None:
        """After a surface update: the tracked points (N x 3, m, world; to the publisher at its next update, to
        the view as a grid when they make a square one) and the pair they were tracked on (to the view, with
        the ``calibration``, a :class:`~trocar.bench.StereoCalibration`)."""
        self.surface_dict(t, points_world, pair, calibration_dict(calibration))

    def surface_dict(self, t: float, points_world, pair=None, calibration: dict | None = None) -> None:
        """:meth:`surface` with the calibration already as the view's dict (the watchers' process gets that)."""
        if points_world is not None:
            self._surface_world = np.array(points_world, dtype=float)  # a new object: the publisher sends it
        if self.view is None:
            return
        try:
            pts = self._surface_world if self._surface_world is not None else np.zeros((0, 3))
            k = int(round(np.sqrt(len(pts))))
            if k >= 2 and k * k == len(pts):
                self.view.surface(t, pts.reshape(k, k, 3))
            if pair is not None and pair[0] != self._last_pair_t:
                self._last_pair_t = pair[0]
                self.view.frame(pair[0], pair[1], pair[2], calibration)
        except Exception as exc:  # noqa: BLE001 - watchers never stop the loop
            self._failed("foxglove view", exc)

    def close(self) -> dict:
        """Close both (the view drains its queue and finishes the MCAP file); their counts for the summary."""
        out: dict = {"errors": dict(self.errors)}
        if self.publisher is not None:
            try:
                out["publish"] = dict(self.publisher.summary(), errors=self.errors.get("publish", 0))
            finally:
                self.publisher.close()
        if self.view is not None:
            self.view.close()
            out["foxglove"] = self.view.stats()
        return out


def calibration_dict(cal) -> dict | None:
    """A :class:`~trocar.bench.StereoCalibration` as the view's calibration (SI, world frame; None without one),
    in this process or sent to the watchers' process."""
    if cal is None:
        return None
    cam = cal.camera
    return {
        "f_px": float(cam.f_px),
        "cx_px": float(cam.cx_px),
        "cy_px": float(cam.cy_px),
        "cx_right_px": float(cam.cx_right_px if getattr(cam, "cx_right_px", None) is not None else cam.cx_px),
        "baseline_m": float(cam.baseline_m),
        "center_world": np.asarray(cal.T_world_camera[:3, 3], dtype=float),
        "R_world_cam": np.asarray(cal.T_world_camera[:3, :3], dtype=float),
    }
