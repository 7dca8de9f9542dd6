"""``trocar live --scenario cooperative``: Hager et al.'s admittance law with a virtual fixture, at 100 Hz on the
wall clock, against a cooperative arm behind OpenIGTLink (``trocar bench-sim --scenario cooperative``, or a real
arm serving the same CRTK devices).

The run, in stages:

1. **connecting**: the arm's ``arm/measured_cp`` and ``arm/measured_cf`` (pumped :class:`~trocar.io.igtl.IgtlRobot`)
   and its ``CooperativeInfo`` (the task, phantom, offset or target, the handle's mass and centre of mass), all
   within ``connect_timeout_s``;
2. **taring**: ``tare_s`` of readings with the robot not enabled (the operator's hand off the handle), the sensor's
   bias solved with the handle's weight removed (:func:`~trocar.sim.cooperative.tare_bias`);
3. **warming**: the fixture's kernels run once on a synthetic wrench;
4. **running**: the robot enabled (command authority claimed), the loop of
   :func:`~trocar.sim.cooperative.build_cooperative_loop` over :class:`~trocar.sim.cooperative.RobotArmPlant`
   under :class:`~trocar.system.RealTimeExecutor` at 100 Hz: each tick the pose and the wrench read, the bias and
   the weight removed, the fixture's twist, zero unless the deadman (``arm/deadman``) is held, sent as
   ``servo_cv``;
5. **stopping**: a zero twist, the robot disabled (on the duration, any error, a signal or a lost peer).

``summary.json`` has the task measure (the study's, :func:`~trocar.sim.cooperative.task_measure`, from the
measured pose over the ticks with the deadman held), the tare, the deadman's ticks and the executor's timing;
``ticks.parquet`` one row per tick (:func:`_tick_columns`).
"""

from __future__ import annotations

import json
import math
import select
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from trocar.bench._cooperative_bench import INFO_DEVICE, INFO_PROTOCOL, cooperative_devices, deadman_device
from trocar.bench._live_loop import EXIT_FAULT, EXIT_OK, EXIT_SIGINT, EXIT_SIGTERM
from trocar.errors import TrocarError, ValidationError
from trocar.io.igtl import IgtlClient, IgtlRobot, parse_connect
from trocar.sim.cooperative import (
    FIXTURES,
    ControllerInputs,
    HandleModel,
    HandWrench,
    RobotArmPlant,
    TaskScene,
    build_cooperative_loop,
    controller_for_fixture,
    make_surface,
    tare_bias,
    task_measure,
)
from trocar.system import RealTimeExecutor

COOPERATIVE_FIXTURES = FIXTURES
"""``trocar live --scenario cooperative --fixture``'s values (:data:`trocar.sim.cooperative.FIXTURES`)."""
EXIT_START = 1  # a start that failed (no arm, no info, no readings to tare), as ``trocar live``'s


def check_fixture(name) -> str:
    """``name`` if it is one of :data:`COOPERATIVE_FIXTURES`, else a ValidationError naming the allowed values."""
    if name not in COOPERATIVE_FIXTURES:
        raise ValidationError(f"Expected --fixture in {', '.join(COOPERATIVE_FIXTURES)}, got {name!r}")
    return name


class CooperativeLiveResult(NamedTuple):
    """How the run ended (``exit_code``: 0 on its duration, 1 a start that failed, 3 a fault, 130 / 143 a signal),
    its run directory and its summary."""

    exit_code: int
    run_dir: Path
    summary: dict


