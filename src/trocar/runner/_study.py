"""The contract every study obeys.

A study is a set of independent trials over a named parameter grid. It declares

- ``grid(quick, **options) -> {axis: values}``: the named axes; the trials are their
  Cartesian product, in the declared order. ``quick=True`` gives the small grid used by
  tests and the README's main job.
- ``trial(params, rng) -> record``: one trial. ``params`` maps each axis name to one value
  (plus the study's options); ``rng`` is a ``numpy.random.Generator`` seeded from the study
  seed and the trial's grid coordinates, so a trial re-run alone gives the same record.
  The trial is pure with respect to these inputs: no clock, no global random state, no I/O.
  The record is a flat ``dict`` of ``str -> int | float | bool | str | None``.
- ``summarize(rows) -> dict``: the headline metrics (``summary.json``) from the successful
  rows, each row being ``{**params, **record}``.
- ``report(rows, summary) -> ReportContent``: tables (ours beside the paper's), figures and
  notes for ``report.html``; recomputable from stored records alone.
- optionally ``headline(summary, paper) -> [(label, ours, paper's)]``: the few numbers ``index.html`` shows
  for the study, ours from ``summary.json`` beside the paper's from ``Study.paper`` (``None`` where the paper
  has none); without it, :meth:`Study.headlines` picks the summary's top-level numbers.
- optionally ``trace_columns``: the documented per-tick table of the trial's loop. A study that declares
  it accepts ``trial(params, rng, trace=True)`` and then returns a :class:`TrialOutput` (the same record
  plus a :class:`Trace`); the runner asks for it only for the trials whose traces are wanted
  (``trocar reproduce --traces/--mcap``) and writes it as ``traces/<trial_id>.parquet``. Asking for the
  trace never changes the record.

Trial and summary functions must be importable module-level functions (they run in worker
processes and on Dask workers, which look the study up by name).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

Record = dict[str, Any]

#: One headline of a study in ``index.html``: a label (with its unit), our value, the paper's value (``None``:
#: the paper has no such number). Values are numbers or already formatted strings (``"0.09 +- 0.02"``).
Headline = tuple[str, Any, Any]

_DEFAULT_HEADLINES = 6  # at most this many numbers when a study declares no headline hook


TRACE_SCALARS = "fbiU"  # numpy dtype kinds a trace column may have (float, bool, int, fixed-width str)


@dataclass(frozen=True)
class Trace:
    """The per-tick table of one trial's loop, returned by the trial (pure data: no file I/O in a trial).

    Attributes
    ----------
    columns : dict of str -> numpy.ndarray
        One 1-D array per column, all of one length (one row per tick of the loop), ``"t_s"`` among them
        (simulation time, s, non-decreasing). Dtypes: float64, bool, int64 or fixed-width unicode (numpy
        ``<U``), so the trace pickles as raw buffers (worker processes, Dask) and maps onto Parquet types.
        Vectors are split into ``<name>_x``, ``_y``, ``_z`` columns, in metres in the world frame.
    scene : dict
        What does not change per tick (JSON-serialisable): ``p_port_world``, the wall plane, the rod's
        length, the study and loop rates, ... (the MCAP scene is built from it, :mod:`trocar.io.mcap`).
    frames : dict of str -> numpy.ndarray, optional
        A second table at a camera's rate: ``"t_s"`` (F,) and arrays whose first axis has F entries (the
        endoscope's ``left`` / ``right`` uint8 images, ``surface_world`` (F, R, C, 3) tracked surface grids, ...);
        ``None``: the loop has no camera.
    """

    columns: dict
    scene: dict
    frames: dict | None = None

    def __post_init__(self):
        cols = {}
        n = None
        for name, values in self.columns.items():
            a = np.asarray(values)
            if a.ndim != 1:
                raise ValueError(f"Expected trace column {name!r} to be 1-D, got shape {a.shape}")
            if a.dtype.kind not in TRACE_SCALARS:
                raise ValueError(f"Expected trace column {name!r} of kind float, bool, int or str, got dtype {a.dtype}")
            if n is None:
                n = a.shape[0]
            elif a.shape[0] != n:
                raise ValueError(f"Expected every trace column to have {n} rows, got {a.shape[0]} in {name!r}")
            cols[str(name)] = a
        if "t_s" not in cols:
            raise ValueError(f"Expected a 't_s' column in the trace, got columns {sorted(cols)}")
        object.__setattr__(self, "columns", cols)
        if self.frames is not None:
            fr = {str(k): np.asarray(v) for k, v in self.frames.items()}
            if "t_s" not in fr:
                raise ValueError(f"Expected a 't_s' entry in the trace's frames, got {sorted(fr)}")
            f = fr["t_s"].shape[0]
            for k, v in fr.items():
                if v.ndim < 1 or v.shape[0] != f or v.dtype.kind not in "fbiu":
                    raise ValueError(
                        f"Expected frames[{k!r}] to be numeric with {f} entries along its first axis, got shape "
                        f"{v.shape}, dtype {v.dtype}"
                    )
            object.__setattr__(self, "frames", fr)

    def __len__(self) -> int:
        return int(self.columns["t_s"].shape[0])

    @classmethod
    def from_arrays(cls, scene: dict, arrays: Mapping[str, Any]) -> Trace:
        """A trace from per-tick arrays: ``(K, 3)`` arrays become ``<name>_x/_y/_z`` float columns, object
        arrays (strings, enums) fixed-width strings, ``None`` entries are left out (a column the loop does not log)."""
        cols: dict[str, np.ndarray] = {}
        for name, value in arrays.items():
            if value is None:
                continue
            a = np.asarray(value)
            if a.ndim == 2 and a.shape[1] == 3:
                a = np.asarray(a, dtype=float)
                for i, axis in enumerate("xyz"):
                    cols[f"{name}_{axis}"] = np.ascontiguousarray(a[:, i])
                continue
            if a.dtype.kind == "O":
                a = np.asarray([getattr(v, "value", v) for v in a.tolist()], dtype=str)
            elif a.dtype.kind in "iu":
                a = a.astype(np.int64)
            elif a.dtype.kind == "f":
                a = a.astype(np.float64)
            cols[name] = a
        return cls(cols, dict(scene))


@dataclass(frozen=True)
class TrialOutput:
    """What ``trial(params, rng, trace=True)`` returns: the flat record and the trial's :class:`Trace`."""

    record: dict
    trace: Trace | None = None


