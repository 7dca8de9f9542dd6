"""The simulated bench closed through the wire: a minimal Flex-Track client over OpenIGTLink against
``trocar bench-sim``, beside the in-process trial of the same bench with the same seeds.

Run: ``.venv/bin/python -m pytest benchmarks/bench_bench_sim.py -q -s`` (3 subjects x 20 s, seed 0;
``TROCAR_BENCH_SIM_S`` and ``TROCAR_BENCH_SIM_SUBJECTS`` change them). The client runs under ``SCHED_FIFO``
(priority 50) with ``gc.freeze()``, as ``trocar live`` does by default (``TROCAR_BENCH_SIM_RT=0``: without),
so that its receive-to-send time stands beside live's receipt -> ``servo_cp`` (docs/live.md, "Where an
update's time goes").

The client is what a controller process does, kept to the minimum: on each ``StylusTipToTracker``
sample (the master, sent last in each tracker update) it takes the latest ``TipToTracker``,
``WristSensorToTracker`` and ``WristToTracker``, applies the 6 mm wall
(``ForbiddenRegionFixture.below_surface``), steps Flex-Track through ``supervised_wrist_command`` (the
safety monitor) on the sender's clock, and sends the setpoint as ``WristTargetToTracker``, with the
session token it was granted when it claimed command authority (``ENABLE`` on ``RobotCommand``, before its
first command: bench-sim refuses commands from any client that does not hold it). The
in-process reference is ``run_flexion_trial("flex_track", ...)`` with the bench's config
(``bench_sim_config()``), the subject's traits and the same ``rng.spawn(2)`` order. Both runs draw the
same noise; the wire adds the transport (float32 millimetres), the setpoint's arrival time (the loop
delay through the client) and the wall clock. The table prints the max depth beyond the wall
(true tip), the fallbacks, the client's receive-to-send time, and the tip sample's age when the client
receives it (its measurement time on the sender's clock to the receipt: the bench's rod solve and
the transport; the two clocks are the same machine's ``time.time()`` and ``time.monotonic()``). It is the
side-by-side of ``trocar live`` in miniature, not a replacement for it.
"""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from trocar.bench import DEVICES, bench_sim_config, pose_from_direction
from trocar.control.flexion import FlexionControlInputs, controller_for_variant
from trocar.control.forbidden_region import ForbiddenRegionFixture
from trocar.control.safety import SafetyMonitor
from trocar.io.igtl import TOKEN_KEY, IgtlClient, Message, String, Transform
from trocar.sim.flexion.bench import initial_wrist, run_flexion_trial, supervised_wrist_command
from trocar.sim.flexion.operator import SyntheticSubject, sample_traits
from trocar.sim.flexion.plant import BenchGeometry

DURATION_S = float(os.environ.get("TROCAR_BENCH_SIM_S", "20"))
SUBJECTS = int(os.environ.get("TROCAR_BENCH_SIM_SUBJECTS", "3"))
RT = os.environ.get("TROCAR_BENCH_SIM_RT", "1") != "0"  # the client under SCHED_FIFO, as trocar live's default
SEED = 0
ROWS: list[dict] = []


def _in_process(cfg, geo, subject: int) -> dict:
    rng = np.random.default_rng(SEED)
    op_rng, sensor_rng = rng.spawn(2)
    traits = sample_traits(np.random.default_rng(np.random.SeedSequence(0, spawn_key=(subject,))))
    op = SyntheticSubject(
        traits,
        op_rng,
        surface_center=geo.surface_center,
        normal_out=geo.normal_out,
        e_lateral=geo.e_lateral,
        e_vertical=geo.e_vertical,
        wall_depth_m=cfg.wall_depth_m,
        circle_radius_m=cfg.circle_diameter_m / 2,
        rate_hz=cfg.sensor_rate_hz,
    )
    log = run_flexion_trial("flex_track", op, sensor_rng, duration_s=DURATION_S, cfg=cfg)
    return {"max_depth_mm": 1e3 * float(log.depth_beyond_wall_m.max()), "fallbacks": dict(log.fallbacks)}


