"""One controller at a time, end to end: ``trocar live`` controls a real ``trocar bench-sim`` process on loopback
while a second ``trocar live`` tries to take control (its claim is refused naming the first; the first runs on),
then an intruder client (another local process would be the same: every local process is 127.0.0.1) sends
``WristTargetToTracker`` commands to x = 150 mm. bench-sim refuses every one (the intruder never claimed command
authority) and tells live, which treats it as a fault: exit 3, the reason naming the intruder, the robot disabled,
and neither the robot's wrist nor the true tip moves toward the intruder's target."""

from __future__ import annotations

import json
import time

import numpy as np
from tests.cli.test_live import Proc, _bench_sim, _free_port, _read_run

from trocar.bench import DEVICES, bench_sim_config, pose_from_direction
from trocar.io.igtl import IgtlClient, Message, Transform
from trocar.sim.flexion.bench import initial_wrist
from trocar.sim.flexion.plant import BenchGeometry

CFG = bench_sim_config("realistic")
GEO = BenchGeometry.from_config(CFG)
P_W0_MM = 1e3 * initial_wrist(CFG, GEO)


def _xyz(msgs) -> np.ndarray:
    return np.array([m.content.matrix[:3, 3] for m in msgs]).reshape(-1, 3)


def _depth_mm(p_tip_mm: np.ndarray) -> np.ndarray:
    """Depth of the true tip beyond the 6 mm wall (mm; negative: in front of it)."""
    return (-(p_tip_mm * 1e-3 - GEO.surface_center) @ GEO.normal_out - CFG.wall_depth_m) * 1e3


