"""Controllers: the Jacobian tip controller of Beasley & Howe over an instrument model (rigid or flexed),
the forbidden-region fixture, the safety monitor, and (submodule ``fixtures``) guidance virtual
fixtures of Hager et al."""

from trocar.control._damped import DampedSolution, damped_least_squares, damped_least_squares3
from trocar.control._jacobian_tip_controller import JacobianTipController, TipControlInputs, TipControlOutputs
from trocar.control._region_systems import (
    ForbiddenRegionSystem,
    RegionInputs,
    RegionOutputs,
    SurfacePatch,
    TrackedRegionInputs,
    TrackedSurfaceSystem,
)
from trocar.control._tip_controller import FALLBACKS, TipController, TipControllerInputs, TipControllerOutputs
from trocar.control._tip_update import TipStepParameters, TipUpdate, limit_step, tip_update
from trocar.control.flexion import (
    FlexionControlInputs,
    FlexionControlOutputs,
    FlexionTipController,
    controller_for_variant,
)
from trocar.control.forbidden_region import ForbiddenRegionFixture
from trocar.control.safety import SafetyInputs, SafetyMonitor, SafetyOutputs, SafetyState

__all__ = [
    "DampedSolution",
    "damped_least_squares",
    "damped_least_squares3",
    "JacobianTipController",
    "TipControlInputs",
    "TipControlOutputs",
    "limit_step",
    "tip_update",
    "TipStepParameters",
    "TipUpdate",
    "TipController",
    "TipControllerInputs",
    "TipControllerOutputs",
    "FALLBACKS",
    "FlexionControlInputs",
    "FlexionControlOutputs",
    "FlexionTipController",
    "controller_for_variant",
    "ForbiddenRegionFixture",
    "ForbiddenRegionSystem",
    "TrackedSurfaceSystem",
    "RegionInputs",
    "RegionOutputs",
    "TrackedRegionInputs",
    "SurfacePatch",
    "SafetyInputs",
    "SafetyMonitor",
    "SafetyOutputs",
    "SafetyState",
]