class _ArmClient(IgtlClient):
    """The robot's client, which also keeps the arm's deadman (``arm/deadman``, SENSOR of 1) and its
    ``CooperativeInfo``: devices :class:`~trocar.io.igtl.IgtlRobot` does not read (the CRTK codec has no button)."""

    def __init__(self, host: str, port: int, deadman: str):
        super().__init__(host, port, expected_period_s=None)
        self.deadman_device = deadman
        self.deadman_held = False
        self.deadman_rx_s = -math.inf
        self.deadman_count = 0
        self.info: dict | None = None

    def drain(self):
        keep = []
        for rec in super().drain():
            dev = rec.message.device_name
            if dev == self.deadman_device:
                values = getattr(rec.message.content, "values", None)
                if values is not None and len(values) == 1:
                    self.deadman_held = bool(values[0] >= 0.5)
                    self.deadman_rx_s = rec.rx_ns * 1e-9
                    self.deadman_count += 1
            elif dev == INFO_DEVICE:
                try:
                    info = json.loads(rec.message.content.text)
                except (AttributeError, ValueError):
                    continue
                if isinstance(info, dict) and info.get("protocol") == INFO_PROTOCOL:
                    self.info = info
            else:
                keep.append(rec)
        return keep

    def deadman(self, timeout_s: float) -> bool:
        """Held, and said so within ``timeout_s`` (a silent deadman is a released one)."""
        return self.deadman_held and time.monotonic() - self.deadman_rx_s <= timeout_s


def scene_from_info(info: dict) -> tuple[TaskScene, HandleModel]:
    """The task and the handle bench-sim's ``CooperativeInfo`` describes (no initial pose: the arm's is measured)."""
    try:
        target = None if info["target_m"] is None else np.asarray(info["target_m"], dtype=float)
        scene = TaskScene(
            info["task"],
            make_surface(info["phantom"]),
            float(info["task_duration_s"]),
            np.full(3, np.nan),
            np.eye(3),
            float(info["offset_m"]),
            target_m=target,
        )
        h = info["handle"]
        return scene, HandleModel(mass_kg=float(h["mass_kg"]), p_com_tool_m=tuple(h["p_com_tool_m"]))
    except (KeyError, TypeError, ValueError) as exc:
        raise ValidationError(f"Expected a {INFO_PROTOCOL} CooperativeInfo, got {info!r} ({exc})") from None


def _wait(robot: IgtlRobot, until, timeout_s: float, what: str) -> None:
    t_end = time.monotonic() + timeout_s
    while not until():
        if time.monotonic() > t_end:
            raise TrocarError(f"no {what} from {robot.name} within {timeout_s:g} s (is the cooperative bench up?)")
        fds = robot.fds()
        if fds:
            select.select(fds, [], [], 0.01)
        else:
            time.sleep(0.01)
        robot.update()


def _tare(robot: IgtlRobot, handle: HandleModel, tare_s: float) -> tuple[np.ndarray, int]:
    F, T, R, last = [], [], [], 0.0
    t_end = time.monotonic() + tare_s
    while time.monotonic() < t_end or len(F) < 5:
        select.select(robot.fds(), [], [], 0.005)
        cf, cp = robot.measured_cf(), robot.measured_cp()
        if cf.t_s > 0 and cp.t_s > 0 and cf.t_s != last:
            last = cf.t_s
            F.append(cf.force_world_n)
            T.append(cf.torque_world_nm)
            R.append(cp.T_world_tool[:3, :3])
        if time.monotonic() > t_end + 2.0:
            raise TrocarError(f"only {len(F)} handle readings in {tare_s + 2.0:g} s to tare")
    return tare_bias(np.array(F), np.array(T), np.array(R), handle), len(F)


def _default_out() -> Path:
    return Path("runs") / "live" / time.strftime("%Y%m%d-%H%M%S")


