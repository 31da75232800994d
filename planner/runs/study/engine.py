"""The study engine: a spec's missing tasks on Dask, their rows appended to the table as they finish.

:func:`run_study` goes through ``dask.distributed``: by default a ``LocalCluster``
of single-threaded worker processes (one per core), or an existing cluster given
by its scheduler address (``dask scheduler`` / ``dask worker``, Kubernetes, Slurm
through dask-jobqueue: the workers must be able to import this package).
Nothing in a task depends on where it runs. Every task carries its time limit
(:class:`planner.runs.study.tasks.Deadline`); a task whose worker dies becomes an
``error`` row. Rows go to :class:`planner.runs.study.table.ResultWriter` as they
arrive; a rerun skips every task already in the table.
"""

from __future__ import annotations

import logging
import os
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from tqdm.auto import tqdm

from planner.core.errors import InvalidSetting, PlannerError
from planner.runs.study.spec import StudySpec
from planner.runs.study.table import ResultWriter, clear_results, done_task_ids, study_dir
from planner.runs.study.tasks import STATUSES, Task, TaskOutcome, execute


class SchedulerUnreachable(PlannerError, OSError):
    """The Dask scheduler given to :func:`run_study` does not answer."""


@dataclass(frozen=True)
class StudyReport:
    """What :func:`run_study` did.

    Attributes:
        out_dir: the results directory.
        n_tasks: tasks of the spec (after ``limit``).
        n_skipped: tasks already in the table.
        n_ok, n_error, n_timeout: tasks run now, by status.
        wall_time_s: from the start of the cluster to the last row written, s.
        dashboard: the Dask dashboard address ("" when none).
        workers: the cluster's worker count when the tasks were submitted.
    """

    out_dir: Path
    n_tasks: int
    n_skipped: int
    n_ok: int
    n_error: int
    n_timeout: int
    wall_time_s: float
    dashboard: str
    workers: int

    @property
    def n_run(self) -> int:
        return self.n_ok + self.n_error + self.n_timeout


def _lost_row(task: Task, exc: BaseException) -> dict:
    return {**task.row("error", f"worker lost: {type(exc).__name__}: {exc}"), "worker": "",
            "task_runtime_s": float("nan"), "finished_at": time.time()}


