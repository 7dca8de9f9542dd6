"""The watchers of a live run in a process of their own: the loop's thread only pickles and writes to a pipe.

Building the scene's OpenIGTLink messages and the Foxglove protobufs, compressing the MCAP chunks and serving
the clients takes the interpreter's lock for tens to hundreds of microseconds at a time; in the loop's process
(:class:`~trocar.bench.LiveWatch`, threads) the ``SCHED_FIFO`` loop thread then waits for that lock
behind a normal-priority thread (measured on 2 cores with ``--wall tracked``: receipt -> ``servo_cp`` p99 3-17 ms
with the watchers against 2.2-2.5 ms without). Here they run in a child process
(``python -m trocar.bench._watch_process``) with its own interpreter lock: :class:`WatchProcess` (the loop's side)
writes length-prefixed pickles to the child's stdin without ever blocking (a full pipe keeps the rest for the
next call, up to 4 MiB, then drops and counts), and the child hosts the publisher
(:func:`~trocar.io.igtl.open_scene_publisher`) and the view (:class:`~trocar.io.mcap.LiveView`) in a
:class:`~trocar.bench.LiveWatch` of its own. The child dies with its parent (``PR_SET_PDEATHSIG``).
"""

from __future__ import annotations

import json
import os
import pickle
import struct
import subprocess
import sys
import time

import numpy as np

from trocar.bench._bench_child import _die_with_parent
from trocar.errors import TrocarError, ValidationError

_LEN = struct.Struct(">I")
_MAX_PENDING = 4 << 20  # bytes held for a slow child before items are dropped
#: Items are written to the child at most this often (s): each write wakes the child, and a wake-up of a process on
#: the other CPU costs the writer 40-60 us on a virtual machine (measured: 56 us an update written one by one
#: under SCHED_FIFO, the pickle itself 2 us); people watching do not see 20 ms.
_FLUSH_PERIOD_S = 0.02


class WatchProcess:
    """The loop's side of the watchers' process (the interface of :class:`~trocar.bench.LiveWatch`).

    Parameters
    ----------
    publish, scene_serve : str, optional
        ``--publish igtl://HOST[:PORT]`` and ``--scene-serve [HOST:]PORT`` (the scene to 3D Slicer).
    foxglove : str, optional
        ``--foxglove [HOST:]PORT`` (the live view).
    mcap_path : path, optional
        The run's MCAP file (written by the view).
    columns : sequence of str
        The per-tick table's columns, in a row's order.
    scene : dict, optional
        The static scene (``Trace.scene``).
    say : callable(str)
        Where a first failure's line goes.
    """

    def __init__(
        self,
        *,
        publish=None,
        scene_serve=None,
        foxglove=None,
        mcap_path=None,
        columns=(),
        scene=None,
        say=print,
    ):
        self.say = say
        self.dropped = 0
        self.errors: dict[str, int] = {}
        self._pending = bytearray()
        self._last_flush = 0.0
        self._dead = False
        self.wants_surface = True
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "trocar.bench._watch_process"],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            start_new_session=True,
            preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None,
        )
        config = {
            "publish": publish,
            "scene_serve": scene_serve,
            "foxglove": foxglove,
            "mcap_path": None if mcap_path is None else str(mcap_path),
            "columns": list(columns),
            "scene": scene,
        }
        self._write_blocking(("config", config))
        ready = self._read_line(60.0)
        if "error" in ready:
            self.proc.wait(10)
            raise ValidationError(ready["error"]) if ready.get("kind") == "validation" else TrocarError(ready["error"])
        self.addresses = ready.get("addresses", {})
        os.set_blocking(self.proc.stdin.fileno(), False)

    # ------------------------------------------------------------------ the pipe
    def _write_blocking(self, item) -> None:
        data = pickle.dumps(item, protocol=pickle.HIGHEST_PROTOCOL)
        self.proc.stdin.write(_LEN.pack(len(data)) + data)
        self.proc.stdin.flush()

    def _read_line(self, timeout_s: float) -> dict:
        import select

        r, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        line = self.proc.stdout.readline() if r else b""
        if not line:
            return {"error": f"the watchers' process (pid {self.proc.pid}) did not answer within {timeout_s:g} s"}
        return json.loads(line)

    def _put(self, item) -> None:
        """Pickle ``item`` and write what the pipe takes now; never blocks (the loop's thread calls it)."""
        if self._dead:
            return
        data = pickle.dumps(item, protocol=pickle.HIGHEST_PROTOCOL)
        if len(self._pending) + len(data) > _MAX_PENDING:
            self.dropped += 1
            self._flush()
            return
        self._pending += _LEN.pack(len(data))
        self._pending += data
        now = time.perf_counter()
        if now - self._last_flush >= _FLUSH_PERIOD_S:  # one write (one wake-up of the child) per period
            self._last_flush = now
            self._flush()

    def _flush(self) -> None:
        try:
            while self._pending:
                n = os.write(self.proc.stdin.fileno(), self._pending)
                del self._pending[:n]
        except BlockingIOError:
            pass
        except OSError as exc:  # the child died: the loop goes on without watchers
            self._dead = True
            self._failed("watchers' process", exc)

    def _failed(self, who: str, exc: BaseException) -> None:
        n = self.errors.get(who, 0) + 1
        self.errors[who] = n
        if n == 1:
            self.say(f"live: {who} failed (the loop goes on): {type(exc).__name__}: {exc}")

    # ------------------------------------------------------------------ LiveWatch's interface
    def warm_up(self) -> None:
        """Done in the child before it said it was ready."""

    def update(
        self,
        t: float,
        row: tuple,
        p_tip_world,
        tip_direction_world,
        p_wrist_world,
        wrist_direction_world,
        region,
        control,
        safety,
        wall,
    ) -> None:
        """One update: the row, and the scene's parts, as plain floats and tuples (a numpy array pickles ten
        times slower than the tuple of its three floats: 94 against about 10 us an update, measured)."""
        self._put(
            (
                "u",
                t,
                tuple(_plain(v) for v in row),
                _plain(p_tip_world),
                _plain(tip_direction_world),
                _plain(region.p_tip_adjusted_world),
                _plain(p_wrist_world),
                _plain(wrist_direction_world),
                None if wall is None else (_plain(wall.normal), float(wall.offset)),
                safety.state.value,
                control.fallback or None,
            )
        )

    def surface(self, t: float, points_world, pair=None, calibration=None) -> None:
        """After a surface update: its points and the pair (copied by the pickle)."""
        from trocar.bench._live_watch import calibration_dict

        self._put(("s", t, points_world, pair, calibration_dict(calibration)))

    def close(self) -> dict:
        """Send what is held (blocking now), tell the child to finish (the MCAP file closed), read its counts."""
        out: dict = {"errors": dict(self.errors), "dropped_by_loop": self.dropped}
        if not self._dead:
            try:
                os.set_blocking(self.proc.stdin.fileno(), True)
                self.proc.stdin.write(bytes(self._pending))
                self._pending.clear()
                self._write_blocking(("close",))
                self.proc.stdin.close()
                out.update(self._read_line(60.0))
            except OSError as exc:
                out["error"] = f"{type(exc).__name__}: {exc}"
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        return out