@dataclass
class ReportTable:
    """A table of a report: a title, column names, rows of cells, an optional note."""

    title: str
    columns: list[str]
    rows: list[list[Any]]
    note: str = ""


@dataclass
class ReportFigure:
    """A figure of a report: file stem, caption and a matplotlib ``Figure``."""

    name: str
    caption: str
    figure: Any  # matplotlib.figure.Figure


@dataclass
class ReportContent:
    """What a study contributes to ``report.html``."""

    tables: list[ReportTable] = field(default_factory=list)
    figures: list[ReportFigure] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Study:
    """A paper reproduction: a grid, a trial function and its summary and report.

    Attributes
    ----------
    name : str
        CLI name (``trocar reproduce <name>``), lowercase with hyphens.
    description : str
        One line shown by ``trocar reproduce --list``.
    grid : callable
        ``grid(quick: bool, **options) -> dict[str, Sequence]``.
    trial : callable
        ``trial(params: dict, rng: numpy.random.Generator) -> dict``.
    summarize : callable
        ``summarize(rows: list[dict]) -> dict`` (JSON-serialisable).
    report : callable or None
        ``report(rows, summary) -> ReportContent``.
    options : mapping
        Study-specific options with their defaults (e.g. ``{"subjects": 10}``); passed to
        ``grid`` and merged into every trial's ``params``.
    paper : mapping
        The source paper's reported numbers, shown beside ours (never copied into results).
    trial_timeout_s : float
        A trial running longer is stopped and recorded as failed.
    check_options : callable or None
        ``check_options(options)`` with the merged options, before the grid is expanded and any trial runs;
        raises ``ValueError`` naming the option and what is allowed (``trocar reproduce`` then exits 2 with
        that line instead of recording every trial as failed). The runner itself checks that an option whose
        default is a number is given a number.
    requires : tuple of str
        Import names of the optional modules the trials need (``("cv2",)``); a study whose module is missing
        is listed as such by ``trocar reproduce --list`` and refused with one line naming the extra to install.
    paired_axes : tuple of str
        Grid axes whose values share random numbers (common random numbers: a trial's generator is
        spawned from its coordinates with these axes set to 0), for paired comparisons between their
        values; empty (the default): every trial draws its own numbers.
    trace_columns : mapping of str -> str
        The per-tick trace the trial can return (``trial(params, rng, trace=True) -> TrialOutput``): column
        name -> description with its unit. Empty (the default): the study has no trace.
    headline : callable or None
        ``headline(summary, paper) -> list[Headline]``: the numbers ``index.html`` shows first, ``(label, ours,
        paper's)``, ours read from ``summary`` (``summary.json``), the paper's from ``paper`` (this study's
        ``paper`` mapping; ``None`` where it has no such number). ``None`` (the default): :meth:`headlines`
        picks the summary's top-level numbers.
    """

    name: str
    description: str
    grid: Callable[..., Mapping[str, Sequence]]
    trial: Callable[[dict, np.random.Generator], Record]
    summarize: Callable[[list[Record]], dict]
    report: Callable[[list[Record], dict], ReportContent] | None = None
    options: Mapping[str, Any] = field(default_factory=dict)
    paper: Mapping[str, Any] = field(default_factory=dict)
    trial_timeout_s: float = 600.0
    paired_axes: tuple[str, ...] = ()
    requires: tuple[str, ...] = ()
    check_options: Callable[[dict], None] | None = None
    trace_columns: Mapping[str, str] = field(default_factory=dict)
    headline: Callable[[dict, Mapping[str, Any]], list[Headline]] | None = None

    def headlines(self, summary: Mapping[str, Any]) -> list[Headline]:
        """The study's headline numbers from its ``summary.json``: ``(label, ours, paper's)`` triples.

        Parameters
        ----------
        summary : mapping
            The study's summary (``summary.json``); an empty one (no successful trial) gives no headline.

        Returns
        -------
        list of (str, object, object)
            From the study's ``headline`` hook if it has one; otherwise the summary's top-level numbers (not the
            trial counts), those the ``paper`` mapping also has first with its value beside them, at most six.
        """
        summary = dict(summary or {})
        summary.pop("trials", None)
        if not summary:
            return []
        if self.headline is not None:
            return [(str(label), ours, theirs) for label, ours, theirs in self.headline(summary, self.paper)]
        numbers = [k for k, v in summary.items() if isinstance(v, int | float) and not isinstance(v, bool)]
        scalar = (int, float, str)
        numbers.sort(key=lambda k: not isinstance(self.paper.get(k), scalar))  # stable: the paper's first
        return [(k.replace("_", " "), summary[k], self.paper.get(k)) for k in numbers[:_DEFAULT_HEADLINES]]
