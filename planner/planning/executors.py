"""Where the controller's planning runs: inline, in a thread, or in a forked process.

Every executor takes :class:`~planner.planning.worker.PlanRequest` s with :meth:`submit` and hands back
:class:`~planner.planning.worker.PlanAnswer` s with :meth:`poll` (never blocking) or :meth:`wait` (blocking for
one request's answer: the lock-step clock). A worker plans the newest request it holds: requests queued behind a
newer one are answered ``skipped`` unplanned (the fast loop counts them stale), so a slow planner never builds a
backlog. :meth:`close` stops the worker (idempotent).

* :class:`InlineExecutor`: the planning runs inside :meth:`submit` (the step that asks waits for it).
* :class:`ThreadExecutor`: a daemon thread. The fast loop and the planner share one interpreter lock: the
  planner's Python (the path planner's bookkeeping, the clearance checks) competes with the fast loop for it,
  and the interpreter hands it over every ``sys.getswitchinterval()`` s (5 ms by default) at best.
* :class:`ProcessExecutor`: a daemon child made with ``fork``, which inherits the built planner (solvers, numba
  kernels, the arm): nothing but requests and answers is pickled, through one pipe each way. Its own
  interpreter lock; the pickling is done by a courier thread between the fast loop's steps (the class's
  docstring), so the fast loop pays for neither.

Either worker runs :data:`WORKER_NICENESS` nicer than the fast loop (Linux), as a servo loop runs above its
planner: on a machine whose cores are busy the scheduler gives the fast loop the core first. And it runs in
Linux's ``SCHED_BATCH`` class: a woken batch task never preempts the running task (it waits for the scheduler's
tick), while a woken normal task may preempt the one that woke it. A request written to the pipe wakes the worker;
with the worker in the normal class the fast loop's send of a request (1.5 kB) took 1.5 ms median and 4.4 ms at
worst, in ``SCHED_BATCH`` 0.04 ms median (0.12 ms at worst): N = 4, the
process worker, 72 requests in 4 s of ``benchmarks/control_cycle.py``'s wall-clock run (a harness timing the
pipe write alone, 2-core machine). The class keeps the worker's fair share (``SCHED_IDLE`` would starve it on a
busy machine, and a starved thread holding the interpreter lock would stall the fast loop).
"""

from __future__ import annotations

import atexit
import multiprocessing as mp
import os
import queue
import select
import threading
import time
import weakref
from collections import deque
from contextlib import contextmanager

from planner.core.errors import PlannerError
from planner.planning.worker import PlanAnswer, PlanRequest, Planning

#: the worker runs this much nicer than the fast loop (Linux niceness, per thread or process): on a loaded
#: machine the scheduler then hands the core to the fast loop first
WORKER_NICENESS = 10


def _lower_priority() -> None:
    """Put the calling thread (on Linux, a thread is a schedulable task of its own) in ``SCHED_BATCH`` and make it
    nicer by WORKER_NICENESS (module docstring)."""
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))  # 0: the calling thread
    except (AttributeError, OSError):  # not Linux, or not allowed: the normal class
        pass
    try:
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + WORKER_NICENESS))
    except (AttributeError, OSError):  # not Linux, or not allowed: same priority
        pass


#: the fast loop's real-time priority (Linux ``SCHED_FIFO``, 1-99): above every normal task, well below the
#: kernel's own real-time threads (50 and up)
FAST_LOOP_PRIORITY = 10


