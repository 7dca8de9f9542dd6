"""The OpenCV block matchers the stereo surface tracker is compared with (Hager et al. IV-B, V-A):
``StereoSGBM`` and ``StereoBM`` with the settings of the vision-surface study and of
``benchmarks/bench_stereo.py``, their disparities in our convention.

OpenCV is imported when a matcher is made (``trocar._optional.require``: the ``vision`` extra).
"""

from __future__ import annotations

import numpy as np

from trocar._optional import require
from trocar._validation import check_positive
from trocar.errors import ValidationError
from trocar.perception._stereo_camera import disparity_from_opencv

__all__ = ["SGBM_BLOCK_SIZE", "BM_BLOCK_SIZE", "sgbm_matcher", "bm_matcher", "opencv_disparity"]

#: SGBM: block 5 with OpenCV's recommended smoothness penalties ``P1 = 8 b^2``, ``P2 = 32 b^2`` (one
#: channel), left-right check 1 px, uniqueness 10 %, speckle filter 100 px / 2 (assumption: the
#: settings of OpenCV's stereo_match sample)
SGBM_BLOCK_SIZE = 5
#: BM: block 15 (OpenCV's sample default for BM)
BM_BLOCK_SIZE = 15


def _num_disparities(num_disparities: int) -> int:
    n = int(check_positive(num_disparities, "num_disparities"))
    if n != num_disparities or n % 16:
        raise ValidationError(f"Expected num_disparities a positive multiple of 16 (OpenCV), got {num_disparities!r}")
    return n


def sgbm_matcher(num_disparities: int = 64):
    """An OpenCV ``StereoSGBM`` with the comparison's settings (:data:`SGBM_BLOCK_SIZE`)."""
    cv2 = require("cv2", "the OpenCV SGBM baseline")
    n = _num_disparities(num_disparities)
    bs = SGBM_BLOCK_SIZE
    return cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=n,
        blockSize=bs,
        P1=8 * bs * bs,
        P2=32 * bs * bs,
        disp12MaxDiff=1,
        uniquenessRatio=10,
        speckleWindowSize=100,
        speckleRange=2,
    )


def bm_matcher(num_disparities: int = 64):
    """An OpenCV ``StereoBM`` with the comparison's settings (:data:`BM_BLOCK_SIZE`)."""
    cv2 = require("cv2", "the OpenCV BM baseline")
    return cv2.StereoBM_create(numDisparities=_num_disparities(num_disparities), blockSize=BM_BLOCK_SIZE)


def opencv_disparity(matcher, left_u8: np.ndarray, right_u8: np.ndarray) -> np.ndarray:
    """The matcher's disparity of a rectified 8-bit pair in our convention
    (:func:`~trocar.perception.disparity_from_opencv`)."""
    return disparity_from_opencv(matcher.compute(left_u8, right_u8))
