"""trocar.io.mcap.LiveView: the MCAP log's channels served live, checked with an independent protocol client.

The client (``foxglove_ws_client.py``, on ``websockets``) is written from the Foxglove WebSocket protocol's
specification, not foxglove-sdk's; it decodes the protobuf messages with the FileDescriptorSet each channel
advertises. Loopback only; every wait is bounded.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("foxglove", reason="foxglove-sdk not installed (pip install 'trocar[mcap]')")
pytest.importorskip("websockets", reason="websockets not installed (pip install 'trocar[test]')")
pytest.importorskip("mcap_protobuf", reason="mcap-protobuf-support not installed (pip install 'trocar[mcap]')")

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the client beside this file (--import-mode=importlib)
from foxglove_ws_client import FoxgloveClient  # noqa: E402

from trocar.bench import LIVE_COLUMNS as COLUMNS  # noqa: E402 - the view takes live's columns as an argument
from trocar.errors import ValidationError  # noqa: E402
from trocar.io.mcap import SCHEMAS, LiveView, decode, read_mcap  # noqa: E402

SCENE = {"p_port_world": [0.3, 0.0, 0.05], "wall_depth_m": 0.006}
CAMERA = {
    "f_px": 200.0,
    "cx_px": 80.0,
    "cy_px": 60.0,
    "baseline_m": 0.005,
    "center_world": [0.5, 0.0, 0.1],
    "R_world_cam": np.diag([1.0, -1.0, -1.0]).tolist(),
}
FORBIDDEN_CAPABILITIES = {"clientPublish", "parameters", "parametersSubscribe", "services"}


def live_row(k: int, moving: bool = True) -> tuple:
    """A row of ``trocar live``'s table (COLUMNS order), the wall moving (tracked) or fixed (known)."""
    t = k / 144.0
    tip = np.array([0.5 + 1e-3 * math.sin(t), 1e-3 * math.cos(t), -0.002])
    n = np.array([0.0, 0.0, 1.0])
    wall = np.array([0.5, 0.0, -0.006 + (2e-3 * math.sin(2 * t) if moving else 0.0)])
    vals = {
        "t_s": t,
        "t_rx_s": t,
        "t_tip_sample_s": t,
        "t_wrist_sample_s": t,
        "p_tip_true_world": tip,
        "p_tip_measured_world": tip + 1e-4,
        "p_tip_desired_world": tip,
        "p_master_world": tip,
        "p_wrist_measured_world": tip + [0, 0, 0.3],
        "p_wrist_desired_world": tip + [0, 0, 0.3],
        "p_wrist_setpoint_world": tip + [0, 0, 0.3],
        "fallback": "",
        "safety_state": "ENABLED",
        "safety_event": "",
        "hold": False,
        "tip_status": "OK",
        "latency_ms": 0.5,
        "conservative": k % 50 == 0,
        "p_wall_world": wall,
        "n_wall_out_world": n,
        "depth_beyond_enforced_wall_m": float(wall[2] - tip[2]),
        "depth_beyond_true_wall_m": math.nan,
        "p_wrist_aligned_world": tip + [0, 0, 0.3],
        "wrist_alignment_s": 0.0,
        "port_prior_weight": 0.8,
        "p_tip_model_world": tip,
        "port_distance_m": 0.32,
        "t_readable_s": t,
        "t_decoded_s": t,
        "t_sample_s": t,
        "t_fixture_s": t,
        "t_controller_s": t,
        "t_safety_s": t,
        "t_sent_s": t + 5e-4,
    }
    return tuple(vals[c] for c in COLUMNS)


def grid(k: int) -> np.ndarray:
    u, v = np.meshgrid(np.linspace(-0.01, 0.01, 5), np.linspace(-0.01, 0.01, 5))
    return np.stack([0.5 + u, v, np.full_like(u, 1e-4 * k)], axis=-1)


def images(k: int) -> tuple[np.ndarray, np.ndarray]:
    left = np.full((12, 16), k % 256, np.uint8)
    return left, 255 - left