class fast_loop_priority:  # noqa: N801 - used as a function: ``with fast_loop_priority() as policy:``
    """Run the calling thread in Linux's ``SCHED_FIFO`` class at :data:`FAST_LOOP_PRIORITY` inside the ``with``
    block, and put back the class it had after it: the scheduling of a servo loop, which no normal task preempts
    (a real-time task runs until it blocks or a higher one wakes). The flag ``SCHED_RESET_ON_FORK`` keeps it to
    this thread: a thread, a forked worker or a board process started inside the block begins in the normal
    class (the planner worker then goes down to ``SCHED_BATCH``, :func:`_lower_priority`). The kernel's
    real-time throttling (by default real-time tasks get at most 95 % of every second) keeps a runaway loop from
    locking a core.

    Without the privilege (``CAP_SYS_NICE`` or an ``RLIMIT_RTPRIO``), or off Linux, nothing changes. ``policy``
    (the value of the ``with``) is ``"fifo"`` or ``"normal"``; :attr:`reason` says why not when it is normal.

    Measured with ``benchmarks/control_cycle.py`` (N = 4, 16, 64, the process worker, 2-core machine; the tables
    of ``docs/results.md``): in the normal class the fast step's wall time exceeded its CPU time by up to 3 ms at
    its p99.9 (5.7 against 2.7 ms at N = 4: the step preempted by the planner worker and the machine's other
    tasks); in ``SCHED_FIFO`` the two agree within 0.1 ms.
    """

    def __init__(self, enabled: bool = True):
        self.enabled = bool(enabled)
        self.policy, self.reason = "normal", "not entered"
        self._saved: tuple[int, int] | None = None

    def __enter__(self) -> str:
        self._saved = None
        if not self.enabled:
            self.policy, self.reason = "normal", "real-time scheduling not asked for"
            return self.policy
        try:
            saved = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(FAST_LOOP_PRIORITY))
        except AttributeError:
            self.policy, self.reason = "normal", "no SCHED_FIFO on this system"
        except OSError as exc:
            self.policy, self.reason = "normal", f"SCHED_FIFO not permitted ({exc.strerror})"
        else:
            self._saved = saved
            self.policy, self.reason = "fifo", ""
        return self.policy

    def __exit__(self, *exc) -> None:
        if self._saved is not None:
            policy, prio = self._saved
            try:
                os.sched_setscheduler(0, policy, os.sched_param(prio))
            except OSError:  # pragma: no cover - lowering a priority is always permitted
                pass
            self._saved = None


class WorkerFailed(PlannerError, RuntimeError):
    """The planner worker died or did not answer in time."""


def _skipped(req: PlanRequest) -> PlanAnswer:
    return PlanAnswer(req.id, req.version, req.t_due, skipped=True)


class InlineExecutor:
    """Planning in the caller's thread, when asked (:meth:`submit` returns once the answer is ready)."""

    kind = "inline"

    def __init__(self, planning: Planning):
        self.planning = planning
        self._ready: deque[PlanAnswer] = deque()

    def submit(self, req: PlanRequest) -> None:
        self._ready.append(self.planning.plan(req))

    def poll(self) -> list[PlanAnswer]:
        out = list(self._ready)
        self._ready.clear()
        return out

    def wait(self, req_id: int, timeout: float | None = None) -> tuple[PlanAnswer, list[PlanAnswer]]:
        """The answer to request ``req_id`` and every other answer that arrived meanwhile."""
        got = self.poll()
        return _split(got, req_id)

    def start(self) -> None:
        """Nothing to start: the planning runs in :meth:`submit`."""

    def close(self) -> None:
        self._ready.clear()


def _split(got: list[PlanAnswer], req_id: int) -> tuple[PlanAnswer, list[PlanAnswer]]:
    mine = [a for a in got if a.id == req_id]
    if not mine:
        raise WorkerFailed(f"no answer to planning request {req_id}")
    return mine[0], [a for a in got if a.id != req_id]


class _Background:
    """What the two background workers share: :meth:`wait` on top of their ``_next`` (the next answer within
    ``timeout`` s, ``None`` for ever; ``None`` when none came) and ``poll``; :meth:`start`."""

    _closed: bool  # set by each worker's constructor

    def _start(self) -> None:
        raise NotImplementedError

    def start(self) -> None:
        """Start the worker now (idempotent). Otherwise the first request starts it, inside the control period that
        sends it: forking the process took 7-9 ms of that step (N = 4, ``benchmarks/control_cycle.py``)."""
        if self._closed:
            raise WorkerFailed("the planner worker is closed")
        self._start()

    def _next(self, timeout: float | None) -> PlanAnswer | None:
        raise NotImplementedError

    def poll(self) -> list[PlanAnswer]:
        raise NotImplementedError

    def wait(self, req_id: int, timeout: float | None = None) -> tuple[PlanAnswer, list[PlanAnswer]]:
        """The answer to request ``req_id`` (within ``timeout`` s, else :class:`WorkerFailed`) and every other
        answer that arrived meanwhile."""
        others = []
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            a = self._next(None if end is None else max(0.0, end - time.monotonic()))
            if a is None:
                raise WorkerFailed(f"no answer to planning request {req_id} within {timeout} s")
            if a.id == req_id:
                return a, others + self.poll()
            others.append(a)


