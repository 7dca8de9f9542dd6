"""The checks and parsing of ``trocar live``'s arguments (:mod:`trocar.cli._live`): each bad one is one line
naming the option and what is allowed (exit 2), before anything connects."""

from __future__ import annotations

import shlex
from pathlib import Path

from trocar.errors import ValidationError

#: ``--wall``'s choices.
WALLS = ("known", "tracked")


def check_wall(controller: str, wall: str, camera: str | None, camera_calibration: Path | None) -> int | None:
    """The controller and the wall are known ones; a camera only with ``--wall tracked`` and a calibration file.
    Returns the camera's OpenCV index (None: frames over the wire)."""
    from trocar.bench import parse_camera
    from trocar.control.flexion import VARIANTS
    from trocar.geometry import check_choice

    check_choice(controller, "--controller", tuple(VARIANTS))
    check_choice(wall, "--wall", WALLS)
    if wall != "tracked" and (camera is not None or camera_calibration is not None):
        raise ValidationError(f"Expected --camera / --camera-calibration only with --wall tracked, got --wall {wall}")
    camera_index = parse_camera(camera) if camera is not None else None
    if camera_index is not None and camera_calibration is None:
        raise ValidationError(
            "Expected --camera-calibration FILE with --camera opencv:INDEX (a camera sends no calibration)"
        )
    return camera_index


def check_view(mcap: bool, foxglove: str | None) -> None:
    """``--mcap`` / ``--foxglove`` need the mcap extra (one line, exit 2, before anything connects); the view's
    address is checked."""
    if mcap or foxglove is not None:
        from trocar.io.mcap import parse_view_address, require_mcap_extra

        require_mcap_extra("foxglove", "trocar live --mcap" if mcap else "trocar live --foxglove")
        if foxglove is not None:
            parse_view_address(foxglove)


def addresses(tracker: str, master: str | None, publish: str | None):
    """The tracker's ``(host, port)`` and the master's (None: the tracker's connection carries it); ``publish``
    checked (it is opened by its address)."""
    from trocar.io.igtl import parse_connect

    tracker_addr = parse_connect(tracker, "--tracker igtl://HOST:PORT")
    master_addr = None if master is None or master == tracker else parse_connect(master, "--master igtl://HOST:PORT")
    if publish is not None:
        parse_connect(publish, "--publish igtl://HOST:PORT")
    return tracker_addr, master_addr


def bench_child_args(bench_sim: bool, tracker, robot, geometry, surface, bench_args) -> tuple[str, ...] | None:
    """bench-sim's options for ``--bench-sim`` (None without it); ``--tracker`` required without it."""
    if not bench_sim:
        if surface is not None or bench_args is not None:
            raise ValidationError("Expected --surface / --bench-args only with --bench-sim")
        if tracker is None:
            raise ValidationError("Expected --tracker igtl://HOST:PORT (or --bench-sim to start the simulated bench)")
        return None
    for name, v in (("--tracker", tracker), ("--robot", robot), ("--geometry", geometry)):
        if v is not None:
            raise ValidationError(f"Expected no {name} with --bench-sim (the child bench is the tracker and the robot)")
    args: list[str] = []
    if surface is not None:
        from trocar.bench import SURFACES
        from trocar.geometry import check_choice

        args += ["--surface", check_choice(surface, "--surface", SURFACES)]
    try:
        extra = shlex.split(bench_args or "")
    except ValueError as exc:
        raise ValidationError(f"Expected --bench-args a shell-quoted string of bench-sim options, got: {exc}") from None
    for a in extra:
        if a.split("=", 1)[0] in ("--serve", "--duration", "--out"):
            raise ValidationError(
                f"Expected --bench-args without {a.split('=', 1)[0]} (live sets it), got {bench_args!r}"
            )
    return tuple(args + extra)


