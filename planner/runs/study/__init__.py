"""Studies: seeded random-scene runs over a parameter grid, executed on Dask, written as a Parquet table.

One batch engine for every seeded random-scene experiment, offline plans and closed loops alike:

* :mod:`~planner.runs.study.spec`: a study's task kind, scene seeds and parameter space
  (:class:`StudySpec`, from TOML by :func:`load_spec`; :data:`PARAMETERS`, :data:`CLOSED_LOOP_PARAMETERS`);
* :mod:`~planner.runs.study.tasks`: one task (:class:`Task`) and what it runs (:func:`run_task`):
  an offline plan of a random scene or a closed loop against a random moving obstacle, both drawn by
  :mod:`planner.world.scenes`, scored by :mod:`planner.evaluation.scoring`;
* :mod:`~planner.runs.study.engine`: the missing tasks on Dask, with their time limits (:func:`run_study`);
* :mod:`~planner.runs.study.table`: the Parquet table, appended as tasks finish (:func:`load_results`);
* :mod:`~planner.runs.study.report`: rates and quantiles per group (:func:`summarise`);
* :mod:`~planner.runs.study.smoothing`: a smoothing study's report, who wins where and the distributions'
  figure (:func:`write_smoothing_report`).

``planner study run SPEC.toml`` and ``planner study summary DIR`` are the command line;
``experiments/random_scenes.py`` and ``experiments/moving_obstacles.py`` run their specs
(``experiments/studies/*.toml``) through :func:`run_study`.
"""

from __future__ import annotations

from planner.runs.study.engine import SchedulerUnreachable, StudyReport, run_study
from planner.runs.study.report import SUMMARIES, format_markdown, oracle_comparison, summarise
from planner.runs.study.smoothing import is_smoothing_table, smoothing_report, write_smoothing_report
from planner.runs.study.spec import (
    ALL_PARAMETERS,
    CLOSED_LOOP_PARAMETERS,
    PARAMETERS,
    TASK_PARAMETERS,
    Draw,
    Parameter,
    StudySpec,
    load_spec,
    parse_spec,
)
from planner.runs.study.table import (
    ResultWriter,
    clear_results,
    done_task_ids,
    load_results,
    score_columns,
    study_dir,
)
from planner.runs.study.tasks import (
    EXECUTION_COLUMNS,
    ROW_COLUMNS,
    STATUSES,
    Deadline,
    Task,
    TaskOutcome,
    TaskTimeout,
    build_scenario,
    execute,
    run_task,
)

__all__ = [
    "ALL_PARAMETERS", "CLOSED_LOOP_PARAMETERS", "EXECUTION_COLUMNS", "PARAMETERS", "ROW_COLUMNS", "STATUSES",
    "SUMMARIES", "TASK_PARAMETERS", "Deadline", "Draw", "Parameter", "ResultWriter", "SchedulerUnreachable",
    "StudyReport", "StudySpec", "Task", "TaskOutcome", "TaskTimeout", "build_scenario", "clear_results",
    "done_task_ids", "execute", "format_markdown", "load_results", "load_spec", "oracle_comparison", "parse_spec",
    "run_study",
    "run_task", "score_columns", "study_dir", "summarise", "is_smoothing_table", "smoothing_report",
    "write_smoothing_report",
]
