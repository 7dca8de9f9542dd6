"""Every study refuses a bad option value before any trial runs (``Study.check_options`` and the runner's
number check), with a message that names the option; the defaults pass."""

import pytest

from trocar.errors import ValidationError
from trocar.runner import get_study
from trocar.runner._run import check_study_options

CASES = [
    (
        "fixtures",
        "pose_source",
        "bogus",
        r"Bad option of study 'fixtures': Expected pose_source in \('vision', 'vision\+kinematics'\), got 'bogus'",
    ),
    ("fixtures", "k_d", 3, r"Bad option of study 'fixtures': Expected k_d in \[0, 1\], got 3"),
    ("fixtures", "k_d", "abc", r"Expected option k_d of study 'fixtures' to be a number \(default 0.2\), got 'abc'"),
    ("homing", "current_noise_a", -1, r"Bad option of study 'homing': Expected current_noise_a >= 0, got -1"),
    ("homing", "pairs", 0, r"Bad option of study 'homing': Expected pairs an integer in \[1, 20\], got 0"),
    (
        "vision-surface",
        "knots",
        "zz",
        r"Bad option of study 'vision-surface': Expected knots as 'MxN' \(e.g. '8x6'\), got 'zz'",
    ),
    (
        "vision-surface",
        "motorcycle_knots",
        "2x2",
        r"Bad option of study 'vision-surface': Expected motorcycle_knots with M, N >= 4, got '2x2'",
    ),
    (
        "haptic",
        "step_deg",
        "abc",
        r"Expected option step_deg of study 'haptic' to be a number \(default 1.0\), got 'abc'",
    ),
    (
        "vision-tool",
        "alpha",
        "abc",
        r"Expected option alpha of study 'vision-tool' to be a number \(default 0.9\), got 'abc'",
    ),
    (
        "flexion",
        "sensor_model",
        "bogus",
        r"Bad option of study 'flexion': Expected sensor_model in \('ideal', 'realistic'\), got 'bogus'",
    ),
    (
        "flexion",
        "wrist_source",
        "bogus",
        r"Bad option of study 'flexion': Expected wrist_source in \('em', 'robot'\), got 'bogus'",
    ),
    ("flexion", "faults", "x", r"Bad option of study 'flexion': Expected faults in \('none', 'tracker'\), got 'x'"),
    (
        "flexion",
        "track_fit",
        "q",
        r"Bad option of study 'flexion': Expected track_fit in \('p_tip', 'p_port'\), got 'q'",
    ),
    (
        "flexion",
        "port_mismatch_mm",
        -1,
        r"Bad option of study 'flexion': Expected port_mismatch_mm > 0 \(mm\) or unset, got -1",
    ),
    (
        "flexion",
        "noise_axes",
        "xyz",
        r"Bad option of study 'flexion': Expected noise_axes in \('3d', 'per_axis'\), got 'xyz'",
    ),
    (
        "flexion",
        "tracker_latency_ms",
        50,
        r"Bad option of study 'flexion': Expected tracker_latency_s in \[0, 0.02778\] s",
    ),
    (
        "flexion",
        "port_friction",
        -0.1,
        r"Bad option of study 'flexion': Expected port_friction_coefficient finite and >= 0, got -0.1",
    ),
    (
        "flexion",
        "rod_inclination_deg",
        "abc",
        # its default is None since issue 33 (the named bench sets it), so the study's own check names it
        r"Bad option of study 'flexion': Expected option rod_inclination_deg to be a number, got 'abc'",
    ),
    (
        "flexion",
        "bench",
        "vertical",
        r"Bad option of study 'flexion': Expected bench in \('identified', 'horizontal', 'inclined_30'\), got 'vertical'",
    ),
    (
        "image-guided",
        "fixture_lead_mode",
        "bogus",
        r"Bad option of study 'image-guided': Expected fixture_lead_mode in \('rising', 'both'\), got 'bogus'",
    ),
    (
        "image-guided",
        "fixture_lead_ms",
        -5,
        r"Bad option of study 'image-guided': Expected fixture_lead_ms 'auto' or a number of ms in \[0, 500\], got -5",
    ),
    (
        "image-guided",
        "vision_model",
        "x",
        r"Bad option of study 'image-guided': Expected vision_model in \('rendered', 'model'\), got 'x'",
    ),
    (
        "image-guided",
        "surface_dropout",
        "fog",
        r"Bad option of study 'image-guided': Expected surface_dropout in \('none', 'smoke'\), got 'fog'",
    ),
]


def test_flexion_checks_the_sensor_error_options_it_uses():
    st = get_study("flexion")
    with pytest.raises(
        ValidationError, match=r"Bad option of study 'flexion': Expected option em_mount_deg to be a number, got 'x'"
    ):
        check_study_options(
            st, {**st.options, "sensor_model": "realistic", "em_mount_deg": "x"}, {"sensor_model", "em_mount_deg"}
        )


@pytest.mark.parametrize("study,key,value,message", CASES)
def test_bad_option_value_is_refused(study, key, value, message):
    st = get_study(study)
    with pytest.raises(ValidationError, match=message):
        check_study_options(st, {**st.options, key: value}, {key})


@pytest.mark.parametrize(
    "study", ["fixtures", "homing", "vision-surface", "haptic", "vision-tool", "flexion", "image-guided"]
)
def test_defaults_pass(study):
    st = get_study(study)
    check_study_options(st, dict(st.options), set(st.options))
