"""The 5-DOF haptic interface in simulation: offset-circle tracking under a payload
(:mod:`~trocar.sim.haptic.tracking`, Sec. 2.4) and a 1 kHz virtual wall (:mod:`~trocar.sim.haptic.wall`).

Each is a package whose ``__init__`` is its one import path, with its parts in private modules: set-up
(``_setup``), blocks with their diagram (``_blocks``) and the trial (``_trial``); the numba kernels of both are in
:mod:`~trocar.sim.haptic.kernels` (one file: numba's cache), on the joint drives both share
(:mod:`~trocar.sim.haptic.drives`)."""