def check_robot(robot: str | None, geometry, authority: str = "required", kinematics: str | None = None) -> None:
    """A ``--robot`` is a known kind (``dxl:`` with its ``--kinematics``); without one the tracker must be trocar
    bench-sim (no ``--geometry``); ``--robot-authority`` is required or none."""
    from trocar.geometry import check_choice

    check_choice(authority, "--robot-authority", ("required", "none"))
    if robot is None:
        if geometry is not None:
            raise ValidationError(
                "Expected --robot igtl://HOST:PORT, dxl:PORT or sim with --geometry (the robot is the bench's only "
                "when the tracker is trocar bench-sim, which sends its geometry)"
            )
        return
    text = str(robot).strip()
    if text != "sim" and not text.startswith("igtl://") and not (text.startswith("dxl:") and len(text) > 4):
        raise ValidationError(
            f"Expected --robot sim, igtl://HOST:PORT or dxl:PORT (e.g. dxl:/dev/ttyUSB0), got {robot!r}"
        )
    if text.startswith("dxl:") and kinematics is None:
        raise ValidationError(
            "Expected --kinematics module:attribute with --robot dxl:... (the controller commands Cartesian poses)"
        )


def out_directory(out: Path | None, force: bool) -> Path:
    """``--out``, or a new ``runs/live/<time>``; one that holds a run is refused unless ``--force`` (a run whose
    holder died is marked ``crashed`` first, and kept)."""
    import time

    from trocar.runner import recover_run_directory

    if out is None:
        base = Path("runs/live") / time.strftime("%Y%m%d-%H%M%S")
        out, k = base, 1
        while out.exists():
            k += 1
            out = base.with_name(f"{base.name}-{k}")
        return out
    status = recover_run_directory(out)
    if status is not None and status != "running" and not force:
        raise ValidationError(
            f"Expected --out {str(out)!r} not to hold a run (it holds one, status {status!r}): choose another, "
            "leave --out out for a new runs/live/<time>, or add --force to replace it"
        )
    return out


def check_times(duration: float, robot_timeout: float, tracker_timeout: float, connect_timeout: float) -> None:
    """The duration is positive; each timeout within its range (s)."""
    import math

    if not (math.isfinite(duration) and duration > 0):
        raise ValidationError(f"Expected --duration > 0 s, got {duration}")
    for name, v, hi in (
        ("--robot-timeout", robot_timeout, 10.0),
        ("--tracker-timeout", tracker_timeout, 10.0),
        ("--connect-timeout", connect_timeout, 120.0),
    ):
        if not (math.isfinite(v) and 0.02 <= v <= hi):
            raise ValidationError(f"Expected {name} in [0.02, {hi:g}] s, got {v}")


def device_names(**names: str) -> dict:
    """bench-sim's device names with ``names`` (by role) in their place; each name 1-20 bytes (OpenIGTLink's)."""
    from trocar.bench import DEVICES

    devices = dict(DEVICES, **names)
    for key, name in devices.items():
        if not name or len(name.encode("utf-8")) > 20:
            raise ValidationError(
                f"Expected --{key.replace('_', '-')}-device a device name of 1-20 bytes, got {name!r}"
            )
    return devices


def load_files(registration: Path | None, camera_calibration: Path | None, geometry: Path | None):
    """``T_world_tracker`` (identity without ``--registration``), the stereo calibration and the bench's geometry
    (None each without its file)."""
    import numpy as np

    from trocar.bench import LiveGeometry, StereoCalibration, load_registration

    T_world_tracker = load_registration(registration) if registration is not None else np.eye(4)
    calib = StereoCalibration.from_file(camera_calibration, T_world_tracker) if camera_calibration is not None else None
    geo = LiveGeometry.from_file(geometry, T_world_tracker) if geometry is not None else None
    return T_world_tracker, calib, geo


def parse_dxl_ids(dxl_ids: str) -> tuple[int, ...]:
    """``"1,2,3"`` -> ``(1, 2, 3)``."""
    try:
        return tuple(int(x) for x in dxl_ids.split(","))
    except ValueError:
        raise ValidationError(f"Expected --dxl-ids as comma-separated integers, got {dxl_ids!r}") from None
