"""Beasley & Howe's flexion bench in simulation (section II-F): the bench diagram
(:mod:`~trocar.sim.flexion.bench`), the elastic rod (:mod:`~trocar.sim.flexion.rod`, its numba kernels in
:mod:`~trocar.sim.flexion.rod_kernels`), the EM sensors' error models (:mod:`~trocar.sim.flexion.sensors`) and
the synthetic subjects of the protocol (:mod:`~trocar.sim.flexion.operator`, section II-G)."""
