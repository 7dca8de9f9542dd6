"""The live Foxglove view (:class:`trocar.io.mcap.LiveView`): what feeding it costs the loop.

Run: ``.venv/bin/python -m pytest benchmarks/bench_live_view.py -q -s`` (needs ``trocar[mcap]`` and ``websockets``).

- The per-call cost on the loop's thread of :meth:`LiveView.row` (one row of ``trocar live``'s table: a lock and
  a deque append; the messages are built on the view's thread), beside a bare ``list.append``, a bare
  ``deque.append`` and ``queue.Queue.put_nowait``; and of :meth:`LiveView.frame` (two 160 x 120 images copied).
- Receipt latency with and without the view: a sender process writes its ``CLOCK_MONOTONIC`` time on a socket
  at 144 Hz; this process waits in ``select`` (as ``trocar live``'s poller), stamps the arrival, does 0.3 ms of
  numpy work (the controller's compute) and, with the view, feeds it the row, and a surface and a stereo pair
  every fifth message; an independent client (``tests/io/foxglove_ws_client.py``, in its own process) subscribed
  to every channel. The arrival delay (sender's time -> this process awake) is what the view could add to
  ``trocar live``'s receipt -> ``servo_cp`` latency (the GIL held by the view's thread). ``TROCAR_VIEW_BENCH_S``
  seconds each (default 5). Printed, not asserted (timing depends on the machine's load).
"""

from __future__ import annotations

import collections
import os
import queue
import selectors
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("foxglove", reason="foxglove-sdk not installed (pip install 'trocar[mcap]')")

from trocar.bench import LIVE_COLUMNS
from trocar.io.mcap import LiveView

DURATION_S = float(os.environ.get("TROCAR_VIEW_BENCH_S", "5"))
ROOT = Path(__file__).resolve().parents[1]
#: trocar live's per-tick columns as docs/viewing.md measured them: the first 22 of the table's (:func:`_row` fills
#: these; the columns added since, the aligned wrist and the fit's, are not fed)
COLUMNS = LIVE_COLUMNS[:22]
SCENE = {"p_port_world": [0.3, 0.0, 0.05], "wall_depth_m": 0.006}
CAMERA = {
    "f_px": 200.0,
    "cx_px": 80.0,
    "cy_px": 60.0,
    "baseline_m": 0.005,
    "center_world": [0.5, 0.0, 0.1],
    "R_world_cam": np.diag([1.0, -1.0, -1.0]),
}


def _row(k: int) -> tuple:
    t = k / 144.0
    p = np.array([0.5 + 0.001 * np.sin(t), 0.001 * np.cos(t), -0.002])
    n = np.array([0.0, 0.0, 1.0])
    return (
        t,
        t,
        t,
        t,
        p,
        p,
        p,
        p,
        p,
        p,
        p,
        "",
        "ENABLED",
        "",
        False,
        "OK",
        0.5,
        False,
        p - 0.006 * n,
        n,
        -0.001,
        -0.001,
    )


def _grid() -> np.ndarray:
    u, v = np.meshgrid(np.linspace(-0.01, 0.01, 9), np.linspace(-0.01, 0.01, 9))
    return np.stack([0.5 + u, v, np.zeros_like(u)], axis=-1)


@pytest.fixture(scope="module")
def view():
    v = LiveView("127.0.0.1:0", COLUMNS, scene=SCENE)
    yield v
    v.close()


def test_feed_row(benchmark, ratios, view):
    row = _row(1)
    benchmark(view.row, 0.1, row)
    ratios.record("live view: feed one row", "ours (LiveView.row)", benchmark)


def test_feed_list_append(benchmark, ratios):
    out: list = []
    row = _row(1)
    benchmark(out.append, row)
    ratios.record("live view: feed one row", "reference (list.append)", benchmark)


def test_feed_deque_append(benchmark, ratios):
    out: collections.deque = collections.deque(maxlen=4096)
    row = _row(1)
    benchmark(out.append, row)
    ratios.record("live view: feed one row", "reference (deque.append)", benchmark)


def test_feed_queue_put(benchmark, ratios):
    q: queue.Queue = queue.Queue(maxsize=0)
    row = _row(1)

    def put():
        q.put_nowait(row)
        if q.qsize() > 4096:
            q.queue.clear()

    benchmark(put)
    ratios.record("live view: feed one row", "reference (queue.Queue.put_nowait)", benchmark)


def test_feed_frame(benchmark, ratios, view):
    left = np.zeros((120, 160), np.uint8)
    right = np.ones((120, 160), np.uint8)
    benchmark(view.frame, 0.1, left, right, CAMERA)
    ratios.record("live view: feed one stereo pair (2 x 160 x 120 copied)", "ours (LiveView.frame)", benchmark)


_SENDER = r"""
import socket, struct, sys, time
s = socket.create_connection(("127.0.0.1", int(sys.argv[1])))
s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
n, period = int(sys.argv[2]), 1.0 / 144.0
t0 = time.monotonic()
for k in range(n):
    while time.monotonic() < t0 + k * period:
        time.sleep(0.0002)
    s.sendall(struct.pack("<q", time.monotonic_ns()))
s.close()
"""