def test_an_independent_client_decodes_the_tip_wall_and_surface_live_and_the_mcap_has_the_same_channels(tmp_path):
    path = tmp_path / "live.mcap"
    view = LiveView("127.0.0.1:0", COLUMNS, scene=SCENE, mcap_path=path, metadata={"trocar.run": {"seed": 0}})
    try:
        assert view.host == "127.0.0.1" and view.port > 0 and view.address == f"127.0.0.1:{view.port}"
        view.row(0.0, live_row(0))
        view.surface(0.0, grid(0))
        view.frame(0.0, *images(0), CAMERA)
        with FoxgloveClient("127.0.0.1", view.port) as client:
            want = ["/tf/tip", "/scene/wall", "/scene/surface", "/state", "/camera/left/image", "/tf/camera_left"]
            assert client.subscribe(want) == sorted(want)
            info = client.server_info
            assert client.subprotocol in ("foxglove.websocket.v1", "foxglove.sdk.v1")
            assert not set(info["capabilities"]) & FORBIDDEN_CAPABILITIES, info["capabilities"]
            for c in client.channels.values():
                assert SCHEMAS[c["topic"]] == c["schemaName"] and c["encoding"] in ("protobuf", "json")
            # the protocol acknowledges no subscription: the server may take it after the next log, so the feed
            # starts once the subscription is seen to work (row 0 logged again until its tip arrives)
            t_end, repeats = time.monotonic() + 10.0, 0
            while not client.messages.get("/tf/tip") and time.monotonic() < t_end:
                view.row(0.0, live_row(0))
                repeats += 1
                client.pump(lambda c: bool(c.messages.get("/tf/tip")), 0.05)
            for k in range(1, 145):  # at the tracker's pace, as a live run feeds it (a burst of 1 MB of frames
                # can overflow a slow client's queue on a loaded machine: the server drops for a slow client)
                view.row(k / 144.0, live_row(k))
                if k % 5 == 0:
                    view.surface(k / 144.0, grid(k))
                    view.frame(k / 144.0, *images(k), CAMERA)
                time.sleep(1.0 / 144.0)
            assert client.collect({"/tf/tip": 145, "/scene/wall": 5, "/scene/surface": 20, "/state": 144}, 20.0), {
                t: len(v) for t, v in client.messages.items()
            }
            tips = {t: m for t, m in client.messages["/tf/tip"]}
            m = tips[round(1e9 * 72 / 144.0)]
            assert m.child_frame_id == "tip" and m.parent_frame_id == "world"
            np.testing.assert_allclose(
                [m.translation.x, m.translation.y, m.translation.z], live_row(72)[COLUMNS.index("p_tip_true_world")]
            )
            wall_t, wall = client.messages["/scene/wall"][-1]
            k = round(wall_t * 144e-9)
            p = wall.entities[0].cubes[0].pose.position
            np.testing.assert_allclose([p.x, p.y, p.z], live_row(k)[COLUMNS.index("p_wall_world")], atol=1e-12)
            surf_t, surf = client.messages["/scene/surface"][-1]
            pts = surf.entities[0].triangles[0].points
            z = 1e-4 * round(surf_t * 144e-9)
            assert len(pts) == 6 * 4 * 4 and {round(q.z, 12) for q in pts} == {round(z, 12)}
            state = client.messages["/state"][-1][1]
            assert state["safety_state"] == "ENABLED" and "p_tip_true_world_x" not in state
            advertised = set(client.topics)
    finally:
        view.close()
    assert view.dropped == 0 and view.errors == 0 and view.logged == view.fed
    c = read_mcap(path)
    by = c.by_topic()
    assert c.complete and set(by) == set(c.channels)
    assert advertised <= set(c.channels) and set(c.channels) <= set(SCHEMAS)
    assert {
        "/scene/wall",
        "/scene/surface",
        "/camera/left/image",
        "/camera/right/calibration",
        "/tf/camera_left",
    } <= set(by)
    assert len(by["/tf/tip"]) == 145 + repeats and len(by["/scene/surface"]) == len(by["/camera/left/image"]) == 29
    assert decode(by["/camera/right/image"][3], c).data == images(15)[1].tobytes()
    assert c.metadata["trocar.run"]["seed"] == "0"


def test_a_late_subscriber_gets_the_port_the_static_scene_and_a_fixed_wall_again():
    with LiveView("127.0.0.1:0", COLUMNS, scene=SCENE) as view:
        for k in range(20):
            view.row(k / 144.0, live_row(k, moving=False))
        with FoxgloveClient("127.0.0.1", view.port) as client:
            client.pump(lambda c: {"/tf/port", "/scene/static", "/scene/wall"} <= set(c.topics), 10.0)
            client.subscribe(["/tf/port", "/scene/static", "/scene/wall"])
            assert client.collect({"/tf/port": 1, "/scene/static": 1, "/scene/wall": 1}, 10.0)
            port = client.messages["/tf/port"][0][1].translation
            assert [port.x, port.y, port.z] == SCENE["p_port_world"]


def test_the_feed_never_waits_the_oldest_item_is_dropped_and_counted(monkeypatch):
    gate = threading.Event()
    view = LiveView("127.0.0.1:0", COLUMNS, scene=SCENE, queue_size=5)
    handle = view._handle

    def slow(item):
        gate.wait(10.0)
        handle(item)

    monkeypatch.setattr(view, "_handle", slow)
    try:
        for k in range(30):
            view.row(k / 144.0, live_row(k))
        assert view.fed == 30 and view.dropped >= 30 - 5 - 1
    finally:
        gate.set()
        view.close()
    assert view.logged + view.dropped == view.fed and view.errors == 0


def test_an_mcap_only_view_and_bad_arguments(tmp_path):
    with LiveView(None, COLUMNS, scene=SCENE, mcap_path=tmp_path / "v.mcap") as view:
        assert view.port is None and view.address is None
        for k in range(10):
            view.row(k / 144.0, live_row(k))
    assert len(read_mcap(tmp_path / "v.mcap").by_topic()["/tf/tip"]) == 10
    with pytest.raises(ValidationError, match="neither"):
        LiveView(None, COLUMNS)
    with pytest.raises(ValidationError, match="queue_size"):
        LiveView("0", COLUMNS, queue_size=0)
    with pytest.raises(ValidationError, match="columns"):
        LiveView("0", ())
    with pytest.raises(ValidationError, match="--foxglove"):
        LiveView("127.0.0.1:99999", COLUMNS)
    with LiveView("127.0.0.1:0", COLUMNS) as a, pytest.raises(ValidationError, match=f"127.0.0.1:{a.port}"):
        LiveView(f"127.0.0.1:{a.port}", COLUMNS)