def _check_options(scheduler, workers, limit, flush_every) -> None:
    if scheduler is not None and workers is not None:
        raise InvalidSetting("--workers sizes the local cluster; with --scheduler the cluster has its own workers")
    for name, v in (("workers", workers), ("limit", limit), ("flush_every", flush_every)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise InvalidSetting(f"{name} must be a positive integer, got {v!r}")


#: the local cluster's workers: not daemonic (a wall-clock closed loop forks its planner worker process inside its
#: task), and no thread of theirs takes the interpreter at the control rate: Dask's statistical profiler samples
#: every thread's stack every 10 ms, its GIL monitor takes the lock every 1 ms, the event loop's tick runs every
#: 20 ms and the memory and system monitors (psutil) every 100 and 500 ms; beside them (and the pickling of the
#: previous task's run, :class:`planner.runs.study.tasks.TaskOutcome`) a wall-clock run's 1-2 ms control steps
#: took up to 25 ms (experiments/moving_obstacles.py)
QUIET_WORKERS = {"distributed.worker.daemon": False, "distributed.worker.profile.enabled": False,
                 "distributed.admin.system-monitor.gil.enabled": False, "distributed.admin.tick.interval": "1s",
                 "distributed.admin.system-monitor.interval": "10s",
                 "distributed.worker.memory.monitor-interval": "5s"}

#: how long a study waits for a scheduler given by address before it says it cannot reach it, s
CONNECT_TIMEOUT_S = 15.0


def _connect(scheduler: str | None, workers: int | None):
    """``(client, cluster)``: a client of the scheduler at ``scheduler``, or of a new local cluster."""
    from distributed import Client, LocalCluster

    if scheduler is None:
        import dask

        with dask.config.set(QUIET_WORKERS):
            cluster = LocalCluster(n_workers=workers or (os.cpu_count() or 1), threads_per_worker=1, processes=True,
                                   host="127.0.0.1", dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
        return Client(cluster), cluster
    try:
        return Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s"), None
    except (OSError, ValueError) as exc:
        raise SchedulerUnreachable(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None


def _outcome(fut, task: Task) -> TaskOutcome:
    """The outcome of a finished future; a task that never returned (its worker died, or the cluster cancelled
    it) is an ``error`` row."""
    if fut.status == "finished":
        return fut.result().unpacked()
    try:
        exc = fut.exception()
    except Exception as lost:  # noqa: BLE001 - a cancelled future raises instead of returning
        exc = lost
    return TaskOutcome(_lost_row(task, exc))


def run_study(spec: StudySpec, out_dir: str | os.PathLike | None = None, *, scheduler: str | None = None,
              workers: int | None = None, limit: int | None = None, tasks: Sequence[Task] | None = None,
              retry_failed: bool = False, flush_every: int = 8, progress: bool = True,
              log: Callable[[str], None] = print, fresh: bool = False,
              on_result: Callable[[TaskOutcome], None] | None = None) -> StudyReport:
    """Run the study's missing tasks on Dask and append their rows to the table (module docstring).

    Args:
        spec: the study.
        out_dir: results directory (default ``results/<name>/``).
        scheduler: address of an existing Dask scheduler (``tcp://HOST:8786``); default: a ``LocalCluster``.
        workers: local worker processes (one thread each; default: one per core). Local cluster only.
        limit: run only the first ``limit`` tasks of the spec.
        tasks: run these tasks instead of the spec's (tests, custom sweeps); ``limit`` still applies.
        retry_failed: also rerun tasks recorded with status ``error`` or ``timeout``.
        flush_every: rows per Parquet part file.
        progress: show a progress bar (tqdm).
        log: where the cluster and dashboard lines go.
        fresh: delete the table first (a new run of every task, not a resumed one).
        on_result: called with every :class:`planner.runs.study.tasks.TaskOutcome` as it arrives, what the run
            produced included (a closed-loop run's :class:`planner.runs.closed_loop.ClosedLoopRun`), which the
            table does not keep.

    Raises:
        InvalidSetting: ``workers`` with ``scheduler``, ``workers`` or ``limit`` < 1.
        OSError: the scheduler cannot be reached.
    """
    from distributed import as_completed

    _check_options(scheduler, workers, limit, flush_every)
    all_tasks = list(tasks) if tasks is not None else spec.tasks(limit)
    if tasks is not None and limit is not None:
        all_tasks = all_tasks[:limit]
    out = study_dir(spec, out_dir)
    if fresh:
        clear_results(out)
    done = done_task_ids(out, retry_failed)
    todo = [t for t in all_tasks if t.task_id not in done]
    counts = {s: 0 for s in STATUSES}
    t0 = time.perf_counter()
    log(f"study {spec.name}: {len(all_tasks)} tasks, {len(all_tasks) - len(todo)} already done, "
        f"{len(todo)} to run; results in {out}")
    if not todo:
        return StudyReport(out, len(all_tasks), len(all_tasks) - len(todo), 0, 0, 0, 0.0, "", 0)
    client = cluster = None
    writer = ResultWriter(out, flush_every)
    futures: dict = {}
    try:
        client, cluster = _connect(scheduler, workers)
        n_workers = len(client.scheduler_info(n_workers=-1)["workers"])
        dashboard = client.dashboard_link or ""
        log(f"dask: {'local cluster' if cluster else 'cluster ' + scheduler}, {n_workers} worker(s); "
            f"dashboard: {dashboard or 'none'}")
        run_token = uuid.uuid4().hex[:8]
        for t in todo:
            fut = client.submit(execute, t, on_result is not None, key=f"{spec.name}-{t.task_id}-{run_token}",
                                retries=0)
            futures[fut] = t
        bar = tqdm(total=len(todo), desc=spec.name, unit="task") if progress else None
        for fut in as_completed(list(futures)):
            outcome = _outcome(fut, futures.pop(fut))
            fut.release()
            counts[outcome.row["status"]] += 1
            writer.add(outcome.row)
            if on_result is not None:
                on_result(outcome)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(error=counts["error"], timeout=counts["timeout"], refresh=False)
        if bar is not None:
            bar.close()
    finally:
        writer.flush()
        if futures and client is not None:
            try:
                client.cancel(list(futures))
            except Exception:  # noqa: BLE001 - best effort while shutting down
                pass
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    return StudyReport(out, len(all_tasks), len(all_tasks) - len(todo), counts["ok"], counts["error"],
                       counts["timeout"], time.perf_counter() - t0, dashboard, n_workers)
