"""The ``trocar`` command line: thin; parses, calls the library, prints, exits.

Exit codes: 0 success, 1 the computation failed (one line says why), 2 bad arguments
(one line names the argument and the allowed values), a missing optional dependency (one line names
the extra to install) or an unusable or busy run directory (one line names the path, or the pid holding it).
"""

from __future__ import annotations

import sys

import typer

from trocar.errors import MissingExtraError, RunDirectoryError, TrocarError, ValidationError

app = typer.Typer(
    name="trocar",
    help="trocar: accurate, safe control of minimally invasive surgical instruments.",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help text verbatim: "trocar[mcap]", "[default: ...]" are text, not rich markup
)


def version_string() -> str:
    """``"trocar <version>"``: the installed distribution's version (``importlib.metadata``), else the package's
    ``__version__``, else ``unknown``."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("trocar")
    except PackageNotFoundError:
        import trocar

        v = getattr(trocar, "__version__", None) or "unknown"
    return f"trocar {v}"


def _print_version(value: bool) -> None:
    if value:
        typer.echo(version_string())
        raise typer.Exit(0)


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", is_eager=True, callback=_print_version, help="Print 'trocar <version>' and exit."
    ),
) -> None:
    """trocar: accurate, safe control of minimally invasive surgical instruments."""


from trocar.cli._demo import demo  # noqa: E402  (verbs register after the app exists)
from trocar.cli._home import home  # noqa: E402
from trocar.cli._reproduce import report, reproduce  # noqa: E402

app.command("demo")(demo)
app.command("reproduce")(reproduce)
app.command("report")(report)
app.command("home")(home)

from trocar.cli._bench_sim import bench_sim  # noqa: E402

app.command("bench-sim")(bench_sim)

from trocar.cli._live import live  # noqa: E402

app.command("live")(live)

from trocar.cli._export import export  # noqa: E402

app.command("export")(export)

from trocar.cli._igtl import igtl_app  # noqa: E402

app.add_typer(igtl_app, name="igtl")


def _is_usage_error(exc: BaseException) -> bool:
    """A click-style usage error (typer vendors click, so match by shape, not by class)."""
    return hasattr(exc, "format_message") and getattr(exc, "exit_code", None) == 2


def _error(message: str) -> None:
    first = " ".join(str(message).split())
    typer.echo(f"trocar: error: {first}", err=True)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``trocar`` script; returns the exit code (and exits with it when run as a script)."""
    command = typer.main.get_command(app)
    args = sys.argv[1:] if argv is None else list(argv)
    try:
        rv = command.main(args=args, prog_name="trocar", standalone_mode=False)
        code = rv if isinstance(rv, int) else 0
    except (ValidationError, MissingExtraError, RunDirectoryError) as exc:
        # bad arguments, a missing extra, an unusable or busy run directory: the user's to fix
        _error(str(exc))
        code = 2
    except TrocarError as exc:
        _error(str(exc))
        code = 1
    except KeyboardInterrupt:
        _error("interrupted")
        code = 130
    except Exception as exc:
        if _is_usage_error(exc):
            ctx = getattr(exc, "ctx", None)
            path = getattr(ctx, "command_path", "trocar") if ctx is not None else "trocar"
            param = getattr(exc, "param", None)
            message = exc.format_message()
            opts = getattr(param, "opts", None) or []
            if opts and not any(o in message for o in opts):
                message = f"{opts[0]}: {message}"
            if message.strip():
                _error(f"{message} (see '{path} --help')")
            code = 2
        elif type(exc).__name__ == "Abort":
            _error("aborted")
            code = 130
        else:
            raise
    if argv is None:
        sys.exit(code)
    return code


__all__ = ["app", "main", "version_string"]
