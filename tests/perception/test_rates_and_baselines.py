"""The respiration/heart rate estimation (``trocar.perception.rates``) and the OpenCV baselines'
set-up (``trocar.perception.baselines``)."""

import numpy as np
import pytest

from trocar.errors import ValidationError
from trocar.perception.rates import estimate_rates, spectral_peak_bpm


def test_spectral_peak_of_a_sinusoid_is_its_frequency_between_bins():
    fs = 30.0
    t = np.arange(0, 12.0, 1 / fs)
    x = np.sin(2 * np.pi * (87.3 / 60.0) * t + 0.4) + 0.01 * t  # a trend is removed first
    # 12 s give 5 bpm bins before padding; the padded, parabola-refined peak is far finer
    assert spectral_peak_bpm(x, fs, 40.0, 200.0) == pytest.approx(87.3, abs=0.3)


def test_spectral_peak_outside_the_band_or_excluded_is_not_found():
    fs = 30.0
    t = np.arange(0, 12.0, 1 / fs)
    x = np.sin(2 * np.pi * 1.5 * t) + 0.3 * np.sin(2 * np.pi * 3.0 * t)
    assert spectral_peak_bpm(x, fs, 150.0, 200.0) == pytest.approx(180.0, abs=0.5)  # the weaker one, in its band
    assert spectral_peak_bpm(x, fs, 40.0, 300.0, exclude=(90.0, 0.15)) == pytest.approx(180.0, abs=0.5)
    assert np.isnan(spectral_peak_bpm(x, fs, 1000.0, 1200.0))  # band above Nyquist (900/min at 30 fps): empty


def test_estimate_rates_separates_respiration_and_heartbeat():
    fs = 30.0
    t = np.arange(0, 12.0, 1 / fs)
    z = 2.0 * np.sin(2 * np.pi * (75 / 60) * t) + 0.5 * np.sin(2 * np.pi * (120 / 60) * t + 1.0)
    r_bpm, h_bpm, resp, heart = estimate_rates(z, fs)
    assert r_bpm == pytest.approx(75.0, rel=0.03)
    assert h_bpm == pytest.approx(120.0, rel=0.03)
    np.testing.assert_allclose(resp + heart, z, atol=1e-12)  # a split of the signal


def test_estimate_rates_refuses_a_non_positive_rate():
    with pytest.raises(ValidationError, match="fs"):
        estimate_rates(np.zeros(100), 0.0)


def test_opencv_baselines_need_a_multiple_of_16_disparities():
    pytest.importorskip("cv2")
    from trocar.perception.baselines import bm_matcher, sgbm_matcher

    assert sgbm_matcher(64).getNumDisparities() == 64
    assert bm_matcher(32).getBlockSize() == 15
    with pytest.raises(ValidationError, match="num_disparities"):
        sgbm_matcher(50)