def test_an_intruders_commands_move_nothing_and_fault_live(tmp_path):
    port = _free_port()
    addr = f"igtl://127.0.0.1:{port}"
    out, bench_out = tmp_path / "live", tmp_path / "bench"
    procs: list[Proc] = []
    observer = intruder = None
    try:
        # live first, waiting for the bench (start-up is not what this test is about: --no-rt, generous timeouts)
        live = Proc(
            "live",
            "--tracker",
            addr,
            "--robot",
            addr,
            "--duration",
            "40",
            "--out",
            str(out),
            "--no-rt",
            "--tracker-timeout",
            "0.5",
            "--robot-timeout",
            "0.5",
            "--connect-timeout",
            "30",
        )
        procs.append(live)
        bench, _ = _bench_sim("--duration", "90", "--out", str(bench_out), serve=f"127.0.0.1:{port}")
        procs.append(bench)
        observer = IgtlClient("127.0.0.1", port).start()  # a monitoring client: it reads, never claims
        seen: list = []

        def read():
            seen.extend(r for r in observer.drain() if r.message.device_name in (DEVICES["wrist"], DEVICES["truth"]))

        def wrists():
            return _xyz([r.message for r in seen if r.message.device_name == DEVICES["wrist"]])

        # live in control: the wrist follows its setpoints (the synthetic master moves from the start)
        end = time.monotonic() + 60.0
        while time.monotonic() < end and live.proc.poll() is None:
            read()
            w = wrists()
            if len(w) and np.max(np.linalg.norm(w - P_W0_MM, axis=1)) > 0.2:
                break
            time.sleep(0.05)
        else:
            raise AssertionError(f"live never moved the wrist: {''.join(live.err_lines)[-2000:]}")
        # a second controller's claim is refused naming the first: it never enables, the first runs on
        live2 = Proc(
            "live",
            "--tracker",
            addr,
            "--robot",
            addr,
            "--duration",
            "5",
            "--out",
            str(tmp_path / "live2"),
            "--no-rt",
            "--connect-timeout",
            "30",
        )
        procs.append(live2)
        code2, stdout2, stderr2 = live2.finish(90.0)
        assert code2 == 3 and "command authority is held by 127.0.0.1:" in stderr2 + stdout2, stdout2 + stderr2
        assert f"(trocar pid {live.proc.pid})" in stderr2 + stdout2, stdout2 + stderr2
        assert live.proc.poll() is None  # a refused claim moved nothing: the holder is not faulted
        print(f"second live: exit {code2}: {(stderr2 + stdout2).strip().splitlines()[-1]}")
        time.sleep(1.0)  # a second of live's own control
        read()
        n_before = len(seen)
        # the intruder: a client that never claimed, sending the wrist to x = 150 mm (15 mm deeper) at 200 Hz
        intruder = IgtlClient("127.0.0.1", port).start()
        assert intruder.wait_connected(10.0)
        intruder_addr = "127.0.0.1:%d" % intruder.connections[0].sock.getsockname()[1]
        target = P_W0_MM.copy()
        target[0] = 150.0
        t_first = time.monotonic()
        for _ in range(300):
            intruder.send(
                Message(
                    DEVICES["servo"],
                    Transform(pose_from_direction(target)),
                    time.time(),
                    {"TransformStatus": "OK"},
                    header_version=2,
                )
            )
            time.sleep(0.005)
        code, stdout, stderr = live.finish(60.0)
        time.sleep(0.5)  # the bench keeps streaming: the robot held where live left it
        read()
        assert code == 3, stdout + stderr
        manifest, summary, _ = _read_run(out)
        assert manifest["status"] == "fault" and manifest["exit_code"] == 3
        assert intruder_addr in manifest["reason"] and "another client commanded the robot" in manifest["reason"], (
            manifest["reason"]
        )
        assert summary["robot_state_final"] == "DISABLED"
        print(manifest["reason"])
        print(
            f"live's fault {1e3 * (summary['fault_monotonic_s'] - t_first):.1f} ms after the intruder's first command"
        )
    finally:
        for c in (observer, intruder):
            if c is not None:
                c.close()
        for p in procs[1:2]:  # bench-sim: SIGTERM ends it cleanly, with its summary
            if p.proc.poll() is None:
                p.proc.terminate()
                p.proc.wait(30)
        for p in procs:
            p.kill()
    # nothing moved toward the intruder's target: not the wrist (live's setpoints stay within a few mm of the
    # start, x = 135 mm; the intruder's is 150 mm), not the true tip beyond the wall
    before, after = seen[:n_before], seen[n_before:]
    w_before = _xyz([r.message for r in before if r.message.device_name == DEVICES["wrist"]])
    w_after = _xyz([r.message for r in after if r.message.device_name == DEVICES["wrist"]])
    d_before = _depth_mm(_xyz([r.message for r in before if r.message.device_name == DEVICES["truth"]]))
    d_after = _depth_mm(_xyz([r.message for r in after if r.message.device_name == DEVICES["truth"]]))
    assert len(w_after) > 100 and len(d_after) > 100, (len(w_after), len(d_after))
    print(
        f"wrist x before {w_before[:, 0].min():.3f}..{w_before[:, 0].max():.3f} mm, after {w_after[:, 0].min():.3f}.."
        f"{w_after[:, 0].max():.3f} mm; true tip depth beyond the wall before max {d_before.max():.3f} mm, after max "
        f"{d_after.max():.3f} mm"
    )
    assert w_after[:, 0].max() < max(w_before[:, 0].max(), P_W0_MM[0]) + 0.5
    assert np.ptp(w_after[:, 0]) < 1.0  # held where live left it (a wrist servoed to 150 mm moves 2-15 mm)
    assert d_after.max() < max(d_before.max(), 0.0) + 0.5  # (the intrusion of issue 27 took it 3.97 mm beyond)
    # bench-sim's own record: every intruder command refused and counted, live held control until it disabled
    s = json.loads((bench_out / "summary.json").read_text())
    assert s["counts"]["servo_unauthorised"] == 300, s["counts"]
    auth = s["authority"]
    # refused as "held by live" until live disabled (a few of them: it faults on the first report), then "unclaimed"
    assert (
        auth["counts"]["unauthorised"] >= 1
        and auth["counts"].get("unclaimed", 0) + auth["counts"]["unauthorised"] == 300
    )
    assert auth["counts"]["reports"] >= 2 and auth["counts"]["fault"] == 1  # live said FAULT, then DISABLE
    assert auth["counts"]["claims_refused"] == 1  # the second live's
    assert len(auth["holders"]) == 1 and auth["holders"][0]["why"] == "DISABLE", auth["holders"]
    assert auth["refused_clients"][0]["client"] == intruder_addr and auth["refused_clients"][1]["refused"] == 1