class ThreadExecutor(_Background):
    """Planning in a daemon thread (module docstring)."""

    kind = "thread"

    def __init__(self, planning: Planning):
        self.planning = planning
        self._in: queue.Queue = queue.Queue()
        self._out: queue.Queue = queue.Queue()
        self._thread: threading.Thread | None = None
        self._closed = False

    def _start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name="planner-worker", daemon=True)
            self._thread.start()

    def _loop(self) -> None:
        _lower_priority()
        while True:
            req = self._in.get()
            while req is not None:  # the newest request wins
                try:
                    nxt = self._in.get_nowait()
                except queue.Empty:
                    break
                self._out.put(_skipped(req))
                req = nxt
            if req is None:
                return
            try:
                self._out.put(self.planning.plan(req))
            except Exception as exc:  # noqa: BLE001 - a planner bug must not kill the worker silently
                self._out.put(PlanAnswer(req.id, req.version, req.t_due, hazard=f"planner failed: {exc!r}"))

    def submit(self, req: PlanRequest) -> None:
        if self._closed:
            raise WorkerFailed("the planner worker is closed")
        self._start()
        self._in.put(req)

    def poll(self) -> list[PlanAnswer]:
        out = []
        while True:
            try:
                out.append(self._out.get_nowait())
            except queue.Empty:
                return out

    def _next(self, timeout: float | None) -> PlanAnswer | None:
        try:
            return self._out.get(timeout=timeout)
        except queue.Empty:
            return None

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def close(self) -> None:
        self._closed = True
        if self._thread is not None and self._thread.is_alive():
            self._in.put(None)
            self._thread.join(timeout=60.0)


def _child(planning: Planning, conn) -> None:
    """The forked worker's loop: plan the newest request, answer, until told to stop (None) or orphaned."""
    _lower_priority()
    while True:
        try:
            req = conn.recv()
        except (EOFError, OSError):
            return
        while req is not None and conn.poll():
            nxt = conn.recv()
            conn.send(_skipped(req))
            req = nxt
        if req is None:
            return
        try:
            ans = planning.plan(req)
        except Exception as exc:  # noqa: BLE001
            ans = PlanAnswer(req.id, req.version, req.t_due, hazard=f"planner failed: {exc!r}")
        try:
            conn.send(ans)
        except (BrokenPipeError, OSError):
            return


_LIVE: weakref.WeakSet = weakref.WeakSet()


@atexit.register
def _close_all() -> None:
    for ex in list(_LIVE):
        ex.close()


class StepWindow:
    """The fast loop's steps as a courier sees them: the fast loop holds the window for each step (``with
    window:``, a lock), and a courier takes it for each piece of its work with :meth:`slack`, which also keeps
    the work out of the *next* step: with :attr:`period` set (s, the fast loop's; the controller sets it), work
    that would not end before the next step is due (the last step's start plus the period, less
    :attr:`margin`) waits for that step to end and goes then, at the start of the longest slack. How long the
    work takes is estimated as twice the longest of its last :data:`WORK_HISTORY` pieces (the loop's own Python
    between its steps, a simulator's poll, slows a piece down). A loop that stops stepping
    holds the work back until two periods after its last step's start at most.
    """

    #: the courier's pieces of work its estimate looks back over
    WORK_HISTORY = 16

    def __init__(self, margin: float = 2e-4):
        self._lock = threading.Lock()
        self._ended = threading.Condition()
        self._start: float | None = None  # time.perf_counter() at the last step's start
        self._ends = 0
        self._work: deque[float] = deque(maxlen=self.WORK_HISTORY)
        #: the fast loop's period, s (None: the window is a plain lock)
        self.period: float | None = None
        #: s, kept free before a step is due
        self.margin = float(margin)
        #: pieces of work held back to after a step
        self.held_back = 0

    def __enter__(self) -> StepWindow:
        self._lock.acquire()
        self._start = time.perf_counter()
        return self

    def __exit__(self, *exc) -> None:
        self._lock.release()
        with self._ended:
            self._ends += 1
            self._ended.notify_all()

    def estimate(self) -> float:
        """How long the next piece of work may take, s (the longest of the recent ones; 0 before any)."""
        return max(self._work, default=0.0)

    @contextmanager
    def slack(self):
        """Hold the window for a piece of the courier's work, started where it fits before the next step."""
        if self.period is not None and self._start is not None and not self._lock.locked():
            with self._ended:
                ends, start = self._ends, self._start
                now = time.perf_counter()
                # the work would run into the next step (or that step is due): after it, unless the loop has
                # stopped stepping
                if now + 2.0 * self.estimate() > start + self.period - self.margin and now < start + 2 * self.period:
                    self.held_back += 1
                    self._ended.wait_for(lambda: self._ends != ends, timeout=start + 2 * self.period - now)
        with self._lock:
            w0 = time.perf_counter()
            try:
                yield self
            finally:
                self._work.append(time.perf_counter() - w0)


