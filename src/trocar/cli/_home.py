"""``trocar home``: sensorless homing on an MX-106, on the emulator, or the analysis of any recorded sweep log."""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path

import typer

from trocar.cli._home_log import LOG_COLUMNS, read_any_log
from trocar.errors import ValidationError

_SHEATHS = ("straight", "half-sine", "sine")  # == trocar.instruments.tendon.SHEATH_SHAPES (tested)
_CONTACTS = (52.7, 53.3, 53.9)  # == trocar.sim.homing.bench.CONTACT_ANGLES_DEG (tested)
_METHODS = ("baseline", "improved")
_UNITS = ("raw", "si")  # == trocar.calibration.homing.UNITS (tested)
_CURRENT_SIGNS = ("auto", "+1", "-1", "1")
_LOG_COLUMNS = LOG_COLUMNS  # == homing_run.LOG_HEADER (tested)
LOG_NAME = "homing_log.csv"
LOG_FIGURE = "log_analysis"
AGREEMENT_DEG = 0.1  # the log analyser and the replay of trocar's own (improved) logs must agree within this


def _print_result(res, json_out: bool, extra: str = "") -> None:
    cp, cm = res.contact_deg
    if json_out:
        typer.echo(
            json.dumps(
                {"home_deg": round(res.home_deg, 4), "contact_deg": [round(cp, 4), round(cm, 4)], "method": res.method}
            )
        )
    else:
        typer.echo(
            f"home {res.home_deg:.3f} deg (walls at {cp:.3f} and {cm:.3f} deg), method {res.method}, "
            f"{res.duration_s:.1f} s, spread {math.degrees(res.spread_rad):.3f} deg{extra}"
        )


