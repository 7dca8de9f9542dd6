"""``trocar igtl record | replay | repair | monitor``: OpenIGTLink streams to and from run directories.

Addresses, the same in every command: ``igtl://HOST:PORT`` connects to a server; ``--serve [HOST:]PORT``
listens (127.0.0.1 unless a host is given); ``--out DIR`` is a run directory.
"""

from __future__ import annotations

import json
import shlex
import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import typer

from trocar.cli._common import OUT_OPTION_HELP, print_table
from trocar.errors import ValidationError

igtl_app = typer.Typer(
    name="igtl",
    help="OpenIGTLink: record a stream, replay a recording, repair a cut one, monitor a stream.",
    no_args_is_help=True,
    add_completion=False,
    rich_markup_mode=None,  # help text verbatim: "trocar[mcap]", "[default: ...]" are text, not rich markup
)

_BACKLOG = 1024  # messages queued to one replay client before holding back
ADDRESS_HELP = "Server to connect to, igtl://HOST:PORT (PLUS, 3D Slicer in server mode, a replay)."


@contextmanager
def _until_interrupted():
    """A flag set by SIGINT / SIGTERM (Ctrl-C ends the loop cleanly, the handlers are restored after)."""
    stop = {"signal": None}

    def handler(signum, frame):
        stop["signal"] = signal.Signals(signum).name

    saved = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in saved.items():
            signal.signal(s, h)


def _check_duration(duration: float | None, name: str = "--duration") -> None:
    if duration is not None and not duration > 0:
        raise ValidationError(f"Expected {name} > 0 s, got {duration}")


@igtl_app.command("record")
def record(
    address: str = typer.Argument(..., help=ADDRESS_HELP),
    out: Path = typer.Option(..., "--out", help=OUT_OPTION_HELP + " The stream goes to DIR/recording.mcap."),
    duration: float | None = typer.Option(
        None, "--duration", help="Stop after this many seconds [default: until Ctrl-C]."
    ),
    max_body_mb: float = typer.Option(
        64.0, "--max-body-mb", help="Largest message body accepted (MiB); a larger one closes the connection."
    ),
) -> None:
    """Record every message of a stream, with its receive time, into DIR/recording.mcap (Ctrl-C ends it).

    The file is written out at least every 0.5 s (one MCAP chunk), so a killed recorder loses at most that much;
    'trocar igtl replay' reads such a cut file and 'trocar igtl repair DIR' completes it."""
    from trocar.io.igtl import IgtlClient, parse_connect
    from trocar.io.igtl._recording import RECORDING_NAME, McapRecorder, require_mcap
    from trocar.runner import RunDirectory

    host, port = parse_connect(address)
    _check_duration(duration)
    require_mcap("trocar igtl record")
    if not max_body_mb > 0:
        raise ValidationError(f"Expected --max-body-mb > 0, got {max_body_mb}")
    config = {"address": f"igtl://{host}:{port}", "duration_s": duration, "max_body_mb": max_body_mb}
    _warm_up_codec()  # compile the CRC and decode kernels before connecting, so no message waits on the compiler
    run = RunDirectory(out, command=shlex.join(["trocar", *sys.argv[1:]]), config=config, seed=0)
    rec = McapRecorder(run.path / RECORDING_NAME)
    run.register_file(RECORDING_NAME)
    client = IgtlClient(
        host,
        port,
        allow_unknown=True,
        rigid_atol=None,
        on_frame=rec,
        inbox_size=4096,
        max_body_bytes=int(max_body_mb * 1024 * 1024),
    )
    t0 = time.monotonic()
    ended = "duration"
    try:
        with _until_interrupted() as stop:
            typer.echo(f"recording igtl://{host}:{port} into {run.path / RECORDING_NAME} (Ctrl-C to stop)", err=True)
            while stop["signal"] is None and (duration is None or time.monotonic() - t0 < duration):
                client.pump(0.02)
                client.drain()
                rec.tick()  # the chunk closed and on disk at most 0.5 s after its first message
            if stop["signal"] is not None:
                ended = stop["signal"]
            _read_what_has_arrived(client)
    except BaseException as exc:
        rec.close()
        client.close()
        run.finish("failed", error=f"{type(exc).__name__}: {exc}")
        raise
    rec.close()
    stats = dict(client.stats)
    client.close()
    summary = {
        "messages": int(sum(rec.counts.values())),
        "by_device": dict(rec.counts),
        "ended_by": ended,
        "rejected": {k: v for k, v in stats.items() if k in ("crc", "header", "framing", "malformed", "unknown_type")},
        "connections": stats.get("connected", 0),
        "duration_s": round(time.monotonic() - t0, 3),
    }
    run.write_summary(summary)
    run.finish("ok", messages=summary["messages"])
    typer.echo(
        f"recorded {summary['messages']} messages from {len(rec.counts)} device streams "
        f"into {run.path / RECORDING_NAME} "
        f"(ended by {ended})"
    )


