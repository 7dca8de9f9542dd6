"""Rates of periodic motion from a tracked surface point: respiration and heartbeat (Hager et al.
V-A, the beating-heart sequence), by spectral peaks of a Savitzky-Golay split of the signal.

Pure numerics (NumPy; SciPy's ``savgol_filter``).
"""

from __future__ import annotations

import numpy as np

from trocar._validation import check_positive

__all__ = ["spectral_peak_bpm", "estimate_rates"]


def spectral_peak_bpm(x, fs: float, lo_bpm: float, hi_bpm: float, exclude=None) -> float:
    """Frequency (per minute) of the largest spectral peak of ``x`` in ``[lo_bpm, hi_bpm]``.

    Linear trend removed, Hann window, zero-padded 16x, and the peak refined by a parabola through
    the log magnitudes of its three bins. ``exclude = (f0, fraction)`` leaves out the frequencies
    within ``fraction * f0`` of ``f0`` (a stronger rhythm's residue). NaN when the band is empty.
    """
    x = np.asarray(x, dtype=np.float64)
    x = x - np.polyval(np.polyfit(np.arange(len(x)), x, 1), np.arange(len(x)))
    n = len(x)
    nfft = 16 * n
    X = np.abs(np.fft.rfft(x * np.hanning(n), nfft))
    f = np.fft.rfftfreq(nfft, 1.0 / fs) * 60.0
    band = (f >= lo_bpm) & (f <= hi_bpm)
    if exclude is not None:
        band &= np.abs(f - exclude[0]) > exclude[1] * exclude[0]
    if not np.any(band):
        return float("nan")
    k = int(np.argmax(np.where(band, X, -1.0)))
    if 0 < k < len(X) - 1:
        a, b, c = np.log(X[k - 1 : k + 2] + 1e-300)
        den = a - 2 * b + c
        dk = 0.5 * (a - c) / den if den != 0 else 0.0
    else:
        dk = 0.0
    return float((k + dk) * (f[1] - f[0]))


def estimate_rates(signal, fs: float, *, savgol_window_s: float = 0.7, savgol_polyorder: int = 2):
    """Respiration and heart rates (per minute) of a tracked point's motion.

    Savitzky-Golay low-pass (window ``savgol_window_s``) -> respiration; the remainder ->
    heartbeat.  Returns ``(respiration_bpm, heart_bpm, respiration_signal, heart_signal)``.
    """
    from scipy.signal import savgol_filter

    check_positive(fs, "fs")
    x = np.asarray(signal, dtype=np.float64)
    win = int(round(savgol_window_s * fs)) | 1
    resp = savgol_filter(x, win, savgol_polyorder)
    heart = x - resp
    r_bpm = spectral_peak_bpm(resp, fs, 20.0, 200.0)
    h_bpm = spectral_peak_bpm(heart, fs, 40.0, 300.0, exclude=(r_bpm, 0.15))
    return r_bpm, h_bpm, resp, heart