def home(
    port: str | None = typer.Option(None, "--port", help="Serial port of the MX-106 bus, e.g. /dev/ttyUSB0."),
    dxl_id: int = typer.Option(1, "--id", help="Dynamixel id of the servo (0-252)."),
    baud: int = typer.Option(1_000_000, "--baud", help="Bus baud rate."),
    method: str | None = typer.Option(
        None,
        "--method",
        help="Homing method: baseline (the report's) or improved [default: improved; with --log, the method that "
        "recorded it].",
    ),
    emulate: bool = typer.Option(False, "--emulate", help="Home the emulated MX-106 test bed over a pseudo-terminal."),
    sheath: str = typer.Option("straight", "--sheath", help="Emulated sheath shape: straight, half-sine or sine."),
    contact: float = typer.Option(53.3, "--contact", help="Emulated contact angle (deg): 52.7, 53.3 or 53.9."),
    log: Path | None = typer.Option(
        None,
        "--log",
        help="Analyse a recorded CSV sweep log (any procedure; trocar's own logs are also replayed) instead of moving "
        "a servo.",
    ),
    json_out: bool = typer.Option(
        False,
        "--json",
        help='Print {"home_deg", "contact_deg", "method"} as JSON (with --log also the uncertainty and the replay).',
    ),
    out: Path = typer.Option(
        Path("runs/home"), "--out", help="Run directory: manifest.json, summary.json and the CSV log (homing_log.csv)."
    ),
    seed: int = typer.Option(0, "--seed", help="Seed of the emulated test bed (start position, noise)."),
    goal_current: float | None = typer.Option(
        None,
        "--goal-current",
        help="Goal Current cap and contact current I_c (A); default 1.2 on "
        "hardware, the report's value of the sheath when emulated.",
    ),
    columns: str | None = typer.Option(
        None,
        "--columns",
        help="With --log: map the log's column names, e.g. "
        "time_s=t,present_position=pos,present_current=cur,goal_position=goal.",
    ),
    units: str = typer.Option(
        "raw", "--units", help="With --log: raw (register ticks and 3.36 mA units) or si (degrees and amperes)."
    ),
    sample_period: float | None = typer.Option(
        None, "--sample-period", help="With --log: sample period (s) of a log without time_s."
    ),
    current_sign: str = typer.Option(
        "auto", "--current-sign", help="With --log: sign of the current that drives toward + positions: auto, +1 or -1."
    ),
    no_load_current: float = typer.Option(
        0.4,
        "--no-load-current",
        help="With --log: the motor's no-load current I0 (A) for the lag correction (Yi 4.2.4); 0 disables it.",
    ),
    spread_tolerance: float = typer.Option(
        1.0, "--spread-tolerance", help="With --log: largest spread (deg) of the contacts on one wall."
    ),
    wait: bool = typer.Option(
        False, "--wait", help="If another process is writing --out, wait for it instead of refusing."
    ),
    status: bool | None = typer.Option(
        None,
        "--status/--no-status",
        help="With --port or --emulate: a status line (stderr) at each stage of the run "
        "[default: when stderr is a terminal].",
    ),
) -> None:
    """Find the home position from motor current: sweep to both channel walls, take the midpoint."""
    if method is not None and method not in _METHODS:
        raise typer.BadParameter(f"expected one of {', '.join(_METHODS)}, got {method!r}", param_hint="--method")
    modes = [m for m, on in (("--port", port is not None), ("--emulate", emulate), ("--log", log is not None)) if on]
    if len(modes) != 1:
        raise ValidationError(f"Expected exactly one of --port, --emulate, --log, got {', '.join(modes) or 'none'}")
    if sheath not in _SHEATHS:
        raise typer.BadParameter(f"expected one of {', '.join(_SHEATHS)}, got {sheath!r}", param_hint="--sheath")
    if not any(abs(contact - c) < 1e-9 for c in _CONTACTS):
        raise typer.BadParameter(
            f"expected one of {', '.join(map(str, _CONTACTS))}, got {contact}", param_hint="--contact"
        )
    if not 0 <= dxl_id <= 252:
        raise typer.BadParameter(f"expected an id in 0-252, got {dxl_id}", param_hint="--id")
    if goal_current is not None and not (0.0 < goal_current < 2.0):
        raise typer.BadParameter(
            f"expected a current in (0, 2.0) A (the 2.0 A safety limit), got {goal_current}",
            param_hint="--goal-current",
        )
    if units not in _UNITS:
        raise typer.BadParameter(f"expected one of {', '.join(_UNITS)}, got {units!r}", param_hint="--units")
    if current_sign not in _CURRENT_SIGNS:
        raise typer.BadParameter(
            f"expected one of {', '.join(_CURRENT_SIGNS)}, got {current_sign!r}", param_hint="--current-sign"
        )
    if sample_period is not None and not (math.isfinite(sample_period) and 0.0 < sample_period <= 1.0):
        raise typer.BadParameter(f"expected a period in (0, 1] s, got {sample_period}", param_hint="--sample-period")
    if not (math.isfinite(no_load_current) and 0.0 <= no_load_current < 2.0):
        raise typer.BadParameter(
            f"expected a current in [0, 2.0) A, got {no_load_current}", param_hint="--no-load-current"
        )
    if not (math.isfinite(spread_tolerance) and 0.0 < spread_tolerance <= 90.0):
        raise typer.BadParameter(
            f"expected an angle in (0, 90] deg, got {spread_tolerance}", param_hint="--spread-tolerance"
        )
    column_map = _parse_columns(columns)
    log_opts = {
        "column_map": column_map,
        "units": units,
        "sample_period": sample_period,
        "current_sign": None if current_sign == "auto" else int(current_sign),
        "no_load_current": no_load_current or None,
        "spread_tolerance": spread_tolerance,
    }

    config = {
        "mode": modes[0].lstrip("-"),
        "port": port,
        "id": dxl_id,
        "baud": baud,
        "method": method,
        "sheath": sheath if emulate else None,
        "contact_deg": contact if emulate else None,
        "log": str(log) if log else None,
        "goal_current_a": goal_current,
        **(
            {
                "columns": column_map,
                "units": units,
                "sample_period_s": sample_period,
                "current_sign": current_sign,
                "no_load_current_a": no_load_current,
                "spread_tolerance_deg": spread_tolerance,
            }
            if log
            else {}
        ),
    }

    def body(rundir) -> None:
        if log is not None:
            _home_log(rundir, log, method, goal_current, json_out, **log_opts)
        else:
            _home(
                rundir, method, goal_current, emulate, sheath, contact, seed, dxl_id, baud, port, out, json_out, status
            )

    _in_run_directory(out, config, seed, wait, servo=log is None, body=body)


