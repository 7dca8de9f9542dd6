"""The tool-tracking pipeline (Hager et al. IV-C, Fig. 10): a stereo tool tracker placed by the
prediction of a Kalman filter that fuses it with the robot's kinematics.

Pure: images and kinematic reports in, per-frame estimates out. The trackers are
:mod:`trocar.perception.tool_color` (IV-C.1) and :mod:`trocar.perception.tool_template` (IV-C.2); the
filter is :class:`trocar.perception.kalman.ToolKalmanFilter`.
"""

from __future__ import annotations

import math

import numpy as np

from trocar.perception._stereo_camera import StereoCamera
from trocar.perception._tracker_system import StereoPair, ToolPrediction, ToolTrackerSystem, TrackerInputs
from trocar.perception.kalman import ToolKalmanFilter

__all__ = ["axis_from_angles", "foreshortening", "predicted_image_pose", "track_tool_sequence"]


def axis_from_angles(phi_rad: float, elevation_rad: float) -> np.ndarray:
    """Unit tool axis (tip -> shaft) in the left camera frame from its image-plane angle ``phi``
    (about the optical axis, from +x toward +y) and elevation toward the camera."""
    ce = math.cos(elevation_rad)
    return np.array([ce * math.cos(phi_rad), ce * math.sin(phi_rad), -math.sin(elevation_rad)])


def foreshortening(p_m, axis, right: bool = False, baseline_m: float = 0.0) -> float:
    """Image length per unit axis length, relative: ``|a - (a . r) r|`` for the unit viewing ray
    ``r`` from the camera centre to ``p_m`` (right camera at ``+baseline_m`` along x)."""
    r = np.asarray(p_m, dtype=np.float64) - np.array([baseline_m if right else 0.0, 0.0, 0.0])
    r = r / np.linalg.norm(r)
    a = np.asarray(axis, dtype=np.float64)
    return float(np.linalg.norm(a - (a @ r) * r))


def predicted_image_pose(cam: StereoCamera, p, axis, right: bool):
    """The tool's tip pixel and image-plane axis angle (rad, ``atan2(dv, du)`` toward the shaft) in the left (or
    the right) image of ``cam``, from a 3-D tip ``p`` and unit axis (tip -> shaft), m, left camera frame."""
    uv = cam.pixels(p, right)
    d = cam.pixels(p + 0.01 * axis, right) - uv
    return uv, math.atan2(d[1], d[0])


def track_tool_sequence(
    seq, tracker, *, gate_probability=0.999, q_acc=0.05, q_bias=1e-9, kinematics_noise_mm=0.2, keep_frames: tuple = ()
) -> dict:
    """Track the tool over a stereo sequence with its kinematics (Hager et al. IV-C, Fig. 10).

    The kinematic reports update a :class:`~trocar.perception.kalman.ToolKalmanFilter` at their own
    timestamps; at each video frame the filter's prediction and the kinematic axis angles place the
    tracker's window in both images (:class:`~trocar.perception.ToolPrediction`); a passing match's
    triangulated tip updates the filter unless its Mahalanobis gate rejects it, otherwise the filter
    coasts on the kinematics. The first frame is the user's selection (exact tip and angles; the
    colour tracker is initialised there from the tool masks).

    Parameters
    ----------
    seq
        A tool sequence: ``camera`` (:class:`~trocar.perception.StereoCamera`), ``len(seq)`` frames at
        ``t_s``, ``frame(k) -> (left, right)``, kinematics ``t_kin_s``, ``p_kin_m`` (m, left camera
        frame), ``angles_kin_rad`` (phi, elevation, roll), the first frame's selection ``uv_left``,
        ``angle_left``, ``uv_right``, ``angle_right``, ``p_tip_m`` (index 0 is read), ``colour``
        (a colour tracker: ``tool_masks(0)`` gives its initial masks).
    tracker
        A :class:`~trocar.perception.tool_color.StereoColourTracker` (``seq.colour``) or a
        :class:`~trocar.perception.tool_template.StereoTemplateTracker` with its templates and ``epsilon``.
    gate_probability, q_acc, q_bias, kinematics_noise_mm
        The filter's gate and noise (:class:`~trocar.perception.kalman.ToolKalmanFilter`).
    keep_frames
        Frame indices whose images and marks are returned in ``frames``.

    Returns
    -------
    dict
        ``p_vision`` (NaN where no accepted match), ``p_kin``, ``p_fused`` (n, 3) m; ``uv`` {source: (n, 2)
        px} of the three projected into the left image; ``vision_used`` (bool); ``reason`` (list of str);
        ``offset_m`` (the filter's final kinematic offset); ``frames`` {k: (left, right, marks)}.
    """
    cam = seq.camera
    n = len(seq)
    kf = _filter_for(seq, gate_probability, q_acc, q_bias, kinematics_noise_mm)
    p_vis = np.full((n, 3), np.nan)
    p_kin = np.zeros((n, 3))
    p_fus = np.zeros((n, 3))
    used = np.zeros(n, bool)
    reasons = []
    frames = {}
    block = None
    ik = 0
    m = len(seq.t_kin_s)
    for k in range(n):
        t = float(seq.t_s[k])
        while ik < m and seq.t_kin_s[ik] <= t:
            kf.update_kinematics(float(seq.t_kin_s[ik]), seq.p_kin_m[ik])
            ik += 1
        kf.predict(t)
        jk = max(ik - 1, 0)
        left, right = seq.frame(k)
        pred = _window_prediction(seq, kf, k, seq.angles_kin_rad[jk], tracker, left, right)
        if block is None:  # the tracker as a block (one signature for both trackers), ready after the colour init
            block = ToolTrackerSystem(tracker)
        est = block.step(t, TrackerInputs(StereoPair(t, left, right), pred))
        reason = est.reason
        if est.ok:
            res = kf.update_vision(t, est.p_tip_camera, est.R_camera_m2)
            p_vis[k] = est.p_tip_camera
            used[k] = res.accepted
            if not res.accepted:
                reason = res.reason
        reasons.append(reason)
        p_kin[k] = seq.p_kin_m[jk]
        p_fus[k] = kf.p_m
        if k in keep_frames:
            frames[k] = (left, right, _frame_marks(cam, est, p_kin[k], p_fus[k]))
    return dict(
        p_vision=p_vis,
        p_kin=p_kin,
        p_fused=p_fus,
        uv=_left_pixels(cam, {"vision": p_vis, "kinematics": p_kin, "fused": p_fus}),
        vision_used=used,
        reason=reasons,
        offset_m=kf.b_m,
        frames=frames,
    )