# layout: the run's stages in order (connect, tare, warm, run, stop, summary), each a few lines, top to bottom
def run_cooperative_live(
    robot: str = "igtl://127.0.0.1:18944",
    *,
    fixture: str = "alignment",
    duration_s: float = 10.0,
    out=None,
    force: bool = False,
    tare_s: float = 0.5,
    connect_timeout_s: float = 30.0,
    peer_timeout_s: float = 0.1,
    rt: bool = False,
    command: str = "trocar live --scenario cooperative",
) -> CooperativeLiveResult:
    """Run the cooperative loop with ``fixture`` against the arm at ``robot`` for ``duration_s``.

    Parameters
    ----------
    robot : str
        ``igtl://HOST:PORT`` of the arm's server (bench-sim's cooperative arm).
    fixture : {"free", "surface_following", "alignment", "targeting"}
        Free motion (``v = c f``) or the bench's task's fixture (Hager et al. V-B).
    duration_s : float
        How long the loop runs once armed, s.
    out : path-like, optional
        The run directory (default ``runs/live/<YYYYmmdd-HHMMSS>``); one that already holds a run is refused
        unless ``force``.
    tare_s : float
        How long the sensor is read, hands off, to tare it, s.
    connect_timeout_s, peer_timeout_s : float
        The start's wait for the arm, and the longest silence of a measured device (or the deadman) while running.
    rt : bool
        ``SCHED_FIFO`` (priority 50) for the loop where the OS grants it.
    command : str
        The command line for the manifest.

    Returns
    -------
    CooperativeLiveResult
    """
    from trocar.control.fixtures import FixtureGains
    from trocar.runner import RunDirectory

    check_fixture(fixture)
    if not (isinstance(duration_s, (int, float)) and 0 < duration_s < math.inf):
        raise ValidationError(f"Expected duration_s > 0 s and finite, got {duration_s!r}")
    if not (isinstance(tare_s, (int, float)) and 0.05 <= tare_s <= 60):
        raise ValidationError(f"Expected tare_s in [0.05, 60] s, got {tare_s!r}")
    host, port = parse_connect(robot, "--robot igtl://HOST:PORT")
    path = Path(out) if out is not None else _default_out()
    if (path / "manifest.json").exists() and not force:
        raise ValidationError(f"Expected --out {str(path)!r} to hold no run yet (give --force to reuse it)")
    config = {"scenario": "cooperative", "fixture": fixture, "robot": robot, "duration_s": duration_s, "rt": rt}
    rd = RunDirectory(path, command=command, config=config, seed=0)
    client = _ArmClient(host, port, deadman_device())
    arm = IgtlRobot(
        f"igtl://{host}:{port}",
        devices=cooperative_devices(),
        client=client,
        pumped=True,
        peer_timeout_s=peer_timeout_s,
        connect_timeout_s=max(2.0, peer_timeout_s),
    )
    summary: dict = {"scenario": "cooperative", "fixture": fixture, "robot": robot}
    stages: list[tuple[str, float]] = []
    t_start = time.monotonic()
    exit_code, reason, executor, diagram = EXIT_OK, "duration", None, None
    try:
        stages.append(("connecting", 0.0))
        arm.connect()
        _wait(arm, lambda: client.info is not None, connect_timeout_s, f"{INFO_DEVICE}")
        _wait(arm, lambda: arm.measured_cp().t_s > 0 and arm.measured_cf().t_s > 0, connect_timeout_s, "pose/wrench")
        scene, handle = scene_from_info(client.info)
        stages.append(("taring", time.monotonic() - t_start))
        bias, n_tare = _tare(arm, handle, tare_s)
        summary["tare"] = {"bias_sensor": bias.tolist(), "readings": n_tare, "handle_mass_kg": handle.mass_kg}
        stages.append(("warming", time.monotonic() - t_start))
        ctrl = controller_for_fixture(scene, fixture, FixtureGains(), rate_hz=100.0)
        z = np.array([0.0, 0.0, -1.0])
        ctrl.step(0.0, ControllerInputs(HandWrench(np.array([0.3, 0.1, -0.2]), np.zeros(3)), None, np.zeros(3), z))
        ctrl.reset()
        plant = RobotArmPlant(arm, lambda: client.deadman(peer_timeout_s), handle, bias)
        diagram = build_cooperative_loop(ctrl, plant)
        executor = RealTimeExecutor(diagram, sched_fifo_priority=50 if rt else None)
        stages.append(("armed", time.monotonic() - t_start))
        arm.enable()
        stages.append(("running", time.monotonic() - t_start))
        executor.run(float(duration_s))
        sr = executor.stop_reason
        reason = {"duration": "duration", "SIGINT": "interrupted (SIGINT)", "SIGTERM": "terminated (SIGTERM)"}.get(
            sr, str(sr)
        )
        exit_code = {"SIGINT": EXIT_SIGINT, "SIGTERM": EXIT_SIGTERM}.get(sr, EXIT_OK)
    except (TrocarError, OSError) as exc:
        running = any(s == "running" for s, _ in stages)
        exit_code, reason = (EXIT_FAULT if running else EXIT_START), f"{type(exc).__name__}: {exc}"
    except KeyboardInterrupt:
        exit_code, reason = EXIT_SIGINT, "interrupted (SIGINT)"
    finally:
        stages.append(("stopping", time.monotonic() - t_start))
        try:
            if arm.operating_state.value == "ENABLED":
                arm.servo_cv(np.zeros(3), np.zeros(3))
        except TrocarError:
            pass
        try:
            arm.disable()
        except TrocarError:
            pass
        if executor is not None:
            executor.release_realtime()
        arm.close()
    summary.update(_results(diagram, executor, scene if diagram is not None else None, client))
    summary["reason"], summary["exit_code"] = reason, exit_code
    summary["stages"] = [{"stage": s, "t_s": round(t, 4)} for s, t in stages]
    rd.write_summary(summary)
    if diagram is not None:
        rd.write_table("ticks", _tick_columns(diagram.system("record").columns()))
    if executor is not None:
        rd.manifest["timing"] = executor.stats()
    status = "ok" if exit_code == EXIT_OK else ("interrupted" if exit_code in (EXIT_SIGINT, EXIT_SIGTERM) else "fault")
    rd.finish(status if exit_code != EXIT_START else "failed", reason=reason)
    return CooperativeLiveResult(exit_code, rd.path, summary)


