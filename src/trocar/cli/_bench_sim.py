"""``trocar bench-sim --serve [HOST:]PORT``: the simulated flexion bench as a real-time process on one OpenIGTLink port.

Devices and units: :class:`trocar.bench.BenchSim` and ``docs/live.md`` ("Simulated bench").
"""

from __future__ import annotations

import math
import shlex
import sys
from pathlib import Path

import typer

from trocar.cli._common import OUT_OPTION_HELP, say
from trocar.errors import ValidationError

#: bench-sim's stages (:class:`~trocar.runner.RunStages`): warm before it listens, then it serves at once.
_STAGES = ("warming", "serving", "stopping")


#: ``--scenario``'s choices (flexion: Beasley & Howe's bench, the default).
SCENARIOS = ("flexion", "haptic", "cooperative")


def bench_sim(
    scenario: str = typer.Option(
        "flexion",
        "--scenario",
        help="Which bench: flexion (rod, port, EM tracker, PD wrist), haptic (the 5-DOF haptic interface with a hand "
        "on its tip: measured_js out, servo_jf in at 1 kHz) or cooperative (an admittance arm with a handle sensor).",
    ),
    task: str = typer.Option(
        "alignment",
        "--task",
        help="With --scenario cooperative: the synthetic operator's task, surface_following, alignment or targeting.",
    ),
    serve: str = typer.Option(
        "18944", "--serve", help="Listen on [HOST:]PORT (host 127.0.0.1 unless given; port 0 picks a free one)."
    ),
    surface: str = typer.Option(
        "static",
        "--surface",
        help="Tissue surface: static, or breathing (moving silicone; the endoscope's stereo frames streamed at 30 Hz).",
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the sensor noise and the subject's path."),
    duration: float | None = typer.Option(
        None, "--duration", help="Stop after this many seconds (default: until Ctrl-C or SIGTERM)."
    ),
    subject: int = typer.Option(
        0, "--subject", help="Synthetic subject (traits from the flexion study's population, seed 0)."
    ),
    sensor_model: str = typer.Option(
        "realistic", "--sensor-model", help="EM tracker model: realistic (static errors + noise) or ideal (noise only)."
    ),
    drop_tip: list[str] | None = typer.Option(
        None, "--drop-tip", help="Tip tracker dropout START:END (s, repeatable)."
    ),
    drop_wrist: list[str] | None = typer.Option(
        None, "--drop-wrist", help="WristToTracker (measured_cp) dropout START:END (s, repeatable)."
    ),
    drop_style: str = typer.Option(
        "status",
        "--drop-style",
        help="During a dropout: status (sent with TransformStatus MISSING, as PLUS) or silent (not sent).",
    ),
    no_master: bool = typer.Option(
        False, "--no-master", help="Do not stream StylusTipToTracker (a real master drives the controller)."
    ),
    rt: bool = typer.Option(
        True, "--rt/--no-rt", help="SCHED_FIFO (priority 50), mlockall and gc.freeze where the OS permits."
    ),
    cpu: int | None = typer.Option(None, "--cpu", help="Pin the loop to this CPU."),
    allow: list[str] | None = typer.Option(
        None, "--allow", help="Peer address or network allowed to connect (repeatable) [default: any]."
    ),
    out: Path | None = typer.Option(None, "--out", help=OUT_OPTION_HELP + " Optional: the run's timing and counts."),
    foxglove: str | None = typer.Option(
        None,
        "--foxglove",
        help="Also serve the bench's truth live to Foxglove / Lichtblick on [HOST:]PORT (WebSocket, read-only; host "
        "127.0.0.1 unless given; port 0 picks a free one; the channels of docs/viewing.md; the mcap extra).",
    ),
) -> None:
    """Serve a simulated bench over OpenIGTLink: the flexion bench (rod, port, silicone, EM tracker, PD wrist, a
    synthetic master; the default), the haptic device or the cooperative arm (--scenario)."""

    from trocar.bench import DROP_STYLES, SENSOR_MODELS, SURFACES, BenchSimOptions, parse_window
    from trocar.geometry import check_choice
    from trocar.io.igtl import IgtlServer, parse_serve

    check_choice(scenario, "--scenario", SCENARIOS)
    host, port = parse_serve(serve)
    if scenario != "flexion":
        flexion_only = {
            "--surface": surface != "static",
            "--subject": subject != 0,
            "--sensor-model": sensor_model != "realistic",
            "--drop-tip": bool(drop_tip),
            "--drop-wrist": bool(drop_wrist),
            "--drop-style": drop_style != "status",
            "--no-master": no_master,
            "--foxglove": foxglove is not None,
        }
        given = [name for name, on in flexion_only.items() if on]
        if given:
            raise ValidationError(
                f"Expected {', '.join(given)} only with --scenario flexion, got --scenario {scenario}"
            )
        _check_duration(duration)
        if seed < 0:
            raise ValidationError(f"Expected --seed an integer >= 0, got {seed}")
        if scenario == "haptic" and task != "alignment":
            raise ValidationError("Expected --task only with --scenario cooperative, got --scenario haptic")
        _serve_scenario(scenario, (host, port), allow, out, seed, duration, rt, cpu, task)
        return
    if foxglove is not None:  # a bad address or a missing extra: one line, exit 2, before anything listens
        from trocar.io.mcap import parse_view_address, require_mcap_extra

        parse_view_address(foxglove)
        require_mcap_extra("foxglove", "trocar bench-sim --foxglove")
    check_choice(surface, "--surface", SURFACES)
    check_choice(sensor_model, "--sensor-model", SENSOR_MODELS)
    check_choice(drop_style, "--drop-style", DROP_STYLES)
    _check_duration(duration)
    for name, v in (("--seed", seed), ("--subject", subject)):
        if v < 0:
            raise ValidationError(f"Expected {name} an integer >= 0, got {v}")
    options = BenchSimOptions(
        surface=surface,
        seed=seed,
        subject=subject,
        sensor_model=sensor_model,
        drop_tip=tuple(parse_window(w, "--drop-tip") for w in drop_tip or ()),
        drop_wrist=tuple(parse_window(w, "--drop-wrist") for w in drop_wrist or ()),
        drop_style=drop_style,
        master=not no_master,
    )
    rt_kw = dict(sched_fifo_priority=50, mlockall=True, gc_freeze=True) if rt else {}
    run = None
    if out is not None:
        from trocar.runner import RunDirectory

        config = {
            "serve": f"{host}:{port}",
            "surface": surface,
            "duration_s": duration,
            "subject": subject,
            "sensor_model": sensor_model,
            "drop_tip": [list(w) for w in options.drop_tip],
            "drop_wrist": [list(w) for w in options.drop_wrist],
            "drop_style": drop_style,
            "master": not no_master,
            "rt": rt,
            "cpu": cpu,
            "foxglove": foxglove,
        }
        run = RunDirectory(out, command=shlex.join(["trocar", *sys.argv[1:]]), config=config, seed=seed)
    server = IgtlServer(host, port, allow=allow, listen=False)
    summary = _serve(server, options, run, duration, foxglove=foxglove, cpu=cpu, **rt_kw)
    t = summary["timing"]
    c = summary["counts"]
    if run is not None:
        run.write_summary({k: v for k, v in summary.items() if k != "timing"})
        run.finish("ok", timing=t)
    applied = ",".join(k for k, v in t["rt_options"].items() if v.get("applied")) or "none"
    p99 = t["lateness_p99_ms"]
    typer.echo(
        f"bench-sim: stopped ({summary['ended']}) after {summary['t_s']:.2f} s: "
        f"{c['tracker_updates']} tracker updates, "
        f"{c['servo_accepted']} servo_cp accepted, {c['servo_refused']} refused, "
        f"{c.get('servo_unauthorised', 0)} from a client without command authority, control held by "
        f"{', '.join(str(h.get('holder')) for h in summary['authority']['holders']) or 'nobody'}, "
        f"{summary['igtl'].get('accepted', 0)} messages in, "
        f"lateness p99 {'-' if p99 is None else f'{p99:.3f}'} ms, {t['overruns']} overruns, rt: {applied}"
        + _view_line(summary.get("foxglove"))
    )


def _check_duration(duration: float | None) -> None:
    if duration is not None and not (duration > 0 and math.isfinite(duration)):
        raise ValidationError(f"Expected --duration > 0 s, got {duration}")


def _serve_scenario(
    scenario: str, address, allow, out: Path | None, seed: int, duration, rt: bool, cpu, task: str = "alignment"
) -> None:
    """``--scenario haptic`` or ``cooperative``: the library's entry point serves it; the run directory (``--out``:
    the bench's timing and counts) and the closing line here."""
    from trocar.runner import RunDirectory, RunStages

    host, port = address
    config = {"scenario": scenario, "serve": f"{host}:{port}", "duration_s": duration, "rt": rt, "cpu": cpu}
    if scenario == "cooperative":
        config["task"] = task
    run = None
    if out is not None:
        run = RunDirectory(out, command=shlex.join(["trocar", *sys.argv[1:]]), config=config, seed=seed)
    try:
        if scenario == "haptic":
            from trocar.bench import HapticBenchOptions, serve_haptic_bench
            from trocar.io.igtl import IgtlServer

            rt_kw = dict(sched_fifo_priority=50, mlockall=True, gc_freeze=True) if rt else {}
            summary = serve_haptic_bench(
                IgtlServer(host, port, allow=allow, listen=False),
                HapticBenchOptions(seed=seed),
                math.inf if duration is None else duration,
                RunStages(run, say, prefix="bench-sim", names=_STAGES),
                cpu=cpu,
                on_listening=_say_listening,
                **rt_kw,
            )
        else:
            summary = _serve_cooperative(f"{host}:{port}", host, seed, duration, rt, task)
    except BaseException as exc:
        if run is not None:
            run.finish("failed", error=f"{type(exc).__name__}: {exc}")
        raise
    t = summary.get("timing") or {}
    if run is not None:
        run.write_summary({k: v for k, v in summary.items() if k != "timing"})
        run.finish("ok", timing=t)
    applied = ",".join(k for k, v in (t.get("rt_options") or {}).items() if v.get("applied")) or "none"
    p99 = t.get("lateness_p99_ms")
    counts = ", ".join(f"{v} {k}" for k, v in (summary.get("counts") or {}).items())
    typer.echo(
        f"bench-sim ({scenario}): stopped ({summary.get('ended')}) after {summary.get('t_s', 0.0):.2f} s: {counts}; "
        f"lateness p99 {'-' if p99 is None else f'{p99:.3f}'} ms, {t.get('overruns')} overruns, rt: {applied}"
    )


def _serve_cooperative(serve: str, host: str, seed: int, duration, rt: bool, task: str) -> dict:
    """The cooperative bench (``trocar.bench.serve_cooperative_bench``, helper R's), imported when asked for; its
    port on stdout once it listens (what ``trocar live --bench-sim`` waits for)."""
    try:
        from trocar.bench import serve_cooperative_bench
    except ImportError:
        raise ValidationError("Expected --scenario flexion or haptic: the cooperative bench is not built yet") from None

    return serve_cooperative_bench(
        serve,
        task=task,
        seed=seed,
        duration_s=duration,
        rt=rt,
        on_listening=lambda port: _say_listening(f"{host}:{port}"),
    )


def _say_listening(address: str) -> None:
    """The one stdout line a parent (``trocar live --bench-sim``) waits for."""
    typer.echo(f"bench-sim: serving on {address}")
    sys.stdout.flush()


def _view_line(stats: dict | None) -> str:
    """The live view's part of the closing line (empty without ``--foxglove``)."""
    if stats is None:
        return ""
    return f", foxglove {stats['address']}: {stats['logged']} items served, {stats['dropped']} dropped"


def _serve(server, options, run, duration: float | None, foxglove: str | None = None, **executor_kwargs) -> dict:
    """Warm the bench with ``server`` bound but not listening (a client that comes early is refused and retries,
    instead of connecting to a bench that does not stream yet), apply the real-time options, listen, serve until
    the duration or a signal; the stages in ``run``'s manifest and on stderr. Returns the bench's summary. With
    ``foxglove`` (``[HOST:]PORT``), the truth is also served live (:class:`~trocar.io.mcap.LiveView`)."""
    from trocar.bench import BenchSim
    from trocar.runner import RunStages

    stages = RunStages(run, say, prefix="bench-sim", names=_STAGES)
    bench = view = None
    try:
        stages.enter("warming", f"port {server.address} reserved")
        with stages.noting("compiling the bench's kernels, first run only"):
            bench = BenchSim(server, options, **executor_kwargs)
        if foxglove is not None:
            view = _start_view(bench, foxglove)
            stages.note(f"foxglove view on ws://{view.address}")
        opts = bench.executor.apply_realtime()  # mlockall stalls the process: before any client is served
        stages.note("real-time options applied: " + (",".join(k for k, v in opts.items() if v["applied"]) or "none"))
        server.listen()
        stages.enter("serving", server.address)
        typer.echo(f"bench-sim: serving on {server.address}", err=False)
        if view is not None:
            typer.echo(f"bench-sim: foxglove view on ws://{view.address}", err=False)
        sys.stdout.flush()
        summary = bench.run(math.inf if duration is None else duration)
        stages.enter("stopping", summary["ended"] or "")
    except BaseException as exc:
        if run is not None:
            run.finish("failed", error=f"{type(exc).__name__}: {exc}")
        raise
    finally:
        if bench is not None:
            bench.executor.release_realtime()
        server.close()
        if view is not None:
            view.close()
    if view is not None:
        summary["foxglove"] = view.stats()
    return summary


def _start_view(bench, foxglove: str):
    """The live Foxglove view of the bench's truth, attached to ``bench`` (its thread leaves SCHED_FIFO)."""
    from trocar.bench import BENCH_SIM_VIEW_COLUMNS
    from trocar.io.mcap import LiveView

    view = LiveView(foxglove, BENCH_SIM_VIEW_COLUMNS, name="trocar bench-sim")
    bench.attach_view(view)
    return view