def _plain(v):
    """A small numpy array as a tuple of floats (cheap to pickle); anything else as it is."""
    return tuple(v.tolist()) if isinstance(v, np.ndarray) else v


# ---------------------------------------------------------------------- the child


def _read_item(stream):
    head = stream.read(_LEN.size)
    if len(head) < _LEN.size:
        return None
    (n,) = _LEN.unpack(head)
    return pickle.loads(stream.read(n))


class _Region:
    def __init__(self, p):
        self.p_tip_adjusted_world = p


class _Control:
    def __init__(self, fallback):
        self.fallback = fallback


class _State:
    def __init__(self, value):
        self.value = value


class _Safety:
    def __init__(self, state):
        self.state = _State(state)


def _open(config: dict):
    """The child's LiveWatch from the parent's configuration."""
    from trocar.bench._live_watch import LiveWatch
    from trocar.io.igtl import open_scene_publisher

    pub = open_scene_publisher(publish=config["publish"], scene_serve=config["scene_serve"])
    view = None
    if config["foxglove"] is not None or config["mcap_path"] is not None:
        from trocar.io.mcap import LiveView

        view = LiveView(
            config["foxglove"],
            config["columns"],
            scene=config["scene"],
            mcap_path=config["mcap_path"],
            metadata={"trocar.run": {"command": "trocar live", "source": "the run, as it ran"}},
        )
    watch = LiveWatch(pub, view, lambda text: print(text, file=sys.stderr, flush=True))
    watch.warm_up()
    addresses = {"publish": None if pub is None else pub.addresses, "foxglove": None if view is None else view.address}
    return watch, addresses


def _dispatch(watch, item) -> None:
    from trocar.geometry import Plane

    if item[0] == "u":
        _, t, row, p_tip, tip_dir, p_des, p_wrist, wrist_dir, wall, state, fallback = item
        plane = None if wall is None else Plane(wall[0], wall[1])
        watch.update(
            t, row, p_tip, tip_dir, p_wrist, wrist_dir, _Region(p_des), _Control(fallback), _Safety(state), plane
        )
    elif item[0] == "s":
        _, t, pts, pair, cal = item
        watch.surface_dict(t, pts, pair, cal)


def main() -> int:
    """Serve the parent's watchers until it says ``close`` (or its pipe ends); the counts as a JSON line."""
    stdin, out = sys.stdin.buffer, sys.stdout
    first = _read_item(stdin)
    try:
        watch, addresses = _open(first[1])
    except ValidationError as exc:
        print(json.dumps({"error": str(exc), "kind": "validation"}), file=out, flush=True)
        return 2
    except Exception as exc:  # noqa: BLE001 - said to the parent in one line
        print(json.dumps({"error": f"{type(exc).__name__}: {exc}"}), file=out, flush=True)
        return 1
    print(json.dumps({"ok": True, "addresses": addresses}), file=out, flush=True)
    while True:
        item = _read_item(stdin)
        if item is None or item[0] == "close":
            break
        _dispatch(watch, item)
    stats = watch.close()
    print(json.dumps(stats, default=str), file=out, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
