"""The integrated image-guided bench (flexion-corrected tip control with a vision-defined forbidden
region): the diagram (:mod:`~trocar.sim.image_guided.bench`), the breathing tissue and endoscope
(:mod:`~trocar.sim.image_guided.scene`), the tip sources and their fusion
(:mod:`~trocar.sim.image_guided.tips`), the rendered tool tracker (:mod:`~trocar.sim.image_guided.tool_tracker`)
and its block (:mod:`~trocar.sim.image_guided.vision`)."""
