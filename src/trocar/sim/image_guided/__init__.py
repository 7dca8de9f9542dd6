"""The integrated image-guided bench (flexion-corrected tip control with a vision-defined forbidden
region), one module per concept: the bench -- its parameters, diagram, trial and log
(:mod:`~trocar.sim.image_guided.bench`); the breathing tissue and the endoscope that sees it, with the tracked
surface (:mod:`~trocar.sim.image_guided.scene`); the tip sources and their fusion
(:mod:`~trocar.sim.image_guided.tips`); the stereo tool tracker, rendered or modelled
(:mod:`~trocar.sim.image_guided.vision`). Import a name from the module that defines it."""
