"""A 1 kHz virtual wall rendered by the haptic interface as a master device.

The operator's hand holds the tool and is modelled as a mass-spring-damper attached to the tip
(hand mass ``m_h`` added to the tip, grip stiffness ``k_h`` and damping ``b_h`` to a reference
point that the operator moves into the wall, holds, and pulls back). The virtual organ
surface is a plane ``n . p = d``: when the tip (computed by forward kinematics from the
*quantised encoder readings*) penetrates by ``pen > 0``, the wall force is ``F = K pen n``
(pushing out, zero-order held for 1 ms), mapped to joint torques through ``J^T``
(:func:`trocar.devices.haptic.render_wrench`) and saturated at the actuator limits. The
joints are the same two-mass drives with backlash and friction as in
:mod:`trocar.sim.haptic.tracking` (pitch, yaw, insertion; roll fixed).

Stability and passivity are judged from the simulation:

- ``passive``: the work done by the hand on the device, ``W(t) = int F_hand . v_tip dt``, never
  drops below ``-passivity_tol_j`` (a passive device cannot return more energy than it received;
  it starts at rest, so ``W(t) >= 0`` for an ideal passive system).
- ``stable``: the tip stays bounded and, during the hold phase, the penetration's peak-to-peak
  oscillation is below ``oscillation_tol_m`` and the wall force's peak-to-peak ripple is at most
  ``ripple_tol`` times its mean (no buzzing limit cycle).

The friction-free sampled-data bound of Colgate & Schenkel, ``K < 2 b / T`` with ``b`` the
viscous damping at the tip, is computed by :func:`colgate_bound` for comparison.

This package is the virtual wall's one import path (one concept); each name is defined in one private module:
the set-up (``_setup``: :class:`WallConfig`, the hand's reference), the blocks and their diagram (``_blocks``:
the records, :class:`HandReferenceSource`, :class:`VirtualWallRenderer`, :class:`HandDevicePlant`,
:func:`make_wall_bench`, :func:`build_wall_diagram`) and the trial (``_trial``: :class:`WallResult`, the
verdicts, :func:`simulate_wall`, the single kernel it is checked against :func:`simulate_wall_kernel`, the
stiffness scan :func:`largest_stable_stiffness` and :func:`colgate_bound`). The joint drives are in
:mod:`trocar.sim.haptic.drives`, the numba kernels in :mod:`trocar.sim.haptic.kernels`.
"""

from trocar.sim.haptic.wall._blocks import (
    HandDevicePlant,
    HandDeviceState,
    HandPlantInputs,
    HandReference,
    HandReferenceSource,
    RendererInputs,
    VirtualWallRenderer,
    WallBench,
    WallCommand,
    build_wall_diagram,
    make_wall_bench,
)
from trocar.sim.haptic.wall._setup import WallConfig
from trocar.sim.haptic.wall._trial import (
    WallResult,
    colgate_bound,
    largest_stable_stiffness,
    simulate_observed_wall,
    simulate_wall,
    simulate_wall_kernel,
)

__all__ = [
    "WallConfig",
    "WallResult",
    "simulate_wall",
    "simulate_wall_kernel",
    "simulate_observed_wall",
    "largest_stable_stiffness",
    "colgate_bound",
    "HandReference",
    "RendererInputs",
    "WallCommand",
    "HandPlantInputs",
    "HandDeviceState",
    "HandReferenceSource",
    "VirtualWallRenderer",
    "HandDevicePlant",
    "WallBench",
    "make_wall_bench",
    "build_wall_diagram",
]