def _in_run_directory(out, config: dict, seed: int, wait: bool, *, servo: bool, body) -> None:
    """``body(rundir)`` in a new run directory, which says how the run ended (an error propagates). For a servo
    run, SIGTERM/SIGHUP raise from before the directory is made, so one that arrives while the run starts
    (imports, the port) also ends with the directory saying failed, instead of killing the process."""
    import shlex
    import sys

    from trocar.runner import RunDirectory

    with _stop_signals() if servo else contextlib.nullcontext():
        rundir = RunDirectory(out, command=shlex.join(["trocar", *sys.argv[1:]]), config=config, seed=seed, wait=wait)
        try:
            body(rundir)
        except BaseException as exc:
            rundir.finish("failed", error=f"{type(exc).__name__}: {exc}")
            raise


def _stop_signals():
    from trocar.hardware.homing_run import raise_on_stop_signals

    return raise_on_stop_signals()


def _home(rundir, method, goal_current, emulate, sheath, contact, seed, dxl_id, baud, port, out, json_out, status):
    """A servo run (``--port`` or ``--emulate``) in the stages of :mod:`trocar.cli._home_servo`."""
    import sys

    import numpy as np

    from trocar._optional import require
    from trocar.calibration.homing import HomingConfig
    from trocar.cli._home_servo import HOME_STAGES, home_servo
    from trocar.hardware.driver import MX106Driver
    from trocar.runner import RunStages

    require("dynamixel_sdk", "Dynamixel servos")  # the extra's one line before warming, not after it
    if status is None:
        status = sys.stderr.isatty()
    say = (lambda line: typer.echo(line, err=True)) if status else None
    stages = RunStages(rundir, say, prefix="home", names=HOME_STAGES)
    method = method or "improved"
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / LOG_NAME
    where = f"MX-106 id {dxl_id} on {port} at {baud} baud"
    extra, note = {}, f", log {log_path}"
    if emulate:
        from trocar.hardware.emulator import MX106Emulator
        from trocar.sim.homing.bench import REPORT_CONTACT_CURRENT_A, TendonBench, setup_seeded

        rng = np.random.default_rng(seed)
        cfg = setup_seeded(sheath, contact, seed)
        i_c = goal_current or REPORT_CONTACT_CURRENT_A[sheath]
        hc = HomingConfig(method=method, contact_current_a=i_c)
        bench = TendonBench.at_start(cfg, float(rng.uniform(-0.8, 0.8) * contact))
        where = f"emulated MX-106 id {dxl_id} ({sheath} sheath) over a pseudo-terminal at {baud} baud"

        @contextlib.contextmanager
        def bus():
            with MX106Emulator(bench, dxl_id=dxl_id, step_s=hc.sample_period_s, rng=rng) as emu:
                with MX106Driver(emu.port_name, dxl_id=dxl_id, baudrate=baud) as drv:
                    yield drv

        run = home_servo(stages, bus, hc, log_path=log_path, pace=False, warm_sheath=sheath, where=where)
        err = run.result.home_deg - cfg.home_motor_deg
        extra = {"true_home_deg": cfg.home_motor_deg, "error_deg": err}
        note = f"; true home {cfg.home_motor_deg:.3f} deg, error {err:+.3f} deg, log {log_path}"
    else:
        i_c = goal_current or 1.2
        hc = HomingConfig(method=method, contact_current_a=i_c)

        def bus():
            return MX106Driver(port, dxl_id=dxl_id, baudrate=baud)

        run = home_servo(stages, bus, hc, log_path=log_path, pace=True, warm_sheath="straight", where=where)
    res = run.result
    rundir.register_file(LOG_NAME)
    rundir.write_summary(
        {
            "home_deg": res.home_deg,
            "contact_deg": list(res.contact_deg),
            "method": res.method,
            "contact_current_a": i_c,
            "spread_deg": math.degrees(res.spread_rad),
            "duration_s": res.duration_s,
            "stage_durations_s": stages.durations_s(),
            **extra,
            **({} if run.timing is None else {"timing": run.timing}),  # on the wall clock: lateness, skipped instants
        }
    )
    rundir.finish()
    _print_result(res, json_out, extra=note)