def _claim(client: IgtlClient, device: str, timeout_s: float = 30.0) -> str:
    """Claim command authority on ``device`` (``docs/openigtlink.md``, "Command authority"); returns the token."""
    if not client.wait_connected(timeout_s):
        raise AssertionError(f"bench-sim at {client.address} did not accept a connection within {timeout_s} s")
    client.send(Message(device, String("ENABLE"), time.time(), {"ClientName": "bench_bench_sim"}, 2))
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        client.pump(0.01)
        for rec in client.drain():
            m = rec.message
            if m.device_name == device and m.content.text == "GRANTED":
                return m.metadata[TOKEN_KEY]
            if m.device_name == device:
                raise AssertionError(f"command authority not granted: {m.content.text} {m.metadata}")
    raise AssertionError(f"no answer to the claim on {device} within {timeout_s} s")


def _realtime() -> str:
    """The client's real-time options, as ``trocar live``'s defaults: ``SCHED_FIFO`` priority 50 and
    ``gc.freeze()`` (no ``mlockall``: it would lock the whole pytest process); put back after the run. Returns what
    took effect (``"sched_fifo,gc_freeze"``, or the OS's refusal)."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    except (OSError, AttributeError) as exc:
        return f"refused ({exc})"
    gc.freeze()
    return "sched_fifo,gc_freeze"


def _over_the_wire(cfg, geo, subject: int) -> dict:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "trocar",
            "bench-sim",
            "--serve",
            "0",
            "--seed",
            str(SEED),
            "--subject",
            str(subject),
            "--duration",
            str(DURATION_S + 3),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    host, port = proc.stdout.readline().strip().rsplit(" ", 1)[-1].rsplit(":", 1)
    client = IgtlClient(host, int(port))
    token = _claim(client, "RobotCommand")  # the device bench-sim names in BenchSimInfo["command_authority"]
    ctrl = controller_for_variant(
        "flex_track",
        cfg.rod_length_m,
        cfg.EI,
        gain=cfg.controller_gain,
        max_wrist_step_m=cfg.max_wrist_step_m,
        straight_tolerance_rad=cfg.straight_tolerance_rad,
        method=cfg.method,
    )
    rt = _realtime() if RT else "off"
    monitor = SafetyMonitor(initial_wrist(cfg, geo), max_speed_m_s=cfg.max_wrist_step_m * cfg.sensor_rate_hz * 1.5)
    fixture = ForbiddenRegionFixture.below_surface(geo.surface_center, geo.normal_out, cfg.wall_depth_m)
    latest, depth_mm, fallbacks, events, compute_ns, age_s = {}, [], {}, {}, [], []
    wall_minus_mono = (
        time.time() - time.monotonic()
    )  # the sender stamps seconds since 1970; receive times are monotonic
    epoch0 = None
    end = time.monotonic() + DURATION_S + 15
    try:
        while time.monotonic() < end and proc.poll() is None:
            client.pump(0.002)
            for rec in client.drain():
                m = rec.message
                latest[m.device_name] = m
                if m.device_name == DEVICES["tip"]:
                    age_s.append(rec.rx_ns * 1e-9 + wall_minus_mono - m.timestamp_s)
                if m.device_name == DEVICES["truth"]:
                    if epoch0 is not None and m.timestamp_s - epoch0 <= DURATION_S:
                        depth_mm.append(
                            float(
                                -(m.content.matrix[:3, 3] * 1e-3 - geo.surface_center) @ geo.normal_out
                                - cfg.wall_depth_m
                            )
                            * 1e3
                        )
                if m.device_name != DEVICES["master"] or not all(
                    DEVICES[k] in latest for k in ("tip", "wrist", "wrist_sensor")
                ):
                    continue
                epoch0 = m.timestamp_s if epoch0 is None else epoch0
                t = m.timestamp_s - epoch0
                if t > DURATION_S:
                    continue
                tip, ws, w = latest[DEVICES["tip"]], latest[DEVICES["wrist_sensor"]], latest[DEVICES["wrist"]]
                p_des = fixture.apply(m.content.matrix[:3, 3] * 1e-3).p_tip_adjusted_world
                p_w = w.content.matrix[:3, 3] * 1e-3  # the robot's measured_cp (the realistic model's p_w source)
                inputs = FlexionControlInputs(
                    p_des,
                    p_w,
                    ws.content.matrix[:3, 2],
                    geo.p_port,
                    tip.content.matrix[:3, 3] * 1e-3,
                    tip.content.matrix[:3, 2],
                    ws.timestamp_s - epoch0,
                    tip.timestamp_s - epoch0,
                )
                _, so = supervised_wrist_command(
                    t, ctrl, monitor, inputs, p_w, w.timestamp_s - epoch0, fallbacks, events
                )
                client.send(
                    Message(
                        DEVICES["servo"],
                        Transform(pose_from_direction(1e3 * so.p_wrist_setpoint_world)),
                        time.time(),
                        {"TransformStatus": "OK", TOKEN_KEY: token},
                        2,
                    )
                )
                compute_ns.append(time.monotonic_ns() - rec.rx_ns)
        proc.wait(timeout=30)
    finally:
        if rt.startswith("sched_fifo"):
            gc.unfreeze()
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        client.close()
        if proc.poll() is None:
            proc.kill()
    line = proc.stdout.read().strip().splitlines()[-1]
    return {
        "max_depth_mm": max(depth_mm),
        "fallbacks": fallbacks,
        "events": events,
        "samples": len(depth_mm),
        "tip_age_median_ms": 1e3 * float(np.median(age_s)),
        "tip_age_p99_ms": 1e3 * float(np.percentile(age_s, 99)),
        "rx_to_send_median_ms": float(np.median(compute_ns)) * 1e-6,
        "rx_to_send_p99_ms": float(np.percentile(compute_ns, 99)) * 1e-6,
        "bench_sim": line,
        "rt": rt,
    }


@pytest.mark.parametrize("subject", range(SUBJECTS))
def test_flex_track_over_the_wire_beside_in_process(subject):
    cfg = bench_sim_config("realistic")
    geo = BenchGeometry.from_config(cfg)
    ref = _in_process(cfg, geo, subject)
    wire = _over_the_wire(cfg, geo, subject)
    ROWS.append({"subject": subject, "in_process": ref, "wire": wire})
    assert np.isfinite(wire["max_depth_mm"])


def teardown_module(module):
    if not ROWS:
        return
    print(f"\nFlex-Track, bench-sim (realistic sensor model), seed {SEED}, {DURATION_S:g} s per subject")
    print(
        f"{'subject':>7s} {'in-process mm':>13s} {'wire mm':>8s} {'ratio':>6s}  "
        f"{'fallbacks in-process / wire':34s} {'rx->send med/p99 ms':>20s}"
    )
    for r in ROWS:
        a, b = r["in_process"], r["wire"]
        print(
            f"{r['subject']:7d} {a['max_depth_mm']:13.3f} {b['max_depth_mm']:8.3f} "
            f"{b['max_depth_mm'] / a['max_depth_mm']:6.2f}  "
            f"{str(a['fallbacks']) + ' / ' + str(b['fallbacks']):34s} "
            f"{b['rx_to_send_median_ms']:9.3f} / {b['rx_to_send_p99_ms']:.3f}"
        )
        print(
            f"        tip sample age at receipt (measurement -> client): median {b['tip_age_median_ms']:.3f} ms, "
            f"p99 {b['tip_age_p99_ms']:.3f} ms"
        )
        print(f"        {b['bench_sim']}")
        print(f"        client real-time options: {b['rt']}")
    a = np.mean([r["in_process"]["max_depth_mm"] for r in ROWS])
    b = np.mean([r["wire"]["max_depth_mm"] for r in ROWS])
    print(f"mean max depth beyond the wall: in-process {a:.3f} mm, over the wire {b:.3f} mm (x{b / a:.2f})")