def _warm_up_codec() -> None:
    from trocar.io.igtl import Message, Transform, decode, encode

    decode(encode(Message("WarmUp", Transform(np.eye(4)), 0.0, {"TransformStatus": "OK"}, 2)))


def _read_what_has_arrived(client, settle_s: float = 0.05, limit_s: float = 2.0) -> None:
    """After the stop: read what already sits in the socket (received, not yet framed), until it stays quiet
    for ``settle_s`` or ``limit_s`` passed."""
    end = time.monotonic() + limit_s
    while time.monotonic() < end:
        frames = client.stats["frames"]
        client.pump(settle_s)
        client.drain()
        if client.stats["frames"] == frames:
            break


@igtl_app.command("replay")
def replay(
    directory: Path = typer.Argument(..., help="Run directory of 'trocar igtl record' (or its recording.mcap)."),
    serve: str = typer.Option("18944", "--serve", help="Listen on [HOST:]PORT (host 127.0.0.1 unless given)."),
    speed: float = typer.Option(1.0, "--speed", help="Pace factor: 2 replays twice as fast."),
    clients: int = typer.Option(
        0,
        "--clients",
        help="Exit after serving this many clients the whole recording [default: 0, until Ctrl-C].",
        show_default=False,
    ),
    allow: list[str] | None = typer.Option(
        None, "--allow", help="Peer address or network allowed to connect (repeatable) [default: any]."
    ),
) -> None:
    """Serve a recording to each client that connects, in order, at the recorded pace times --speed."""
    from trocar.io.igtl import IgtlServer, parse_serve
    from trocar.io.igtl._recording import ReplaySchedule

    host, port = parse_serve(serve)
    if not speed > 0:
        raise ValidationError(f"Expected --speed > 0, got {speed}")
    if clients < 0:
        raise ValidationError(f"Expected --clients >= 0, got {clients}")
    schedule = ReplaySchedule(_open_for_replay(directory), speed)
    state: dict = {}  # connection -> [next index, start time]

    def on_connect(conn):
        state[conn] = [0, time.monotonic()]

    server = IgtlServer(
        host,
        port,
        allow=allow,
        on_connect=on_connect,
        on_disconnect=lambda c: state.pop(c, None),
        out_queue=2 * _BACKLOG,
        receive=False,  # send-only: what clients send is checked and counted, never decoded or kept
    )
    typer.echo(f"serving {len(schedule)} messages on {server.address} at x{speed:g}", err=True)
    served = 0
    try:
        with _until_interrupted() as stop:
            while stop["signal"] is None and (clients == 0 or served < clients):
                now = time.monotonic()
                wait = 0.05
                for conn, st in list(state.items()):
                    # a client slower than the recording gets it late, never with gaps: hold back while its queue
                    # is long
                    while st[0] < len(schedule) and schedule.due_s(st[0]) <= now - st[1] and len(conn.out) < _BACKLOG:
                        server.send(schedule.messages[st[0]].raw, to=conn)
                        st[0] += 1
                    if st[0] < len(schedule):
                        wait = min(wait, schedule.due_s(st[0]) - (now - st[1]))
                    elif not conn.pending():
                        served += 1
                        state.pop(conn)
                        server.disconnect(conn, "recording served")
                server.pump(max(0.0, wait))
    finally:
        server.close()
    typer.echo(f"served the recording to {served} client(s)")


