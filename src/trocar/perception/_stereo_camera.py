"""Rectified stereo camera: pinhole intrinsics, baseline, disparity <-> 3-D, rectification.

Disparity convention (Hager et al., section IV-B): the left pixel ``(u, v)`` and the right
pixel ``(u + d, v)`` are projections of the same 3-D point.  For a rectified pair whose right
camera sits at ``+B`` along the left camera's x axis (the usual layout), a point at depth
``Z`` in the left camera frame projects to

    u_L = f X / Z + c_x,        u_R = f (X - B) / Z + c_x',

so ``d = u_R - u_L = -f B / Z + (c_x' - c_x)``: in the paper's convention disparities are
*negative* for a scene in front of the cameras.  OpenCV (``StereoBM``, ``StereoSGBM``,
``reprojectImageTo3D``) uses the opposite sign, left ``x`` matching right ``x - d_cv``, so
``d = -d_cv`` (and ``d_cv`` from the block matchers is fixed point, scaled by 16).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar._optional import require
from trocar._validation import check_array, check_positive, check_rotation_matrix
from trocar.errors import ValidationError


@dataclass(frozen=True)
class StereoCamera:
    """A rectified (non-verged) stereo pair with identical pinhole intrinsics.

    Attributes
    ----------
    f_px : float
        Focal length in pixels (``f_x = f_y``), > 0.
    cx_px, cy_px : float
        Principal point of the left rectified image, pixels.
    baseline_m : float
        Distance between the two optical centres, m, > 0; the right camera is at
        ``(+baseline_m, 0, 0)`` in the left camera frame.
    width, height : int
        Image size in pixels.
    cx_right_px : float or None
        Principal point column of the right rectified image (``None``: same as the left,
        OpenCV's ``CALIB_ZERO_DISPARITY``).
    """

    f_px: float
    cx_px: float
    cy_px: float
    baseline_m: float
    width: int
    height: int
    cx_right_px: float | None = None

    def __post_init__(self) -> None:
        check_positive(self.f_px, "f_px")
        check_positive(self.baseline_m, "baseline_m")
        for name in ("cx_px", "cy_px"):
            v = float(getattr(self, name))
            if not np.isfinite(v):
                raise ValidationError(f"Expected {name} to be finite, got {v!r}")
        for name in ("width", "height"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                raise ValidationError(f"Expected {name} to be a positive integer, got {v!r}")

    @property
    def disparity_offset_px(self) -> float:
        """``c_x' - c_x``: the disparity of a point at infinity, pixels."""
        return 0.0 if self.cx_right_px is None else float(self.cx_right_px) - float(self.cx_px)

    @property
    def K(self) -> np.ndarray:
        """Left rectified camera matrix, shape (3, 3)."""
        return np.array([[self.f_px, 0.0, self.cx_px], [0.0, self.f_px, self.cy_px], [0.0, 0.0, 1.0]])

    def depth_from_disparity(self, d_px) -> np.ndarray:
        """Depth ``Z = f B / (c_x' - c_x - d)`` in m of a disparity in the paper's convention.

        Non-negative "disparities" beyond the point at infinity give ``inf`` (no valid depth).
        """
        d = np.asarray(d_px, dtype=np.float64)
        denom = self.disparity_offset_px - d
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(denom > 0, self.f_px * self.baseline_m / np.where(denom > 0, denom, 1.0), np.inf)
        return z

    def disparity_from_depth(self, z_m) -> np.ndarray:
        """Disparity ``d = -f B / Z + (c_x' - c_x)`` in pixels (paper's convention) of a depth in m."""
        z = np.asarray(z_m, dtype=np.float64)
        return -self.f_px * self.baseline_m / z + self.disparity_offset_px

    def points_from_disparity(self, d_px, u_px=None, v_px=None) -> np.ndarray:
        """Triangulate 3-D points in the left camera frame, m.

        Parameters
        ----------
        d_px : array-like, shape (h, w) or (N,)
            Disparities (paper's convention) at the left pixels ``(u, v)``.
        u_px, v_px : array-like, same shape as ``d_px``, optional
            Left pixel coordinates; for a 2-D ``d_px`` they default to the full-image
            grid (``u`` the column index, ``v`` the row index).

        Returns
        -------
        ndarray, shape ``d_px.shape + (3,)``
            ``(X, Y, Z)`` with ``Z = f B / (c_x' - c_x - d)``, ``X = (u - c_x) Z / f``,
            ``Y = (v - c_y) Z / f``.
        """
        d = check_array(d_px, "d_px")
        if u_px is None or v_px is None:
            if d.ndim != 2:
                raise ValidationError(
                    f"Expected u_px and v_px for d_px with shape {d.shape} (only a 2-D map has a default grid)"
                )
            v_px, u_px = np.mgrid[0 : d.shape[0], 0 : d.shape[1]].astype(np.float64)
        u = check_array(u_px, "u_px")
        v = check_array(v_px, "v_px")
        if u.shape != d.shape or v.shape != d.shape:
            raise ValidationError(
                f"Expected u_px and v_px with the shape of d_px {d.shape}, got {u.shape} and {v.shape}"
            )
        z = self.depth_from_disparity(d)
        return np.stack([(u - self.cx_px) * z / self.f_px, (v - self.cy_px) * z / self.f_px, z], axis=-1)

    def project(self, p_left) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Project 3-D points (left camera frame, m) to ``(u, v, d)`` pixels, paper's convention.

        Parameters
        ----------
        p_left : array-like, shape (..., 3)

        Returns
        -------
        u, v, d : ndarray, shape (...)
            Left pixel column, row and disparity (``u + d`` is the right column).
        """
        p = check_array(p_left, "p_left")
        if p.shape[-1] != 3:
            raise ValidationError(f"Expected p_left with shape (..., 3), got {p.shape}")
        z = p[..., 2]
        if np.any(z <= 0):
            raise ValidationError(
                f"Expected every point in front of the cameras (Z > 0), got min Z = {float(z.min()):.6g} m"
            )
        u = self.f_px * p[..., 0] / z + self.cx_px
        v = self.f_px * p[..., 1] / z + self.cy_px
        return u, v, self.disparity_from_depth(z)

    def pixels(self, p_left, right: bool = False) -> np.ndarray:
        """Pixels ``(..., 2)`` (column ``u``, row ``v``) of points in the left image, or in the right one.

        ``u = f (X - o) / Z + c``, ``v = f Y / Z + c_y``, with ``o = 0``, ``c = c_x`` for the left camera and
        ``o = B`` (``baseline_m``), ``c = c_x'`` (``cx_right_px``, or ``c_x`` when ``None``) for the right one.
        The one projection of the renderers and the tool trackers; unchecked, for their per-frame and per-pixel
        paths (a point at ``Z <= 0`` gives a meaningless or non-finite pixel; :meth:`project` checks).

        Parameters
        ----------
        p_left : array-like, shape (..., 3)
            Points in the left camera frame, m.
        right : bool
            The right camera's pixels instead of the left's.
        """
        X = np.asarray(p_left)
        ox = self.baseline_m if right else 0.0
        cx = self.cx_right_px if (right and self.cx_right_px is not None) else self.cx_px
        f = self.f_px
        return np.stack([(X[..., 0] - ox) * f / X[..., 2] + cx, X[..., 1] * f / X[..., 2] + self.cy_px], -1)

    def depth_resolution(self, z_m) -> np.ndarray:
        """Depth change per pixel of disparity ``|dZ/dd| = Z^2 / (f B)`` in m (Table I)."""
        z = np.asarray(z_m, dtype=np.float64)
        return z**2 / (self.f_px * self.baseline_m)


def disparity_from_opencv(d_cv, *, fixed_point: bool = True, invalid_below: float = 0.0) -> np.ndarray:
    """Convert an OpenCV disparity map to the paper's convention.

    OpenCV's ``StereoBM``/``StereoSGBM`` return ``16 * d_cv`` (int16) with left ``x`` matching
    right ``x - d_cv``; the paper's ``d`` has left ``u`` matching right ``u + d``, so
    ``d = -d_cv``.  Pixels with ``d_cv < invalid_below`` (OpenCV marks them
    ``minDisparity - 1``) become NaN.
    """
    d = np.asarray(d_cv, dtype=np.float64)
    if fixed_point:
        d = d / 16.0
    out = -d
    out[d < invalid_below] = np.nan
    return out


def opencv_from_disparity(d_px) -> np.ndarray:
    """Paper-convention disparity -> OpenCV's (float, not fixed point): ``d_cv = -d``."""
    return -np.asarray(d_px, dtype=np.float64)


@dataclass(frozen=True)
class RectifiedStereo:
    """The result of rectifying a calibrated pair (OpenCV ``stereoRectify``).

    Attributes
    ----------
    camera : StereoCamera
        The equivalent non-verged pair (paper's "equivalent non-verged stereo pair").
    R1, R2 : ndarray, shape (3, 3)
        Rectifying rotations of the left and right cameras (``p_rect = R1 @ p_left``).
    P1, P2 : ndarray, shape (3, 4)
        Rectified projection matrices.
    Q : ndarray, shape (4, 4)
        OpenCV's disparity-to-depth matrix (OpenCV sign convention).
    maps_left, maps_right : tuple of ndarray
        ``(map_x, map_y)`` float32 look-up tables for ``cv2.remap``.
    """

    camera: StereoCamera
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    maps_left: tuple
    maps_right: tuple

    def left_from_rectified(self, p_rect) -> np.ndarray:
        """Map points from the rectified left frame (``camera.points_from_disparity``) into the
        original left camera frame: ``p_left = R1^T p_rect``; shape (..., 3), m."""
        p = check_array(p_rect, "p_rect")
        if p.shape[-1] != 3:
            raise ValidationError(f"Expected p_rect with shape (..., 3), got {p.shape}")
        return p @ self.R1

    def rectify(self, left, right) -> tuple[np.ndarray, np.ndarray]:
        """Remap a raw image pair into the rectified pair (bilinear)."""
        import cv2

        l = np.asarray(left)
        r = np.asarray(right)
        size = (self.camera.height, self.camera.width)
        if l.shape[:2] != size or r.shape[:2] != size:
            raise ValidationError(
                f"Expected left and right images of shape {size}, got {l.shape[:2]} and {r.shape[:2]}"
            )
        lr = cv2.remap(l, self.maps_left[0], self.maps_left[1], cv2.INTER_LINEAR)
        rr = cv2.remap(r, self.maps_right[0], self.maps_right[1], cv2.INTER_LINEAR)
        return lr, rr


def rectify_stereo_pair(
    K_left, dist_left, K_right, dist_right, R_right_left, t_right_left, image_size
) -> RectifiedStereo:
    """Rectify a calibrated stereo pair with OpenCV ``stereoRectify`` and ``initUndistortRectifyMap``.

    Parameters
    ----------
    K_left, K_right : array-like, shape (3, 3)
        Camera matrices, pixels.
    dist_left, dist_right : array-like, shape (k,)
        OpenCV distortion coefficients (``k1, k2, p1, p2[, k3...]``); zeros for none.
    R_right_left : array-like, shape (3, 3)
        Rotation mapping left-camera coordinates into right-camera coordinates.
    t_right_left : array-like, shape (3,), m
        Translation of the same transform: ``p_right = R_right_left @ p_left + t_right_left``
        (for a right camera at ``+B`` along the left x axis, ``t = (-B, 0, 0)``).
    image_size : (width, height)

    Returns
    -------
    RectifiedStereo
        With ``CALIB_ZERO_DISPARITY`` and ``alpha = 0`` (only valid pixels), so both rectified
        images share the principal point and the baseline is ``|P2[0, 3] / P2[0, 0]|``.
    """
    cv2 = require("cv2", "stereo rectification")

    K1 = check_array(K_left, "K_left", (3, 3))
    K2 = check_array(K_right, "K_right", (3, 3))
    D1 = check_array(dist_left, "dist_left").ravel()
    D2 = check_array(dist_right, "dist_right").ravel()
    R = check_rotation_matrix(R_right_left, "R_right_left")
    t = check_array(t_right_left, "t_right_left", (3,))
    if len(image_size) != 2 or min(image_size) < 1:
        raise ValidationError(f"Expected image_size as (width, height) of positive integers, got {image_size!r}")
    w, h = int(image_size[0]), int(image_size[1])
    if np.linalg.norm(t) <= 0:
        raise ValidationError("Expected a non-zero baseline t_right_left, got (0, 0, 0)")
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
        K1, D1, K2, D2, (w, h), R, t.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY, alpha=0
    )
    m1 = cv2.initUndistortRectifyMap(K1, D1, R1, P1, (w, h), cv2.CV_32FC1)
    m2 = cv2.initUndistortRectifyMap(K2, D2, R2, P2, (w, h), cv2.CV_32FC1)
    if abs(P2[1, 3]) > 1e-9 * abs(P2[0, 3]) + 1e-12:
        raise ValidationError(
            "Expected a horizontal stereo pair (OpenCV rectified it vertically); swap the roles of x and y"
        )
    f = float(P1[0, 0])
    baseline = abs(float(P2[0, 3]) / float(P2[0, 0]))
    if P2[0, 3] > 0:
        raise ValidationError(
            "Expected the right camera at +x of the left one (t_right_left[0] < 0); got it at -x: swap left and right"
        )
    cam = StereoCamera(
        f_px=f,
        cx_px=float(P1[0, 2]),
        cy_px=float(P1[1, 2]),
        baseline_m=baseline,
        width=w,
        height=h,
        cx_right_px=float(P2[0, 2]),
    )
    return RectifiedStereo(cam, R1, R2, P1, P2, Q, tuple(m1), tuple(m2))
