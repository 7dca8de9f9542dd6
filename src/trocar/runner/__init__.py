"""Study runner and run directories (I/O)."""

from trocar.runner._grid import Trial, expand_grid, trial_rng
from trocar.runner._index import write_index
from trocar.runner._live_report import is_live_run, write_live_report
from trocar.runner._mcap import export_run_mcap, mcap_entries
from trocar.runner._registry import available_studies, get_study
from trocar.runner._report import rebuild_report
from trocar.runner._run import EXECUTORS, StudyRun, run_study
from trocar.runner._rundir import (
    RunDirectory,
    RunDirectoryLock,
    dependency_versions,
    load_rows,
    platform_info,
    prepare_run_directory,
    read_json,
    read_trace,
    recover_run_directory,
    to_jsonable,
    write_json,
    write_trace,
)
from trocar.runner._stages import LIVE_STAGES, RunStages
from trocar.runner._study import Headline, ReportContent, ReportFigure, ReportTable, Study, Trace, TrialOutput
from trocar.runner._table_stream import StreamedTable, TableStream, read_table_stream

__all__ = [
    "Trial",
    "expand_grid",
    "trial_rng",
    "export_run_mcap",
    "mcap_entries",
    "available_studies",
    "get_study",
    "rebuild_report",
    "write_live_report",
    "is_live_run",
    "write_index",
    "EXECUTORS",
    "StudyRun",
    "load_rows",
    "run_study",
    "RunDirectory",
    "RunDirectoryLock",
    "recover_run_directory",
    "TableStream",
    "StreamedTable",
    "read_table_stream",
    "platform_info",
    "prepare_run_directory",
    "dependency_versions",
    "read_json",
    "to_jsonable",
    "write_json",
    "read_trace",
    "write_trace",
    "LIVE_STAGES",
    "RunStages",
    "Headline",
    "ReportContent",
    "ReportFigure",
    "ReportTable",
    "Study",
    "Trace",
    "TrialOutput",
]
