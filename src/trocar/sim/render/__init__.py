"""Renderers shared by the scenarios: rectified stereo scenes with exact disparity
(:mod:`~trocar.sim.render.stereo_scenes`), a surgical tool ray cast into one camera and its templates
(:mod:`~trocar.sim.render.tool_render`), and stereo sequences of the tool over tissue
(:mod:`~trocar.sim.render.tool_sequences`)."""