def _open_for_replay(directory: Path) -> list:
    """The recording's messages; a cut one (a killed recorder) with a one-line warning, its run marked crashed."""
    from trocar.io.igtl._recording import open_recording
    from trocar.runner import recover_run_directory

    got = open_recording(directory)
    if not got.complete:
        if Path(directory).is_dir():
            recover_run_directory(directory)  # its manifest still says running: the recorder died
        typer.echo(f"warning: {got.describe_cut()}; 'trocar igtl repair {directory}' writes a complete file", err=True)
    if not got.messages:
        why = f" ({got.cut_reason}: the recorder was killed before its first chunk)" if not got.complete else ""
        raise ValidationError(f"Expected messages in the recording {str(directory)!r}, got none{why}")
    return got.messages


@igtl_app.command("repair")
def repair(
    directory: Path = typer.Argument(..., help="Run directory of 'trocar igtl record' (or its recording.mcap)."),
) -> None:
    """Rewrite a recording cut by a killed recorder as a complete MCAP file (the cut original is kept beside it
    as recording.cut.mcap)."""
    from trocar.io.igtl._recording import RECORDING_NAME, open_recording, repair_recording
    from trocar.runner import RunDirectoryLock, read_json, write_json

    target = Path(directory)
    lock = RunDirectoryLock(target, command="trocar igtl repair") if target.is_dir() else None
    try:  # under the run directory's lock: a recorder still writing the file is refused, a dead one marked crashed
        got = open_recording(target)
        if got.complete:
            typer.echo(
                f"{got.path} is complete ({len(got.messages)} messages over {got.span_s:.1f} s): nothing to repair"
            )
            return
        path, kept, n = repair_recording(target)
        if lock is not None and (lock.path / "manifest.json").is_file():
            manifest = read_json(lock.path / "manifest.json")
            files = manifest.setdefault("files", [])
            for name in (RECORDING_NAME, kept.name):
                if name not in files:
                    files.append(name)
            manifest["repaired"] = {"file": RECORDING_NAME, "cut_original": kept.name, "messages": n}
            write_json(lock.path / "manifest.json", manifest)
    finally:
        if lock is not None:
            lock.release()
    typer.echo(
        f"repaired {path}: {n} messages over {got.span_s:.1f} s in a complete file ({got.cut_reason}); "
        f"the cut original is kept as {kept}"
    )


@igtl_app.command("monitor")
def monitor(
    address: str = typer.Argument(..., help=ADDRESS_HELP),
    interval: float = typer.Option(1.0, "--interval", help="Seconds between tables (and the rate window)."),
    duration: float | None = typer.Option(
        None, "--duration", help="Stop after this many seconds [default: until Ctrl-C]."
    ),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON line per interval instead of a table."),
) -> None:
    """List the devices of a live stream: types, counts, rates, last sender timestamps, rejections."""
    from trocar.io.igtl import IgtlClient, parse_connect
    from trocar.io.igtl._recording import StreamMonitor

    host, port = parse_connect(address)
    _check_duration(duration)
    mon = StreamMonitor(interval)

    def tap(raw, header, rx_ns, peer):
        mon.add(header.device_name, header.type_name, header.timestamp_s, rx_ns)

    client = IgtlClient(host, port, allow_unknown=True, rigid_atol=None, on_frame=tap, inbox_size=4096)
    t0 = time.monotonic()
    next_print = t0 + interval

    def show():
        rows = mon.rows(time.monotonic_ns())
        rejected = {
            k: v for k, v in client.stats.items() if k in ("crc", "header", "framing", "malformed", "unknown_type")
        }
        if json_out:
            typer.echo(
                json.dumps(
                    {
                        "t_s": round(time.monotonic() - t0, 3),
                        "connected": client.connected,
                        "devices": rows,
                        "rejected": rejected,
                    }
                )
            )
        else:
            print_table(
                f"igtl://{host}:{port} ({'connected' if client.connected else 'not connected'}; "
                f"rejected {rejected or 0})",
                ["device", "type", "count", "rate (Hz)", "last timestamp (s)"],
                [
                    [r["device"], r["type"], r["count"], f"{r['rate_hz']:.1f}", f"{r['last_timestamp_s']:.3f}"]
                    for r in rows
                ],
            )

    try:
        with _until_interrupted() as stop:
            while stop["signal"] is None and (duration is None or time.monotonic() - t0 < duration):
                client.pump(min(0.05, max(0.0, next_print - time.monotonic())))
                client.drain()
                if time.monotonic() >= next_print:
                    show()
                    next_print += interval
            show()
    finally:
        client.close()
