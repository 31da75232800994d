"""The controller's fast step on the wall clock, with its planner worker busy beside it, thread vs process.

For N = 4, 16, 64, 128 links (1 m reach, the default sensor layout of
:func:`planner.world.scenario.make_scenario`) and the column of
:func:`planner.world.scenario.paper_column` (azimuth 0, 0.40 m out, radius 0.04 m,
from z = 0.48 m up) on the paper's semicircle, and for each ``--workers`` kind:

1. **Warm-up.** A lock-step closed loop (:func:`planner.runs.closed_loop.simulate`, every step waiting for its
   planning) of ``--warmup`` s builds the solvers the run needs (CasADi problems, numba kernels) into the
   shared :class:`planner.planning.solvers.SolverCache`, so a forked process worker inherits them.
2. **Wall-clock run.** A fresh :class:`planner.planning.controller.Controller` with
   ``ControlSettings(worker=...)``, its worker started and the arm taken at rest before the clock
   (:meth:`Controller.start_worker`, :meth:`Controller.begin`), is
   stepped every control period (10 ms) of real time for ``--seconds``
   against a :class:`planner.world.echoes.TimedEchoSimulator` of the static world (seeded), at the real time
   ``t`` since the start, each step ``wait=False``: the planning goes to the worker and its answers are adopted
   when they arrive. Tracking is perfect (the next measured configuration is the command). Only
   :meth:`Controller.step` is timed (``Command.compute_s``, the fast step's wall time; and its CPU time,
   ``time.thread_time()`` around the call, which preemption by other processes does not inflate: on a busy
   machine the CPU time is what the step costs, the wall time what it got); the simulator's poll and the sleep
   to the next period are not. A step that starts later than its period is a *late* step. The garbage
   collector's CPU time inside the steps (``gc.callbacks``) is reported as its share of the steps' CPU time;
   what was set up before the clock is left out of the collections (``gc.freeze``) and the interpreter's switch
   interval is :data:`planner.runs.closed_loop.FAST_LOOP_SWITCH_INTERVAL_S`, as the closed loop's wall clock
   runs.
3. **The worker's latency**: for every answer, request to arrival (``Controller.stats.planner_latency_s``; its
   resolution is the control period, the fast loop looks every step) and the planning's own wall time
   (``PlanAnswer.planner_s``, measured in the worker). ``busy`` is the fraction of steps with a request in
   flight.

4. **The peer** (issue 19): :class:`QPVelocityPeer`, a QP velocity controller as a practitioner would build it
   (Pinocchio Jacobians, coal distances from every link to 8 spheres along the column, daqp through qpsolvers),
   stepped once every control period of wall time (as the fast step) for ``--seconds`` along the same path in
   the same run, every step timed; the fast step's
   median and p99 over the peer's are printed per N and worker (``--no-peer`` leaves it out).

5. **Scheduling.** Both loops run in Linux's real-time class ``SCHED_FIFO`` where the system permits it, as
   :func:`planner.runs.closed_loop.simulate` runs the wall-clock loop
   (:class:`planner.planning.executors.fast_loop_priority`; the planner worker stays in ``SCHED_BATCH``); the
   table's ``scheduling`` column says which class each ran in; ``--normal-class`` runs them in the normal class.

Prints a markdown table (median, p99, p99.9 and max of the fast step in ms, wall and CPU; the GC's share; the
worker's latency median, p99 and max in ms; the answers adopted, stale and rejected; the fast loop's own brakes
and retreats) and, with ``--json FILE``, writes every number with the machine's load average before and after.

Run: ``python benchmarks/control_cycle.py [--n 4 16 64 128] [--workers thread process] [--seconds 6]
[--warmup 2] [--seed 0] [--no-peer] [--normal-class] [--layout sweep|all_round_tip] [--json FILE]``
(``--layout``: the static scenes' four-direction layout, the default, or the closed loop's all-round one with its tip
cap, twice the triplets)
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import sys
import time
from collections import Counter
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import qpsolvers

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.runs.closed_loop import FAST_LOOP_SWITCH_INTERVAL_S, simulate  # noqa: E402
from planner.planning.controller import Controller  # noqa: E402
from planner.planning.executors import fast_loop_priority  # noqa: E402
from planner.planning.settings import ControlSettings  # noqa: E402
from planner.model.obstacles import Column  # noqa: E402
from planner.planning.solvers import SolverCache  # noqa: E402
from planner.world.scenario import Scenario, make_scenario  # noqa: E402
import robots  # noqa: E402
from planner.world.echoes import TimedEchoSimulator  # noqa: E402
from planner.world.truth import World  # noqa: E402

#: summary columns (the markdown table's header, in order)
COLUMNS = ("N", "worker", "scheduling",
           "step median ms", "step p99 ms", "step p99.9 ms", "step max ms", "cpu median ms",
           "cpu p99 ms", "cpu p99.9 ms", "cpu max ms", "gc share", "planner median ms", "planner p99 ms",
           "planner max ms", "adopted", "stale", "rejected", "brakes", "retreats")


#: the sensor layouts ``--layout`` names: the static scenes' default and the closed loop's (robots.layout)
LAYOUTS = {"sweep": robots.SWEEP, "all_round_tip": robots.ALL_ROUND_TIP}


def column_scenario(n: int, layout: str = "sweep") -> Scenario:
    """The N-link arm (1 m reach, the sensor layout ``layout`` of :data:`LAYOUTS`, default the static scenes') and
    the column of :func:`planner.world.scenario.paper_column`."""
    column = Column(0.40, 0.0, 0.04, 0.48, 1.2, name="column")
    return make_scenario((column,), n_links=n, name=f"column N={n}", directions=LAYOUTS[layout])


def stats(seconds) -> dict:
    """Median, p99, p99.9 and max (ms) and the sample count."""
    ms = 1e3 * np.asarray(seconds, float)
    if not len(ms):
        return {"median_ms": math.nan, "p99_ms": math.nan, "p999_ms": math.nan, "max_ms": math.nan, "samples": 0}
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "p999_ms": float(np.percentile(ms, 99.9)), "max_ms": float(np.max(ms)), "samples": int(len(ms))}


def warm_up(sc: Scenario, cache, seconds: float, seed: int) -> np.ndarray:
    """A lock-step closed loop of ``seconds`` (builds the solvers into ``cache``); the start configuration."""
    with Controller.for_scenario(sc, solvers=cache, control=ControlSettings(worker="inline")) as ctl:
        q0 = ctl.planner.start(sc.path.point(sc.path.start)).q
        world = World(sc.obstacles)
        sim = TimedEchoSimulator(world, sc.arm, sc.triplets, sc.sensor, np.random.default_rng(seed))
        if seconds > 0:
            simulate(ctl, world, sim, q0, duration=seconds, score=False, clock="lockstep")
    return q0


def wall_clock(sc: Scenario, cache, q0: np.ndarray, worker: str, seconds: float, seed: int,
               realtime: bool = True) -> dict:
    """Step a controller with a ``worker`` every control period of real time for ``seconds`` (module docstring)."""
    world = World(sc.obstacles)
    sim = TimedEchoSimulator(world, sc.arm, sc.triplets, sc.sensor, np.random.default_rng(seed))
    with Controller.for_scenario(sc, solvers=cache, control=ControlSettings(worker=worker)) as ctl:
        dt = ctl.control.period
        n = int(math.ceil(seconds / dt))
        step_s, cpu_s, gc_s, late, busy = np.empty(n), np.empty(n), np.zeros(n), 0, 0
        gc_log: list[float] = []
        gc_start = [0.0]

        def on_gc(phase, info):  # CPU time of every collection, s
            if phase == "start":
                gc_start[0] = time.thread_time()
            else:
                gc_log.append(time.thread_time() - gc_start[0])

        gc.callbacks.append(on_gc)
        statuses: Counter = Counter()
        planner_s = []
        q = np.asarray(q0, float).copy()
        ctl.start_worker()  # as the closed loop's real-time clock does: the fork is not a step's
        ctl.begin(0.0, q)  # and the arm taken at rest before the clock
        gc.collect()
        prio = fast_loop_priority(realtime)  # as the closed loop's wall clock runs its loop
        gc.freeze()
        switch = sys.getswitchinterval()
        sys.setswitchinterval(min(switch, FAST_LOOP_SWITCH_INTERVAL_S))
        policy = prio.__enter__()
        start = time.perf_counter()
        t_prev = -math.inf
        for i in range(n):
            left = start + i * dt - time.perf_counter()
            if left > 0:
                time.sleep(left)
            elif i:
                late += 1
            t = max(time.perf_counter() - start, t_prev + 1e-6)
            t_prev = t
            readings = sim.poll(t, q)
            busy += bool(ctl._pending)
            k = len(gc_log)
            c0 = time.thread_time()
            cmd = ctl.step(t, q, readings)
            cpu_s[i] = time.thread_time() - c0
            gc_s[i] = sum(gc_log[k:])
            step_s[i] = cmd.compute_s
            statuses[str(cmd.status)] += 1
            q = cmd.q
        elapsed = time.perf_counter() - start
        prio.__exit__(None, None, None)
        sys.setswitchinterval(switch)
        gc.unfreeze()
        gc.callbacks.remove(on_gc)
        st = ctl.stats
        planner_s = [a for a in st.planner_latency_s]
        out = {"worker": worker, "scheduling": policy, "steps": n, "late_steps": late, "elapsed_s": elapsed,
               "step": stats(step_s), "step_cpu": stats(cpu_s), "gc_in_steps": stats(gc_s[gc_s > 0]),
               "gc_share": float(gc_s.sum() / max(cpu_s.sum(), 1e-12)), "planner_latency": stats(planner_s),
               "requests": st.requests, "adopted": st.adopted, "stale": st.stale, "rejected": st.rejected,
               "hazards": st.hazards, "brakes": st.brakes, "retreats": st.retreats, "busy_fraction": busy / n,
               "path_deg_reached": float(np.degrees(ctl.s)), "statuses": dict(statuses),
               "horizon_samples_max": ctl.horizon.max_samples}
    return out


# --------------------------------------------------------------------------- the peer (issue 19)
#: the peer's name in the table's ``worker`` column
PEER = "QP velocity peer"


class QPVelocityPeer:
    """A QP velocity controller as a practitioner would build it, the peer of the fast step.

    Every control period ``dt`` (s), at ``q`` (rad): Pinocchio's kinematics, the tip's translation Jacobian
    ``J`` (3, nv) and every collision capsule's placement; coal's distance ``d`` (m), witness points and normal
    ``n`` from each link capsule to each of the ``spheres`` (S, 4) rows ``(c, r)``; then one QP (daqp through
    qpsolvers) in the joint velocity ``v`` (rad/s)

        minimise    |J v - v_tip|^2 + damping |v|^2,      v_tip = gain (x_target - x_tip) / dt   (m/s)
        subject to  -n^T J_p v <= xi (d - d_safe) / dt    (a velocity damper per link and sphere within the
                                                           influence distance (0.15 m), J_p the witness
                                                           point's Jacobian),   |v| <= v_max

    and the command ``q + v dt``. It keeps no polynomial shape and no sensing: it is the cost a user would pay
    for a reactive controller built from the general-purpose tools, timed step by step in the same run.
    """

    def __init__(self, arm, spheres: np.ndarray, *, d_safe: float = 0.03, xi: float = 0.5, gain: float = 0.5,
                 damping: float = 1e-4, influence: float = 0.15):
        self.arm, self.model = arm, arm.model
        self.data = self.model.createData()
        self.gmodel = arm.collision_model
        self.gdata = pin.GeometryData(self.gmodel)
        self.tip = self.model.getFrameId(arm.tip_frame)
        self.spheres = [(coal.Sphere(float(r)), coal.Transform3s(np.eye(3), np.asarray(c, float)))
                        for *c, r in np.asarray(spheres, float)]
        self.d_safe, self.xi, self.gain, self.damping, self.influence = d_safe, xi, gain, damping, influence
        self.vmax = np.asarray(arm.limits.velocity, float)
        self._req, self._res = coal.DistanceRequest(), coal.DistanceResult()

    def step(self, q: np.ndarray, target: np.ndarray, dt: float) -> np.ndarray:
        """The next command (rad) from ``q`` toward the tip ``target`` (m), one period ``dt`` (s) ahead."""
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        pin.updateGeometryPlacements(model, data, self.gmodel, self.gdata)
        J = pin.getFrameJacobian(model, data, self.tip, pin.LOCAL_WORLD_ALIGNED)[:3]
        v_tip = self.gain * (np.asarray(target) - data.oMf[self.tip].translation) / dt
        G, h = [np.zeros(model.nv)], [0.0]  # a void row: the QP has one even with no obstacle near
        for k, go in enumerate(self.gmodel.geometryObjects):
            M = self.gdata.oMg[k]
            link = coal.Transform3s(M.rotation, M.translation)
            Jj = None
            for sph, Ms in self.spheres:
                self._res.clear()
                d = coal.distance(go.geometry, link, sph, Ms, self._req, self._res)
                if d > self.influence:  # a damper acts only within its influence distance
                    continue
                if Jj is None:
                    Jj = pin.getJointJacobian(model, data, go.parentJoint, pin.LOCAL_WORLD_ALIGNED)
                    o = data.oMi[go.parentJoint].translation
                p = self._res.getNearestPoint1()
                nrm = self._res.getNearestPoint2() - p
                nrm = nrm / max(float(np.linalg.norm(nrm)), 1e-12)
                r = p - o
                Jp = Jj[:3] - np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]]) @ Jj[3:]
                G.append(nrm @ Jp)  # the distance shrinks at n^T J_p v
                h.append(self.xi * (d - self.d_safe) / dt)
        P = J.T @ J + self.damping * np.eye(model.nv)
        v = qpsolvers.solve_qp(P, -J.T @ v_tip, np.array(G), np.array(h), lb=-self.vmax, ub=self.vmax,
                               solver="daqp")
        if v is None:  # infeasible (the start inside a damper's band): hold
            v = np.zeros(model.nv)
        return pin.integrate(model, q, v * dt)


def column_spheres(column: Column, count: int = 8) -> np.ndarray:
    """``count`` spheres of the column's radius along its axis from its lower end up, (count, 4) m: the obstacle
    the peer keeps clear of."""
    z = column.bottom_z + column.radius + np.arange(count) * 2.0 * column.radius
    return np.column_stack([np.full(count, column.x), np.full(count, column.y), z, np.full(count, column.radius)])


def peer_run(sc: Scenario, q0: np.ndarray, seconds: float, realtime: bool = True) -> dict:
    """The peer stepped ``seconds / dt`` times along the path at the planner's nominal speed (tip targets from
    the path parameter advancing at ``settings.seconds_per_degree``), one step every control period of wall
    time as the fast step is (a step run right after the last one finds the caches warm: a much shorter time
    than the same step a period later); every step timed (wall and CPU), in the same scheduling class as the
    fast step (``realtime``)."""
    column = sc.obstacles[0]
    peer = QPVelocityPeer(sc.arm, column_spheres(column), d_safe=sc.settings.margin)
    dt = ControlSettings().period
    n = int(math.ceil(seconds / dt))
    rate = math.radians(1.0) / sc.settings.seconds_per_degree  # rad of path parameter per s
    step_s, cpu_s = np.empty(n), np.empty(n)
    q = np.asarray(q0, float).copy()
    s0 = float(sc.path.start)
    sign = 1.0 if sc.path.stop >= sc.path.start else -1.0
    with fast_loop_priority(realtime) as policy:
        start = time.perf_counter()
        for i in range(n):
            target = sc.path.point(s0 + sign * rate * (i + 1) * dt)
            left = start + i * dt - time.perf_counter()  # paced as the fast step is: one step per period
            if left > 0:
                time.sleep(left)
            t0, c0 = time.perf_counter(), time.thread_time()
            q = peer.step(q, target, dt)
            cpu_s[i] = time.thread_time() - c0
            step_s[i] = time.perf_counter() - t0
    world = World(sc.obstacles)
    return {"worker": PEER, "scheduling": policy, "steps": n, "step": stats(step_s), "step_cpu": stats(cpu_s),
            "true_clearance_m": float(world.clearance(sc.arm, q, 0.0)),
            "tip_error_m": float(np.linalg.norm(sc.arm.tip_position(q) - sc.path.point(s0 + sign * rate * n * dt)))}


def run_links(n: int, workers, seconds: float, warmup: float, seed: int, peer: bool = True,
              realtime: bool = True, layout: str = "sweep") -> list[dict]:
    sc = column_scenario(n, layout)
    cache = SolverCache.for_scenario(sc)
    t0 = time.perf_counter()
    q0 = warm_up(sc, cache, warmup, seed)
    setup = time.perf_counter() - t0
    rows = []
    for w in workers:
        r = wall_clock(sc, cache, q0, w, seconds, seed, realtime)
        r.update({"N": n, "setup_s": setup})
        rows.append(r)
    if peer:
        r = peer_run(sc, q0, seconds, realtime)
        r.update({"N": n, "setup_s": 0.0})
        rows.append(r)
    return rows


def summary_row(r: dict) -> dict:
    """The table's row of a run: the fast step's (or the peer's) latency; the worker's columns for a worker run,
    NaN and "-" for the peer (no worker, no answers)."""
    row = {"N": r["N"], "worker": r["worker"], "scheduling": r.get("scheduling", "normal"),
           "step median ms": r["step"]["median_ms"],
           "step p99 ms": r["step"]["p99_ms"], "step p99.9 ms": r["step"]["p999_ms"],
           "step max ms": r["step"]["max_ms"], "cpu median ms": r["step_cpu"]["median_ms"],
           "cpu p99 ms": r["step_cpu"]["p99_ms"], "cpu p99.9 ms": r["step_cpu"]["p999_ms"],
           "cpu max ms": r["step_cpu"]["max_ms"]}
    if r["worker"] == PEER:
        return {**row, "gc share": math.nan, "planner median ms": math.nan, "planner p99 ms": math.nan,
                "planner max ms": math.nan, "adopted": "-", "stale": "-", "rejected": "-", "brakes": "-",
                "retreats": "-"}
    return {**row, "gc share": r["gc_share"], "planner median ms": r["planner_latency"]["median_ms"],
            "planner p99 ms": r["planner_latency"]["p99_ms"], "planner max ms": r["planner_latency"]["max_ms"],
            "adopted": r["adopted"], "stale": r["stale"], "rejected": r["rejected"], "brakes": r["brakes"],
            "retreats": r.get("retreats", "-")}


def peer_ratios(rows: list[dict]) -> list[dict]:
    """Per N and worker, the fast step's median and p99 over the peer's in the same run (< 1: the fast step is
    quicker)."""
    peers = {r["N"]: r for r in rows if r["worker"] == PEER}
    return [{"N": r["N"], "worker": r["worker"], "median_ratio": r["step median ms"] / peers[r["N"]]["step median ms"],
             "p99_ratio": r["step p99 ms"] / peers[r["N"]]["step p99 ms"]}
            for r in rows if r["worker"] != PEER and r["N"] in peers]


def _cell(v) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.3g}"
    return str(v)


def markdown(rows: list[dict], columns) -> str:
    lines = ["| " + " | ".join(columns) + " |", "| " + " | ".join("---" for _ in columns) + " |"]
    lines += ["| " + " | ".join(_cell(r[c]) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def _finite(x):
    """``x`` with NaN and infinities as None (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[4, 16, 64, 128], help="links (default 4 16 64 128)")
    ap.add_argument("--workers", nargs="+", default=["thread", "process"], choices=["thread", "process"],
                    help="planner workers to compare (default thread process)")
    ap.add_argument("--seconds", type=float, default=6.0, help="wall-clock run per worker, s (default 6)")
    ap.add_argument("--warmup", type=float, default=2.0, help="lock-step warm-up building the solvers, s (default 2)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the simulator (board phases, sensor noise)")
    ap.add_argument("--no-peer", action="store_true", help="leave out the QP velocity controller (the peer)")
    ap.add_argument("--normal-class", action="store_true",
                    help="run the loops in the normal scheduling class (default: SCHED_FIFO where permitted, as "
                         "the closed loop's wall clock runs)")
    ap.add_argument("--layout", default="sweep", choices=sorted(LAYOUTS),
                    help="sensor layout: sweep (the static scenes' four directions, 48 triplets; default) or "
                         "all_round_tip (the closed loop's, 101 triplets)")
    ap.add_argument("--json", default=None, help="also write every number to this JSON file")
    args = ap.parse_args(argv)
    if args.seconds <= 0 or args.warmup < 0:
        ap.error("--seconds must be > 0 and --warmup >= 0")
    load_before = list(os.getloadavg())
    results = []
    for n in args.n:
        for r in run_links(n, args.workers, args.seconds, args.warmup, args.seed, peer=not args.no_peer,
                           realtime=not args.normal_class, layout=args.layout):
            results.append(r)
            if r["worker"] == PEER:
                print(f"N={n} {r['worker']}: {r['steps']} steps, true clearance at the end "
                      f"{r['true_clearance_m']:.3f} m, tip {1e3 * r['tip_error_m']:.1f} mm from the path", flush=True)
                continue
            print(f"N={n} {r['worker']}: {r['steps']} steps ({r['late_steps']} late), path reached "
                  f"{r['path_deg_reached']:.1f} deg, statuses {r['statuses']}, requests {r['requests']}, "
                  f"busy {r['busy_fraction']:.0%}, setup {r['setup_s']:.1f} s", flush=True)
    rows = [summary_row(r) for r in results]
    print()
    print(markdown(rows, COLUMNS))
    ratios = peer_ratios(rows)
    for x in ratios:
        print(f"N={x['N']} {x['worker']}: fast step median / peer's {x['median_ratio']:.2f}, "
              f"p99 / peer's {x['p99_ratio']:.2f}")
    payload = {"seconds": args.seconds, "warmup": args.warmup, "seed": args.seed, "links": args.n,
               "layout": args.layout,
               "workers": args.workers, "cpu_count": os.cpu_count(), "load_average_before": load_before,
               "load_average_after": list(os.getloadavg()), "columns": list(COLUMNS), "rows": rows,
               "peer_ratios": ratios, "runs": results}
    print(f"\nload average before {load_before}, after {payload['load_average_after']}")
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(_finite(payload), indent=2))
        print(f"\nwritten to {out}")
    return payload


if __name__ == "__main__":
    main()
