"""``trocar reproduce`` and ``trocar report``: paper reproductions through the study runner."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from trocar.cli._common import SEED_OPTION_HELP, print_table
from trocar.errors import ValidationError


def _parse_options(pairs: list[str], subjects: int | None) -> dict:
    options: dict = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValidationError(f"Expected --option KEY=VALUE, got {pair!r}")
        try:
            options[key] = json.loads(value)
        except json.JSONDecodeError:
            options[key] = value
    if subjects is not None:
        options["subjects"] = subjects
    return options


def _print_run(name: str, result) -> None:
    for table in (result.tables or [])[:1]:
        print_table(f"{name}: {table.title}", table.columns, [[_cell(v) for v in row] for row in table.rows])
    typer.echo(
        f"{name}: {result.total} trials ({result.failed} failed, {result.resumed} resumed); report: {result.report}"
    )


def _cell(v) -> str:
    if isinstance(v, float):
        return "n/a" if v != v else f"{v:.4g}"
    return "—" if v is None else str(v)


def reproduce(
    study: str = typer.Argument(
        None, help="Study name (see --list), 'all', or a module:attribute reference of your own Study."
    ),
    list_: bool = typer.Option(False, "--list", help="List the studies, one a line, and exit."),
    quick: bool = typer.Option(False, "--quick", help="Run the study's small grid (tests, a first look)."),
    seed: int = typer.Option(0, "--seed", min=0, help=SEED_OPTION_HELP),
    out: Path = typer.Option(
        None, "--out", help="Run directory (default runs/<study>); rerun with the same one to resume."
    ),
    workers: int = typer.Option(None, "--workers", min=1, help="Local worker processes (default: one per core)."),
    scheduler: str = typer.Option(None, "--scheduler", help="Run on a Dask cluster at this address (tcp://host:port)."),
    cluster: str = typer.Option(None, "--cluster", help="'local': start a Dask LocalCluster for the run."),
    in_process: bool = typer.Option(False, "--in-process", help="Run trials in this process (debugging)."),
    subjects: int = typer.Option(
        None, "--subjects", min=1, help="Number of synthetic subjects (studies that have them)."
    ),
    option: list[str] = typer.Option([], "--option", help="Study option KEY=VALUE (repeatable; VALUE parsed as JSON)."),
    no_progress: bool = typer.Option(
        False, "--no-progress", help="No progress (a bar on a terminal, else lines on stderr)."
    ),
    wait: bool = typer.Option(
        False, "--wait", help="If another process is writing --out, wait for it instead of refusing."
    ),
    traces: str = typer.Option(
        None,
        "--traces",
        help="Write per-tick traces (traces/<trial_id>.parquet) of these trials: all, first, none or a list like 0,3-5 "
        "(the study's trial order).",
    ),
    mcap: bool = typer.Option(
        False,
        "--mcap",
        help="Also write MCAP logs (mcap/<trial_id>.mcap) for Foxglove / Lichtblick; needs trocar[mcap].",
    ),
    mcap_trials: str = typer.Option(
        None, "--mcap-trials", help="With --mcap: which trials (all, first or a list like 0,3-5; default all)."
    ),
    mcap_compression: str = typer.Option(
        "zstd", "--mcap-compression", help="Chunk compression of the MCAP files: zstd, lz4 or none."
    ),
) -> int:
    """Reproduce a paper's experiment in simulation and write its run directory and report.html."""
    from trocar.runner import available_studies, get_study, run_study

    if list_:
        for name, ref in available_studies().items():
            st = get_study(ref)
            missing = _missing_extra(st)
            typer.echo(f"{name}\t{st.description}" + (f"\t[not installed: {missing}]" if missing else ""))
        return 0
    if study is None:
        raise ValidationError(
            f"Expected a study name, 'all' or --list; available studies: {', '.join(available_studies()) or '(none)'}"
        )
    if scheduler and cluster:
        raise ValidationError("Expected at most one of --scheduler and --cluster, got both")
    if cluster not in (None, "local"):
        raise ValidationError(f"Expected --cluster local, got {cluster!r}")
    if in_process and (scheduler or cluster):
        raise ValidationError("Expected --in-process without --scheduler/--cluster, got both")
    executor = "dask" if (scheduler or cluster) else ("inprocess" if in_process else "pool")
    progress = not no_progress  # a bar on a terminal, else a line every few seconds (runner._progress)
    options = _parse_options(option, subjects)

    names = list(available_studies()) if study == "all" else [study]
    if study != "all":
        get_study(study)  # a bad name fails here, before anything is written
    base = out if out is not None else Path("runs") / ("all" if study == "all" else study.replace(":", "_"))
    results = []
    skipped = []
    for name in names:
        st_opts = options
        if study == "all":  # options apply to the studies that declare them
            st = get_study(name)
            st_opts = {k: v for k, v in options.items() if k in st.options}
            missing = _missing_extra(st)
            if missing:  # the others still run; the exit code says that not all did
                typer.echo(f"trocar: {name}: skipped: {missing}", err=True)
                skipped.append(name)
                continue
        run_out = base / name if study == "all" else base
        traced = study != "all" or bool(get_study(name).trace_columns)  # with 'all': the studies that have traces
        result = run_study(
            name,
            run_out,
            quick=quick,
            seed=seed,
            options=st_opts,
            executor=executor,
            workers=workers,
            scheduler=scheduler,
            progress=progress,
            log=typer.echo,
            wait=wait,
            traces=traces if traced else None,
            mcap=mcap and traced,
            mcap_trials=mcap_trials if traced else None,
            mcap_compression=mcap_compression,
        )
        _print_run(name, result)
        results.append((name, result))
    if study == "all":
        _write_index(base, results, skipped)
        typer.echo(f"all studies done; index: {base / 'index.html'}")
    failed = [(name, r) for name, r in results if r.failed]
    for name, r in failed:
        what = f"all {r.total}" if r.failed == r.total else f"{r.failed} of {r.total}"
        first = " ".join(str(r.first_error or "unknown error").split())
        typer.echo(f"trocar: error: {name}: {what} trials failed; first error: {first} (see {r.report})", err=True)
    if failed:
        return 1
    return 2 if skipped else 0


