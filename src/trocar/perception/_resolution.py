"""Depth resolution of a stereo setup per pixel of disparity (Hager et al., Table I).

From ``Z = f B / |d|`` (``f`` in pixels, ``B`` the baseline), one pixel of disparity is
worth ``|dZ/dd| = Z^2 / (f B)`` of depth at depth ``Z``.  For a microscope the objective
images an object at working distance ``Z`` with magnification ``M`` onto the sensor, so its
equivalent pinhole focal length is ``M Z`` and ``Z^2 / (f B) = Z p / (M B)``.

Table I of the paper did not survive the text extraction of our copy (only its mention,
"Table I provides an estimate of the resolution of the current setup (Sony X700) along with
an endoscope and a microscope system", and the macro testbed's "approximately 3 mm/pix").
:data:`TABLE_I_OPTICS` therefore holds optics documented from the paper's text and from
datasheets, each entry saying where its numbers come from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trocar._validation import check_positive


def depth_resolution(z_m, f_px, baseline_m) -> np.ndarray:
    """Depth change per pixel of disparity ``Z^2 / (f B)``, m.

    Parameters
    ----------
    z_m : array-like, m
        Depth (distance along the optical axis).
    f_px : float
        Focal length in pixels (focal length / pixel pitch).
    baseline_m : float
        Stereo baseline, m.
    """
    check_positive(f_px, "f_px")
    check_positive(baseline_m, "baseline_m")
    z = np.asarray(z_m, dtype=np.float64)
    return z**2 / (f_px * baseline_m)


@dataclass(frozen=True)
class StereoOptics:
    """A stereo imaging setup described by its optics.

    Attributes
    ----------
    name : str
    focal_length_m : float
        Lens focal length (or, for a microscope, the equivalent focal length ``M Z``), m.
    pixel_pitch_m : float
        Sensor cell width, m.
    baseline_m : float
        Distance between the two optical axes (for a microscope, the stereo base at the
        objective), m.
    working_distance_m : float
        Depth of the observed surface, m.
    source : str
        Where each number comes from (paper, datasheet, assumption).
    """

    name: str
    focal_length_m: float
    pixel_pitch_m: float
    baseline_m: float
    working_distance_m: float
    source: str = ""

    def __post_init__(self) -> None:
        for field_name in ("focal_length_m", "pixel_pitch_m", "baseline_m", "working_distance_m"):
            check_positive(getattr(self, field_name), field_name)

    @property
    def f_px(self) -> float:
        """Focal length in pixels."""
        return self.focal_length_m / self.pixel_pitch_m

    @property
    def depth_resolution_m(self) -> float:
        """Depth per pixel of disparity at the working distance, ``Z^2 / (f B)``, m."""
        return float(depth_resolution(self.working_distance_m, self.f_px, self.baseline_m))

    @property
    def lateral_resolution_m(self) -> float:
        """Footprint of one pixel on the surface at the working distance, ``Z / f``, m."""
        return self.working_distance_m / self.f_px

    def depth_for_resolution(self, resolution_m: float) -> float:
        """The depth at which one pixel of disparity is worth ``resolution_m``, m."""
        check_positive(resolution_m, "resolution_m")
        return float(np.sqrt(resolution_m * self.f_px * self.baseline_m))


#: Macro-scale eye testbed (section III-A): "stereo camera pair (baseline 18cm, 12mm focal
#: length) approximately 0.6m away"; cameras Sony DFW-X700 (1/2-type CCD, 1024 x 768,
#: 6.25 um cells: datasheet). 0.6 m is the camera-to-robot distance of the text, taken as
#: the depth of the phantom (assumption).
EYE_TESTBED_OPTICS = StereoOptics(
    name="camera pair (Sony DFW-X700, eye testbed)",
    focal_length_m=12e-3,
    pixel_pitch_m=6.25e-6,
    baseline_m=0.18,
    working_distance_m=0.6,
    source="baseline, focal length, distance: paper sec. III-A; "
    "pixel pitch: Sony DFW-X700 datasheet (1/2-type, 1024x768)",
)

#: The three setups of Table I with documented optics.
TABLE_I_OPTICS: tuple[StereoOptics, ...] = (
    EYE_TESTBED_OPTICS,
    StereoOptics(
        name="stereo endoscope (da Vinci 12 mm, NTSC cameras)",
        # 640 px across a ~60 deg horizontal field of view: f = 320 / tan(30 deg) = 554 px;
        # with 7.4 um cells (1/3-type 640x480 CCD) that is a 4.1 mm lens.
        focal_length_m=554.0 * 7.4e-6,
        pixel_pitch_m=7.4e-6,
        baseline_m=5.0e-3,
        working_distance_m=0.05,
        source="assumptions: ~5 mm between the two optical channels of the 12 mm scope, 60 deg horizontal "
        "field of view on 640x480, tissue at 50 mm (typical laparoscopic working distance)",
    ),
    StereoOptics(
        name="stereo microscope (Zeiss OPMI 1-H, Sony XC-77)",
        # Equivalent focal length M Z with M = 1 (an 8.4 mm wide field on the 2/3-type CCD).
        focal_length_m=1.0 * 0.200,
        pixel_pitch_m=11e-6,
        baseline_m=23e-3,
        working_distance_m=0.200,
        source="camera and microscope: paper sec. V-A; XC-77 cell 11 um (datasheet, 2/3-type 768x493); "
        "f = 200 mm objective (working distance), ~23 mm stereo base, magnification 1 onto the sensor (assumptions)",
    ),
)
