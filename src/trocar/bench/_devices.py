"""The OpenIGTLink device names of the simulated bench, which ``trocar live`` uses by default.

They follow PLUS's ``<Item>To<Frame>`` convention for transforms (``TipToTracker``: the tip's pose in
the tracker frame) and name the images and strings by what they carry (``docs/live.md``).
"""

#: The simulated bench's OpenIGTLink device names by role (:class:`~trocar.bench.LiveOptions`' defaults).
DEVICES = {
    "tip": "TipToTracker",
    "wrist_sensor": "WristSensorToTracker",
    "wrist": "WristToTracker",
    "master": "StylusTipToTracker",
    "truth": "TipTrueToTracker",
    "truth_wall": "WallTrueToTracker",
    "servo": "WristTargetToTracker",
    "info": "BenchSimInfo",
    "left_image": "LeftImage",
    "right_image": "RightImage",
    "calibration": "CameraCalibration",
    "camera": "LeftCameraToTracker",
}
