"""The 5-DOF haptic interface in simulation: offset-circle tracking under a payload
(:mod:`~trocar.sim.haptic.tracking`, Sec. 2.4) and a 1 kHz virtual wall (:mod:`~trocar.sim.haptic.wall`).

Each is a public module that re-exports its parts: set-up (``tracking_setup``, ``wall_setup``), numba
kernels (``kernels``, one file for both: numba's cache) and blocks with their diagram (``tracking_blocks``,
``wall_blocks``), on the joint drives both share (:mod:`~trocar.sim.haptic.drives`)."""
