"""The 5-DOF haptic interface in simulation: offset-circle tracking under a payload
(:mod:`~trocar.sim.haptic.tracking`, Sec. 2.4) and a 1 kHz virtual wall (:mod:`~trocar.sim.haptic.wall`)."""
