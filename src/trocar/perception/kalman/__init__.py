"""Kalman fusion of robot kinematics and visual tool tracking (Hager et al., sec. IV-C, Fig. 9, 10).

The paper fuses the tool position reported by the robot (biased: calibration offsets, cable
stretch, flexion under load; Fig. 13 and the constant 5 mm offset of Fig. 17) with the position
measured by the visual tracker, and "just the Kalman prediction is used at the next time step"
when the visual match is poor.  We write that filter out:

State (9): ``x = [p, v, b]`` -- tool tip position ``p`` (m) and velocity ``v`` (m/s) in the
camera frame, and the kinematic offset ``b`` (m) of the robot's report in that frame.

Process model (constant velocity, white-noise acceleration of spectral density ``q_acc``
m^2/s^3 per axis, offset a random walk of ``q_bias`` m^2/s per axis)::

    F(dt) = [[I, dt I, 0], [0, I, 0], [0, 0, I]]
    Q(dt) = [[dt^3/3 qa I, dt^2/2 qa I, 0], [dt^2/2 qa I, dt qa I, 0], [0, 0, dt qb I]]

Measurements (3-D, asynchronous, each at its own timestamp):

- kinematics ``z_k = p + b + n_k``, ``H_k = [I, 0, I]`` (robot at ~100 Hz or 1 kHz, EM tracker
  at 40-144 Hz: the same model with its own ``R``);
- vision ``z_v = p + n_v``, ``H_v = [I, 0, 0]`` (triangulated stereo tip, 30 Hz), applied only
  when the tracker's match passed (``update_vision`` is simply not called otherwise, so the
  filter coasts on the kinematics);
- another registered tracker (EM at 40-144 Hz, Optotrak), unbiased like vision with its own
  ``R`` (:meth:`ToolKalmanFilter.update_tracker`).

Observability: the offset ``b`` is separated from ``p`` only by the unbiased sources; while
vision is lost, the kinematics keep ``p + b`` known and ``b`` keeps its last estimate (its
variance grows by ``q_bias`` per second), so the fused estimate stays on the corrected
kinematics -- the paper's "corrected kinematics data".

Every update first predicts the state to the measurement time, then gates the innovation
``y = z - H x`` by its squared Mahalanobis distance ``d^2 = y^T S^-1 y`` (``S = H P H^T + R``)
against the chi-square quantile of 3 degrees of freedom (an outlier is rejected, not averaged
in), then applies the gain ``K = P H^T S^-1`` and the Joseph-form covariance update
``P = (I - K H) P (I - K H)^T + K R K^T``, symmetrised.  The arithmetic is the textbook one
(and filterpy's), so the two agree to rounding on the same sequence (tested to 1e-9); it runs
in numba kernels on preallocated arrays.

Out-of-sequence measurements (``history_s > 0``). A measurement arrives *after* its capture
time when the sensor has a processing latency (the stereo tool tracker delivers a frame's tip about
a frame period after capture, while 1 kHz kinematics have already advanced the filter). With a
history the filter keeps every update of the last ``history_s`` seconds (measurement and the state
after it); a late measurement rolls the filter back to the last state at or before its timestamp,
is fused there, and the later measurements are fused again on top (each re-gated), after which the
filter is predicted back to where it was (the per-source counters keep each measurement's first
outcome; a re-fused one may be gated differently). The result equals in-order processing to rounding
(tested): the exact "reprocessing" solution of the out-of-sequence problem (Bar-Shalom, *IEEE
Trans. AES* 38(3), 2002, discusses it as the reference that cheaper one-step OOSM filters
approximate). A measurement older than the history is ``"stale"``. Without a history
(``history_s = 0``, the default) every out-of-order measurement is ``"stale"``.

Bad input never corrupts the state: a non-finite measurement, one older than the filter time
(out of order, beyond the history) or further ahead than ``max_horizon_s`` (a corrupted
timestamp), or one whose innovation covariance is singular is rejected and reported in the
:class:`UpdateResult`; a wrong shape, a non-finite time or an invalid ``R`` raises
:class:`ValidationError`.

This package is the filter's one import path (one concept); each name is defined in one private module: the
filter and its models (:class:`ToolKalmanFilter`, :class:`UpdateResult`, :func:`transition_matrix`,
:func:`process_noise`, :data:`H_KINEMATICS`, :data:`H_VISION`, :func:`chi2_gate`) in ``_filter``, their numba
kernels in ``_kernels``, and the estimator component (:class:`FusionEstimator` and its ports) in ``_estimator``.
"""

from trocar.perception.kalman._estimator import FusionEstimator, FusionEstimatorInputs, FusionEstimatorOutputs
from trocar.perception.kalman._filter import (
    H_KINEMATICS,
    H_VISION,
    ToolKalmanFilter,
    UpdateResult,
    chi2_gate,
    process_noise,
    transition_matrix,
)

__all__ = [
    "ToolKalmanFilter",
    "FusionEstimator",
    "FusionEstimatorInputs",
    "FusionEstimatorOutputs",
    "UpdateResult",
    "transition_matrix",
    "process_noise",
    "H_KINEMATICS",
    "H_VISION",
    "chi2_gate",
]