def _filter_for(seq, gate_probability, q_acc, q_bias, kinematics_noise_mm) -> ToolKalmanFilter:
    """The fusion filter of :func:`track_tool_sequence`, started on the sequence's first kinematic report."""
    return ToolKalmanFilter(
        seq.p_kin_m[0],
        t0_s=float(seq.t_kin_s[0]),
        sigma_p0_m=0.01,
        sigma_v0_m_s=0.05,
        sigma_b0_m=0.01,
        q_acc=q_acc,
        q_bias=q_bias,
        r_kinematics=kinematics_noise_mm * 1e-3,
        gate_probability=gate_probability,
    )


def _window_prediction(seq, kf: ToolKalmanFilter, k: int, angles_rad, tracker, left, right) -> ToolPrediction:
    """Where frame ``k``'s tracker window goes: the user's selection on frame 0, else the filter's
    prediction projected with the kinematic axis angles ``(phi, elevation, roll)``; the colour tracker
    is initialised on frame 0, the template tracker gets the depth, angles, search radius (3 sigma of
    the predicted tip, 4-16 px) and foreshortening."""
    cam = seq.camera
    phi, elev, roll = angles_rad
    axis = axis_from_angles(phi, elev)
    if k == 0:  # the user's selection on the first frame
        tl, al, trr, ar = seq.uv_left[0], seq.angle_left[0], seq.uv_right[0], seq.angle_right[0]
    else:
        p_pred = kf.p_m
        tl, al = predicted_image_pose(cam, p_pred, axis, False)
        trr, ar = predicted_image_pose(cam, p_pred, axis, True)
    tl, trr = np.asarray(tl, dtype=np.float64), np.asarray(trr, dtype=np.float64)
    if seq.colour:
        if k == 0:
            sl, sr = seq.tool_masks(0)
            tracker.init(left, right, sl, sr, tl, al, trr, ar)
        return ToolPrediction(tl, float(al), trr, float(ar))
    p_ref = seq.p_tip_m[0] if k == 0 else kf.p_m
    sig_px = math.sqrt(float(np.max(np.diag(kf.position_covariance())))) * cam.f_px / p_ref[2]
    S = 16 if k == 0 else int(np.clip(math.ceil(3 * sig_px) + 2, 4, 16))
    fs = (foreshortening(p_ref, axis), foreshortening(p_ref, axis, True, cam.baseline_m))
    return ToolPrediction(
        tl,
        float(al),
        trr,
        float(ar),
        float(p_ref[2]),
        float(elev),
        float(roll),
        search_px=S,
        foreshortening_left=fs[0],
        foreshortening_right=fs[1],
    )


def _frame_marks(cam, est, p_kin_m, p_fused_m) -> dict:
    """A kept frame's marks in the left image: the vision tip (``None`` if no match), the kinematic
    and fused tips projected, the tracked axis angle."""
    return dict(
        vision=est.tip_left_uv_px if est.ok else None,
        kin=cam.pixels(p_kin_m),
        fused=cam.pixels(p_fused_m),
        angle=est.angle_left_rad,
    )


def _left_pixels(cam, positions_m: dict) -> dict:
    """Each source's (n, 3) tips (m, left camera frame; NaN rows stay NaN) projected into the left image, (n, 2) px."""
    uv = {}
    for name, P in positions_m.items():
        with np.errstate(invalid="ignore", divide="ignore"):
            uv[name] = cam.pixels(P)
    return uv