def _parse_columns(text: str | None) -> dict[str, str]:
    """``--columns time_s=t,present_position=pos`` -> {"time_s": "t", "present_position": "pos"}."""
    if not text:
        return {}
    out = {}
    for part in text.split(","):
        key, sep, name = part.partition("=")
        key, name = key.strip(), name.strip()
        if not sep or not name or key not in _LOG_COLUMNS:
            raise ValidationError(
                f"Expected --columns as KEY=NAME pairs with KEY in {', '.join(_LOG_COLUMNS)}, got {part!r}"
            )
        if key in out:
            raise ValidationError(f"Expected each --columns key once, got {key!r} twice")
        out[key] = name
    return out


def _print_log_analysis(res, replay_res, replay_note: str, json_out: bool, log: Path, figure_path) -> None:
    replay_d = None
    if replay_res is not None:
        replay_d = {
            "home_deg": round(replay_res.home_deg, 4),
            "method": replay_res.method,
            "difference_deg": round(res.home_deg - replay_res.home_deg, 4),
        }
    if json_out:
        typer.echo(
            json.dumps(
                {
                    "home_deg": round(res.home_deg, 4),
                    "home_sd_deg": round(res.home_sd_deg, 4),
                    "home_uncertainty_deg": round(res.home_uncertainty_deg, 4),
                    "contact_deg": [round(w, 4) for w in res.walls_deg],
                    "method": "log-analysis",
                    "replay": replay_d,
                }
            )
        )
        return
    typer.echo(
        f"{'sweep':>5} {'wall':>4} {'onset deg':>10} {'+-':>6} {'contact deg':>11} {'baseline A':>10} "
        f"{'slope A/deg':>11} {'rise A/deg':>10} {'resid A':>8} {'free':>5} {'rise':>5} {'deg/s':>6}"
    )
    for c in res.contacts:
        typer.echo(
            f"{c.sweep:>5} {'+' if c.direction > 0 else '-':>4} {c.onset_deg:>10.3f} {c.onset_sd_deg:>6.3f} "
            f"{c.contact_deg:>11.3f} {c.baseline_level_a:>10.3f} {c.baseline_slope_a_per_deg:>11.5f} "
            f"{c.rise_slope_a_per_deg:>10.4f} {c.residual_a:>8.4f} {c.free_samples:>5} {c.rise_samples:>5} "
            f"{c.speed_deg_s:>6.1f}"
        )
    typer.echo(
        f"walls {res.walls_deg[0]:.3f} +- {res.walls_sd_deg[0]:.3f} and {res.walls_deg[1]:.3f} +- "
        f"{res.walls_sd_deg[1]:.3f} deg; {res.lag_note}"
    )
    typer.echo(
        f"home {res.home_deg:.3f} deg +- {res.home_uncertainty_deg:.3f} deg (k = {res.coverage_factor:g}; "
        f"standard uncertainty {res.home_sd_deg:.3f} deg), {len(res.contacts)} contacts in "
        f"{len(res.sweeps)} sweeps, analysed from {log}; figure {figure_path}"
    )
    typer.echo(("identified: " if res.identified else "NOT IDENTIFIED: ") + res.identified_note)
    if replay_res is not None:
        diff = res.home_deg - replay_res.home_deg
        if replay_res.method == "improved":
            verdict = (
                f"within {AGREEMENT_DEG} deg"
                if abs(diff) <= AGREEMENT_DEG
                else f"more than the {AGREEMENT_DEG} deg the two agree within on trocar's own logs"
            )
        else:
            verdict = "the baseline is the report's threshold method, biased by design"
        typer.echo(
            f"replay of trocar's state machine ({replay_res.method}): home {replay_res.home_deg:.3f} deg, "
            f"difference {diff:+.3f} deg ({verdict})"
        )
    else:
        typer.echo(f"replay: {replay_note}")