class ProcessExecutor(_Background):
    """Planning in a forked daemon process (module docstring). The child is forked at the first request (or at
    :meth:`start`), so it inherits whatever the planner has built by then.

    **The courier.** Pickling a request (the sensed model's arrays) and unpickling an answer cost the fast loop
    0.2-0.8 ms a step (N = 16 to 64, ``benchmarks/control_cycle.py``), the largest part of its slowest steps. They
    run in a courier thread of this process instead: :meth:`submit` only hands the request over (and wakes the
    courier), :meth:`poll` only takes the answers the courier has unpickled. The courier does its work outside
    the fast loop's steps: the fast loop holds :attr:`quiet` for each step
    (:meth:`planner.planning.controller.Controller.step`), and the courier takes it before each exchange with
    the child, so it never takes the interpreter lock from a step for longer than it needs to reach that lock;
    :attr:`quiet` is a :class:`StepWindow`, so an exchange that would run into the next step waits for that step
    to end (begun late in a period, an exchange with its preparation held the next step back).
    A request then goes out right after the step that made it, an answer is unpickled when it arrives (or right
    after the step it arrived in). The courier runs in the normal scheduling class (it is started outside the
    fast loop's real-time class, or starts in the normal one: ``SCHED_RESET_ON_FORK``).

    :attr:`prepare`, when set (``f(request, answer) -> anything``), is called by the courier on every answer with
    a trajectory as it is unpickled, outside the steps; :meth:`take_prepared` hands its result to the fast loop
    (the controller rebuilds the answer's Ruckig trajectory there and samples it on its reaction-horizon check's
    grid: 0.1-0.6 ms for the trajectory and 0.1-0.5 ms for the samples at N = 4 to 64, out of the step).
    """

    kind = "process"

    def __init__(self, planning: Planning):
        self.planning = planning
        self._proc = None
        self._conn = None
        self._closed = False
        #: held by the fast loop for each of its steps: the courier exchanges with the child only outside them
        self.quiet = StepWindow()
        # what the fast loop and the courier share, under _cv: the newest request not sent yet (one is sent only
        # when none is outstanding, so the pipe never holds more than one request and a send never blocks on a
        # busy child; a newer one replaces it, answered ``skipped`` here, as the child would), the answers
        # received, and why the child is gone
        self._cv = threading.Condition()
        self._held: PlanRequest | None = None
        self._answers: deque[PlanAnswer] = deque()
        self._failure = ""
        #: requests sent and not answered yet (the courier's own): at most one
        self._outstanding = 0
        self._courier: threading.Thread | None = None
        self._wake_r = self._wake_w = -1
        #: ``f(request, answer)``, called by the courier on each answer with a trajectory (class docstring)
        self.prepare = None
        self._sent: dict[int, PlanRequest] = {}  # the courier's: the outstanding request, by id
        self._prepared: dict[int, object] = {}  # under _cv
        _LIVE.add(self)

    def _start(self) -> None:
        if self._proc is None:
            ctx = mp.get_context("fork")
            parent, child = ctx.Pipe(duplex=True)
            proc = ctx.Process(target=_child, args=(self.planning, child), name="planner-worker", daemon=True)
            try:
                proc.start()
            except (AssertionError, OSError) as exc:  # multiprocessing asserts a daemonic process has no child
                parent.close()
                child.close()
                raise WorkerFailed(
                    f"the planner worker process could not start ({exc or type(exc).__name__}): a daemonic process "
                    "(a Dask worker by default) may not have children; run it with distributed.worker.daemon "
                    "set to False, or use the thread worker (ControlSettings(worker='thread'))") from exc
            child.close()
            self._proc, self._conn = proc, parent
            # made after the fork: the child does not hold the courier's wake-up pipe
            self._wake_r, self._wake_w = os.pipe()
            os.set_blocking(self._wake_r, False)
            os.set_blocking(self._wake_w, False)
            self._courier = threading.Thread(target=self._courier_loop, name="planner-courier", daemon=True)
            self._courier.start()

    def _wake(self) -> None:
        try:
            os.write(self._wake_w, b"\0")
        except (BlockingIOError, OSError):  # full: the courier has wake-ups waiting already
            pass

    def _courier_loop(self) -> None:
        """Wait for an answer or a request to send; outside the fast loop's steps, unpickle the answers and send
        the held request when none is outstanding (class docstring)."""
        ready = select.poll()
        ready.register(self._conn.fileno(), select.POLLIN)
        ready.register(self._wake_r, select.POLLIN)
        while True:
            ready.poll()
            try:
                os.read(self._wake_r, 4096)
            except (BlockingIOError, OSError):
                pass
            if self._closed:
                return
            with self.quiet.slack():
                try:
                    while self._conn.poll(0):  # an answer, or the child hung up (recv raises EOFError)
                        a = self._conn.recv()
                        self._outstanding = max(0, self._outstanding - 1)
                        req = self._sent.pop(a.id, None)
                        done = self._prepare(req, a)
                        with self._cv:
                            if done:
                                self._prepared[a.id] = done[0]
                            self._answers.append(a)
                            self._cv.notify_all()
                    req = None
                    with self._cv:
                        if not self._outstanding and self._held is not None:
                            req, self._held = self._held, None
                    if req is not None:
                        self._conn.send(req)
                        self._outstanding += 1
                        self._sent[req.id] = req
                except (EOFError, OSError) as exc:
                    with self._cv:
                        self._failure = f"the planner process is gone: {exc or type(exc).__name__}"
                        self._cv.notify_all()
                    return

    def _prepare(self, req: PlanRequest | None, a: PlanAnswer) -> tuple | None:
        """``(prepare(req, a),)``, or None (no hook, no trajectory, or the hook failed: the fast loop does it)."""
        if self.prepare is None or req is None or a.skipped or not a.has_trajectory:
            return None
        try:
            return (self.prepare(req, a),)
        except Exception:  # noqa: BLE001 - the fast loop then does the same work itself
            return None

    def take_prepared(self, answer_id: int) -> tuple | None:
        """``(result,)`` of :attr:`prepare` for the answer ``answer_id`` (once), or None when there is none."""
        with self._cv:
            if answer_id in self._prepared:
                return (self._prepared.pop(answer_id),)
        return None

    def submit(self, req: PlanRequest) -> None:
        """Hand ``req`` to the courier, which sends it after this step (class docstring); a request still held
        (one is outstanding) is replaced and answered ``skipped``. Never blocks on the child: a child busy with a
        long search stopped reading, and when requests were written to the pipe as they came it filled and the
        next send blocked the step until the search was done (1.5 s, ``experiments/moving_obstacles.py``, two
        spheres, N = 16, seed 1)."""
        if self._closed:
            raise WorkerFailed("the planner worker is closed")
        self._start()
        with self._cv:
            if self._failure:
                raise WorkerFailed(self._failure)
            if self._held is not None:
                self._answers.append(_skipped(self._held))
            self._held = req
        self._wake()

    def poll(self) -> list[PlanAnswer]:
        with self._cv:
            out = list(self._answers)
            self._answers.clear()
        return out

    def _next(self, timeout: float | None) -> PlanAnswer | None:
        """The next answer within ``timeout`` s (not from inside a step: the courier waits for :attr:`quiet`)."""
        with self._cv:
            self._cv.wait_for(lambda: self._answers or self._failure, timeout)
            if self._answers:
                return self._answers.popleft()
            if self._failure:
                raise WorkerFailed(self._failure)
            return None

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._proc is not None:
            self._wake()
            if self._courier is not None:
                self._courier.join(timeout=5.0)
            try:
                self._conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            self._proc.join(timeout=5.0)
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(timeout=5.0)
            self._conn.close()
            for fd in (self._wake_r, self._wake_w):
                try:
                    os.close(fd)
                except OSError:
                    pass
        _LIVE.discard(self)


EXECUTORS = {"inline": InlineExecutor, "thread": ThreadExecutor, "process": ProcessExecutor}


def make_executor(kind: str, planning: Planning):
    """The executor named ``kind`` (``inline``, ``thread`` or ``process``) for ``planning``."""
    return EXECUTORS[kind](planning)


__all__ = ["EXECUTORS", "FAST_LOOP_PRIORITY", "InlineExecutor", "ProcessExecutor", "StepWindow", "ThreadExecutor",
           "WorkerFailed", "fast_loop_priority", "make_executor"]