def _missing_extra(st) -> str | None:
    """The one-line message for the first optional module the study needs and lacks, or None."""
    from trocar._optional import available, missing_extra

    for module in st.requires:
        if not available(module):
            return str(missing_extra(module))
    return None


def _write_index(base: Path, results, skipped: list[str]) -> None:
    from trocar.runner import get_study, write_index

    write_index(base, [name for name, _ in results], {name: _missing_extra(get_study(name)) for name in skipped})


def report(
    run_dir: Path = typer.Argument(..., help="A run directory written by 'trocar reproduce' or 'trocar live'."),
    wait: bool = typer.Option(
        False, "--wait", help="If another process is writing the directory, wait for it instead of refusing."
    ),
) -> None:
    """Rebuild report.html of a run directory from its stored files (no re-run): a study's summary.json and
    report from its records, a live run's report and figures from its manifest, summary and ticks."""
    from trocar.runner import RunDirectoryLock, is_live_run, read_json, rebuild_report, recover_run_directory

    manifest_path = Path(run_dir) / "manifest.json"
    if not manifest_path.is_file():
        raise ValidationError(f"Expected a run directory with manifest.json, got {str(run_dir)!r}")
    recover_run_directory(run_dir)  # a run whose holder died: marked crashed, its streamed table converted
    try:
        manifest = read_json(manifest_path)
    except ValueError as exc:
        raise ValidationError(f"Expected a readable manifest.json in {str(run_dir)!r}, got {exc}") from None
    if not isinstance(manifest, dict):
        manifest = {}
    if is_live_run(manifest):
        from trocar.runner import write_live_report

        with RunDirectoryLock(run_dir, wait=wait, command="trocar report"):
            path = write_live_report(run_dir)
    elif manifest.get("config", {}).get("reference"):
        path, _ = rebuild_report(run_dir, wait=wait)
    else:
        command = manifest.get("command") or "none"
        raise ValidationError(
            f"Expected a run directory of 'trocar reproduce' or 'trocar live', got {str(run_dir)!r} "
            f"(its manifest's command: {command!r})"
        )
    typer.echo(f"report: {path}")