def _home_log(
    rundir,
    log,
    method,
    goal_current,
    json_out,
    *,
    column_map,
    units,
    sample_period,
    current_sign,
    no_load_current,
    spread_tolerance,
) -> None:
    """``--log``: the procedure-independent analyser on any log; the state-machine replay too where it applies."""
    from trocar.calibration.homing import HomingConfig, HomingError, HomingSample, analyse_log, replay
    from trocar.devices import dynamixel as dx
    from trocar.studies.homing import log_analysis_figure, log_plot_data

    cols = read_any_log(log, column_map)
    if cols["time_s"] is None and sample_period is None:
        raise ValidationError(f"Expected --sample-period (the log {log} has no time_s column), got none")
    res = analyse_log(
        {
            "time_s": cols["time_s"],
            "position": cols["present_position"],
            "current": cols["present_current"],
            "goal_position": cols["goal_position"],
        },
        units=units,
        sample_period_s=sample_period,
        current_sign=current_sign,
        no_load_current_a=no_load_current,
        spread_tolerance_deg=spread_tolerance,
    )
    # a log trocar's state machine wrote (its header, raw registers, timestamps): replay it too
    replay_res, replay_note = None, ""
    if cols["_header"] == _LOG_COLUMNS and units == "raw" and not column_map:
        recorded = {}
        summary_path = Path(log).parent / "summary.json"
        if summary_path.exists():
            try:
                recorded = json.loads(summary_path.read_text())
            except ValueError:
                recorded = {}
        m = method or recorded.get("method") or "improved"
        i_c = goal_current or recorded.get("contact_current_a") or 1.2
        try:
            samples = [
                HomingSample(float(t), dx.rad_from_ticks(dx.to_signed(int(p), 32)), dx.amps_from_current_raw(int(c)))
                for t, p, c in zip(cols["time_s"], cols["present_position"], cols["present_current"])
            ]
            replay_res, _ = replay(samples, HomingConfig(method=m, contact_current_a=i_c))
        except (HomingError, ValueError) as exc:
            replay_note = f"not a log of trocar's state machine ({type(exc).__name__}: {exc})"
    else:
        replay_note = "not attempted (not trocar's raw log format)"
    fig = log_analysis_figure(
        log_plot_data(res), title=f"{Path(log).name}: home {res.home_deg:.3f} +- {res.home_uncertainty_deg:.3f} deg"
    )
    fig_path = rundir.write_figure(LOG_FIGURE, fig)
    summary = {
        **res.to_dict(),
        "analysed_from": str(log),
        "method": "log-analysis",
        "contact_deg": list(res.walls_deg),
        "replay_home_deg": None if replay_res is None else replay_res.home_deg,
        "replay_method": None if replay_res is None else replay_res.method,
        "replay_difference_deg": None if replay_res is None else res.home_deg - replay_res.home_deg,
        "replay_agrees": None
        if replay_res is None or replay_res.method != "improved"
        else abs(res.home_deg - replay_res.home_deg) <= AGREEMENT_DEG,
        "replay_note": replay_note or None,
        "figure": str(fig_path),
    }
    rundir.write_summary(summary)
    rundir.finish()
    _print_log_analysis(res, replay_res, replay_note, json_out, log, fig_path)
