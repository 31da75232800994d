"""A study's results: a tidy Parquet table, one row per task, appended in part files.

The rows (:data:`planner.runs.study.tasks.ROW_COLUMNS`, the parameters, the
scores) of a study live under ``results/<study>/`` as ``part-*.parquet`` files;
:class:`ResultWriter` appends one every ``flush_every`` rows, each written to a
temporary name and renamed, so an interrupted study leaves whole files only.
``study.json`` names the study a directory belongs to (:func:`study_dir`).
:func:`load_results` reads the table (a task recorded twice: its latest row).
"""

from __future__ import annotations

import json
import os
import time
import uuid
from pathlib import Path

import numpy as np

from planner.core.errors import InvalidSetting
from planner.runs.results import REPO_ROOT
from planner.runs.study.spec import ALL_PARAMETERS, StudySpec
from planner.runs.study.tasks import EXECUTION_COLUMNS, ROW_COLUMNS

#: the part files of a study's table
PART_GLOB = "part-*.parquet"


def _arrow_table(rows: list[dict]):
    import pyarrow as pa

    cols = list(dict.fromkeys(k for r in rows for k in r))
    arrays, fields = [], []
    for c in cols:
        vals = [r.get(c) for r in rows]
        present = [v for v in vals if v is not None]
        if c in ALL_PARAMETERS:
            typ = {int: pa.int64(), float: pa.float64(), str: pa.string()}[ALL_PARAMETERS[c].kind]
        elif present and all(isinstance(v, (bool, np.bool_)) for v in present):
            typ = pa.bool_()
        elif present and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in present):
            typ = pa.int64()
        elif present and all(isinstance(v, (int, float, np.number)) for v in present):
            typ = pa.float64()
            vals = [None if v is None else float(v) for v in vals]
        else:
            typ = pa.string()
            vals = [None if v is None else str(v) for v in vals]
        arrays.append(pa.array(vals, type=typ))
        fields.append(pa.field(c, typ))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields))


class ResultWriter:
    """Appends rows to ``directory`` as Parquet part files, each written to a temporary name and renamed."""

    def __init__(self, directory: Path, flush_every: int = 8):
        self.directory = Path(directory)
        self.flush_every = int(flush_every)
        self.run_id = f"{time.strftime('%Y%m%dT%H%M%S')}-{uuid.uuid4().hex[:6]}"
        self._rows: list[dict] = []
        self._parts = 0

    def add(self, row: dict) -> None:
        self._rows.append(row)
        if len(self._rows) >= self.flush_every:
            self.flush()

    def flush(self) -> Path | None:
        """Write the buffered rows as one part file; returns its path (None when nothing was buffered)."""
        import pyarrow.parquet as pq

        if not self._rows:
            return None
        path = self.directory / f"part-{self.run_id}-{self._parts:05d}.parquet"
        tmp = path.with_name(f".{path.name}.tmp")
        pq.write_table(_arrow_table(self._rows), tmp)
        os.replace(tmp, path)
        self._parts += 1
        self._rows = []
        return path


def load_results(directory: str | os.PathLike):
    """The study table of ``directory`` as a ``pandas.DataFrame`` (a task recorded twice: its latest row).

    Raises:
        InvalidSetting: no such directory, or no ``part-*.parquet`` in it.
    """
    import pandas as pd
    import pyarrow.parquet as pq

    d = Path(directory)
    if not d.is_dir():
        raise InvalidSetting(f"study results directory {str(d)!r} does not exist")
    parts = sorted(d.glob(PART_GLOB))
    if not parts:
        raise InvalidSetting(f"no study results (part-*.parquet) in {str(d)!r}")
    df = pd.concat([pq.read_table(p).to_pandas() for p in parts], ignore_index=True)
    df = df.sort_values("finished_at").drop_duplicates("task_id", keep="last")
    return df.sort_values(["index", "task_id"]).reset_index(drop=True)


def done_task_ids(directory: Path, retry_failed: bool = False) -> set[str]:
    """Task ids already in the table of ``directory`` (with ``retry_failed``: only those with status ``ok``)."""
    try:
        df = load_results(directory)
    except InvalidSetting:
        return set()
    if retry_failed:
        df = df[df["status"] == "ok"]
    return set(df["task_id"])


def clear_results(directory: str | os.PathLike) -> int:
    """Delete the table's part files in ``directory`` (a fresh run instead of a resumed one); how many."""
    parts = list(Path(directory).glob(PART_GLOB))
    for p in parts:
        p.unlink()
    return len(parts)


def score_columns(df) -> list[str]:
    """The columns of the table that are results of the computation (scores), not parameters or execution."""
    skip = set(ALL_PARAMETERS) | set(ROW_COLUMNS) | set(EXECUTION_COLUMNS)
    return [c for c in df.columns if c not in skip]


def study_dir(spec: StudySpec, out_dir: str | os.PathLike | None = None) -> Path:
    """``out_dir`` or ``<repo>/results/<study name>``, created; refuses a directory that holds another study."""
    d = Path(out_dir) if out_dir is not None else REPO_ROOT / "results" / spec.name
    d.mkdir(parents=True, exist_ok=True)
    meta = d / "study.json"
    if meta.exists():
        try:
            other = json.loads(meta.read_text()).get("name")
        except (json.JSONDecodeError, AttributeError):
            other = None
        if other != spec.name:
            raise InvalidSetting(f"{str(d)!r} holds the results of study {other!r}, not {spec.name!r}; choose another --out")
    meta.write_text(json.dumps({"name": spec.name, "task": spec.task, "varied": spec.varied(),
                                "n_tasks": spec.n_tasks, "time_limit_s": spec.time_limit_s}, indent=2) + "\n")
    return d
