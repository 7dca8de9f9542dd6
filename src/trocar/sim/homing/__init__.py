"""Yi's sensorless homing test bed in simulation (:mod:`~trocar.sim.homing.bench`): MX-106 servo,
tendon-sheath, distal pulley and channel walls."""