def _tick_columns(cols: dict) -> dict:
    """The per-tick table (``ticks.parquet``): time, the measured tip and tool axis (m, world), the gain switch, the
    deadman, the twist sent (m/s) and the operator's force after the tare and gravity compensation (N, world)."""
    out = {"t_s": np.asarray(cols["t_s"], dtype=float)}
    for name in ("p_tip_world", "z_tool_world", "v_world", "force_world"):
        a = np.asarray(cols[name], dtype=float).reshape(-1, 3)
        unit = {"p_tip_world": "_m", "v_world": "_m_s", "force_world": "_n"}.get(name, "")
        for k, axis in enumerate("xyz"):
            out[f"{name}_{axis}{unit}"] = a[:, k]
    out["switched"] = np.asarray(cols["switched"], dtype=bool)
    out["deadman"] = np.asarray(cols["deadman"], dtype=bool)
    out["t_pose_s"] = np.asarray(cols["t_pose_s"], dtype=float)
    return out


def _results(diagram, executor, scene, client: _ArmClient) -> dict:
    """The task measure over the ticks with the deadman held, the deadman's counts and the timing."""
    out: dict = {"deadman_messages": client.deadman_count}
    if executor is not None:
        out["timing"] = executor.stats()
    if diagram is None:
        return out
    cols = diagram.system("record").columns()
    held = np.array(cols["deadman"], dtype=bool)
    v = np.array(cols["v_world"], dtype=float).reshape(-1, 3)
    out["ticks"] = int(held.size)
    out["deadman_ticks"] = int(held.sum())
    out["moving_ticks_without_deadman"] = int(np.sum(~held & np.any(v != 0.0, axis=1)))
    if held.sum() >= 2:
        i = np.nonzero(held)[0]
        t = np.array(cols["t_s"])[i]
        P = np.array(cols["p_tip_world"], dtype=float)[i]
        Z = np.array(cols["z_tool_world"], dtype=float)[i]
        out["measure"] = task_measure(scene, t, P, Z)
    else:
        out["measure"] = None
    return out
