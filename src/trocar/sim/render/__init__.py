"""Renderers shared by the scenarios: rectified stereo scenes with exact disparity
(:mod:`~trocar.sim.render.stereo_scenes`) and stereo sequences of a surgical tool over tissue
(:mod:`~trocar.sim.render.tool_sequences`)."""
