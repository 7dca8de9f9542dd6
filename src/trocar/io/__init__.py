"""trocar's I/O edge: OpenIGTLink (:mod:`trocar.io.igtl`: trackers in from PLUS, the scene out to 3D Slicer,
record and replay) and MCAP logs (:mod:`trocar.io.mcap`: per-tick traces as foxglove messages for Foxglove,
Lichtblick or any MCAP reader).

Everything here does I/O or reads a clock; the maths it feeds (``trocar.perception``, ``trocar.control``)
stays pure. Millimetres on the wire are converted to metres here and nowhere else.
"""