_CLIENT = r"""
import sys, time
sys.path.insert(0, sys.argv[3])
from foxglove_ws_client import FoxgloveClient
with FoxgloveClient("127.0.0.1", int(sys.argv[1])) as c:
    c.pump(lambda c: len(c.topics) >= 8, 10.0)
    c.subscribe(list(c.topics), 5.0)
    end = time.monotonic() + float(sys.argv[2])
    c.pump(lambda c: time.monotonic() > end, float(sys.argv[2]) + 1.0)
    c.subscribe(list(c.topics), 1.0)
    print(sum(len(v) for v in c.messages.values()), flush=True)
"""


def _paced_run(with_view: bool) -> dict:
    """Arrival delays (ms) of a 144 Hz sender in another process, with or without the view fed per message."""
    view = client = None
    if with_view:  # the view and its client first: the sender starts on a settled process
        view = LiveView("127.0.0.1:0", COLUMNS, scene=SCENE)
        view.row(0.0, _row(0))
        view.frame(0.0, np.zeros((120, 160), np.uint8), np.zeros((120, 160), np.uint8), CAMERA)
        view.surface(0.0, _grid())
        client = subprocess.Popen(
            [sys.executable, "-c", _CLIENT, str(view.port), str(DURATION_S + 2.0), str(ROOT / "tests" / "io")],
            stdout=subprocess.PIPE,
            text=True,
        )
        time.sleep(2.0)
    lst = socket.create_server(("127.0.0.1", 0))
    n = int(DURATION_S * 144)
    sender = subprocess.Popen([sys.executable, "-c", _SENDER, str(lst.getsockname()[1]), str(n)])
    conn, _ = lst.accept()
    conn.setblocking(False)
    sel = selectors.DefaultSelector()
    sel.register(conn, selectors.EVENT_READ)
    delays, buf, k = [], b"", 0
    a = np.random.default_rng(0).standard_normal((60, 60))
    left = np.random.default_rng(1).integers(0, 255, (120, 160), dtype=np.uint8)
    grid = _grid()
    deadline = time.monotonic() + DURATION_S + 10.0
    while k < n and time.monotonic() < deadline:
        if not sel.select(0.5):
            continue
        now = time.monotonic_ns()
        data = conn.recv(4096)
        if not data:
            break
        buf += data
        while len(buf) >= 8:
            (sent,) = struct.unpack_from("<q", buf)
            buf = buf[8:]
            delays.append((now - sent) * 1e-6)
            k += 1
            t_end = time.perf_counter() + 0.0003
            while time.perf_counter() < t_end:  # the controller's compute
                a @ a
            if view is not None:
                view.row(k / 144.0, _row(k))
                if k % 5 == 0:
                    view.surface(k / 144.0, grid)
                    view.frame(k / 144.0, left, left, CAMERA)
    sender.wait(10)
    conn.close()
    lst.close()
    out = {"n": len(delays)}
    if view is not None:
        out["client_messages"] = int((client.communicate(timeout=30)[0] or "0").strip() or 0)
        view.close()
        out.update(dropped=view.dropped, errors=view.errors)
    d = np.array(delays[72:])  # after the first 0.5 s
    out.update(median=float(np.median(d)), p99=float(np.percentile(d, 99)), max=float(d.max()))
    return out


def test_receipt_latency_with_and_without_the_view():
    rows = []
    for with_view in (False, True, False, True):
        r = _paced_run(with_view)
        rows.append((with_view, r))
    print(
        f"\n144 Hz sender in another process -> this process awake (ms), {DURATION_S:.0f} s each, "
        f"load {os.getloadavg()[0]:.1f}:"
    )
    for with_view, r in rows:
        extra = (
            f", client received {r['client_messages']} messages, dropped {r['dropped']}, errors {r['errors']}"
            if with_view
            else ""
        )
        print(
            f"  {'with the view ' if with_view else 'without       '}: median {r['median']:.3f} p99 {r['p99']:.3f} "
            f"max {r['max']:.3f} (n {r['n']}){extra}"
        )


@pytest.fixture(scope="module")
def bench_sim_view():
    """A breathing bench-sim (server bound, not serving) with a LiveView attached, one tracker update and one
    stereo pair to feed it."""
    from trocar.bench import BENCH_SIM_VIEW_COLUMNS, BenchSim, BenchSimOptions
    from trocar.io.igtl import IgtlServer
    from trocar.sim.flexion.rod_sensors import ServoWrist

    server = IgtlServer("127.0.0.1", 0, listen=False)
    bench = BenchSim(server, BenchSimOptions(surface="breathing"))
    view = LiveView("127.0.0.1:0", BENCH_SIM_VIEW_COLUMNS, queue_size=1024)
    bench.attach_view(view)
    s = bench.diagram.system("rod").step(0.0, ServoWrist(bench.p_w0))
    m = bench.diagram.system("subject").step(0.0, type("I", (), {"p_tip_seen_world": s.p_tip_true_world})())
    f = bench.endoscope.step(0.0, None)
    yield bench, s, m, f
    view.close()
    server.close()


def test_bench_sim_view_row(benchmark, ratios, bench_sim_view):
    bench, s, m, _ = bench_sim_view
    T_wall = bench._true_wall_mm(0.1, s.p_tip_true_world)  # computed once per update for the wire anyway
    benchmark(bench._view_row, 0.1, s, m, T_wall)
    ratios.record("bench-sim: feed the view per tracker update", "ours (_view_row)", benchmark)


def test_bench_sim_view_frame(benchmark, ratios, bench_sim_view):
    bench, _, _, f = bench_sim_view
    benchmark(bench._view_frame, f)
    ratios.record("bench-sim: feed the view per stereo pair (+ 9 x 9 true surface)", "ours (_view_frame)", benchmark)
