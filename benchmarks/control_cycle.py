"""Control-step latency of the reactive controller, beside the IK alone and one Ruckig update alone.

For N = 4, 16, 64 links (1 m reach, the default sensor layout of
:func:`planner.world.scenario.make_scenario`) and the column of
:func:`planner.world.scenario.paper_column` (azimuth 0, 0.40 m out, radius 0.04 m,
from z = 0.48 m up) on the paper's semicircle:

1. **Record.** The closed loop (:func:`planner.runs.closed_loop.simulate`, lock-step, a
   :class:`planner.world.echoes.TimedEchoSimulator` of the static world, seeded) runs
   for ``--seconds`` and every control period's input to the controller,
   ``(t, q_measured, readings)``, is kept. The solvers this builds (CasADi
   problems, numba) stay in the :class:`planner.planning.solvers.SolverCache`.
2. **Replay.** A fresh :class:`planner.planning.controller.Controller` sharing that cache
   is fed exactly those inputs, ``--repeat`` times; only
   :meth:`Controller.step` is timed (the simulator is not run). Each replayed
   command is compared with the recorded next measurement (tracking is
   perfect, so they must agree: ``replay_max_dq``). A step is an *IK step*
   when it ran the IK (every ``ik_period``, unless a saturated triplet
   holds it); the others are *in-between* steps (sensing, sampling the
   trajectory).
3. **Baselines, interleaved.** After every replayed step, in an order that
   rotates step by step, one sample of each baseline runs, so the three
   share the machine's state sample by sample:

   * ``IK alone``: the free-mode :class:`planner.ik.PolynomialIK` of a
     controller of its own (``controller.planner.solvers.get("free", 0)``,
     built like the replayed controller's but not shared with it: the
     structured solver reuses its last chain when started from its last
     answer, so a shared one would change the replayed solves) solving the next path
     target warm-started from its previous answer (``q_init``), the targets
     one IK period apart at the nominal path rate (one degree), back and forth
     along the path, as the controller's free steps do;
   * ``Ruckig alone``: one online ``ruckig.Ruckig(n, period).update`` with the
     controller's limits (the arm's velocity, acceleration and jerk limits)
     towards a moving target: the free-IK path at the nominal rate, its slope
     as target velocity (within 90 % of the limit), back and forth, each
     update's output passed to the next input.

Prints a markdown table (medians, p99s and maxima in ms; ``step/IK`` and
``step/Ruckig`` are ratios of medians) and one detail table per N; with
``--json FILE`` writes every number. Wall times depend on the machine; the
ratios are what compares across machines.

Run: ``python benchmarks/control_cycle.py [--n 4 16 64] [--seconds 6] [--repeat 3] [--seed 0] [--json FILE]``
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np
import ruckig
from tqdm.auto import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planner.runs.closed_loop import simulate  # noqa: E402
from planner.planning.controller import Controller  # noqa: E402
from planner.model.obstacles import Column  # noqa: E402
from planner.planning.solvers import SolverCache  # noqa: E402
from planner.world.scenario import Scenario, make_scenario  # noqa: E402
from planner.world.echoes import TimedEchoSimulator  # noqa: E402
from planner.world.truth import World  # noqa: E402

#: summary columns (the markdown table's header, in order)
COLUMNS = ("N", "step median ms", "step p99 ms", "step max ms", "IK-step median ms", "between median ms",
           "IK median ms", "Ruckig median ms", "step/IK", "step/Ruckig", "IK-step/IK")


def column_scenario(n: int) -> Scenario:
    """The N-link arm (1 m reach, default layout) and the column of :func:`planner.world.scenario.paper_column`."""
    column = Column(0.40, 0.0, 0.04, 0.48, 1.2, name="column")
    return make_scenario((column,), n_links=n, name=f"column N={n}")


def make_controller(sc: Scenario, cache) -> Controller:
    return Controller.for_scenario(sc, solvers=cache)


class RecordingSimulator:
    """A simulator that keeps, per poll (one per control period), ``(t, q, readings)`` as handed to the controller."""

    def __init__(self, inner):
        self.inner = inner
        self.log: list[tuple[float, np.ndarray, list]] = []

    def poll(self, t: float, q: np.ndarray):
        readings = self.inner.poll(t, q)
        self.log.append((float(t), np.array(q, float), list(readings)))
        return readings


def record(sc: Scenario, cache, seconds: float, seed: int):
    """Run the closed loop for ``seconds`` and return its per-period inputs, the run and the start configuration."""
    ctl = make_controller(sc, cache)
    q0 = ctl.planner.start(sc.path.point(sc.path.start)).q
    world = World(sc.obstacles)
    sim = RecordingSimulator(TimedEchoSimulator(world, sc.arm, sc.triplets, sc.sensor, np.random.default_rng(seed)))
    run = simulate(ctl, world, sim, q0, duration=seconds, clock="lockstep", progress=f"record N={sc.arm.nv - 1}",
                   score=False)
    return sim.log, run, q0


def free_path(ctl: Controller, q0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Path parameters one IK period apart at the nominal rate, and the free IK along them (warm-started)."""
    path, c = ctl.path, ctl.control
    ds = ctl.rate * c.ik_period
    m = int(math.floor(abs(path.stop - path.start) / ds)) + 1
    s = path.start + ctl.direction * ds * np.arange(m)
    free = ctl.planner.solvers.get("free", 0)
    qs, q = [], q0
    for si in s:
        r = free.solve(np.asarray(path.point(si), float), (), q_init=q)
        if not r.success:
            raise RuntimeError(f"free IK failed along the path at {math.degrees(si):.1f} deg: {r.message}")
        q = r.q
        qs.append(q)
    return s, np.array(qs)


def back_and_forth(m: int, k: int) -> int:
    """Index ``k`` of the sequence 0, 1, .., m-1, m-2, .., 1, 0, 1, .. (m >= 2)."""
    p = 2 * (m - 1)
    j = k % p
    return j if j < m else p - j


class IKAlone:
    """The free-mode IK along the path targets, warm-started from its previous answer."""

    def __init__(self, ctl: Controller, s: np.ndarray, q0: np.ndarray):
        self.solver = ctl.planner.solvers.get("free", 0)
        self.targets = np.asarray(ctl.path.point(s), float)
        self.q, self.k, self.failures = q0, 0, 0

    def sample(self) -> None:
        target = self.targets[back_and_forth(len(self.targets), self.k)]
        self.k += 1
        r = self.solver.solve(target, (), q_init=self.q)
        if r.success:
            self.q = r.q
        else:
            self.failures += 1


class RuckigAlone:
    """One online Ruckig update per sample towards the free-IK path moving at the nominal rate."""

    def __init__(self, ctl: Controller, q_path: np.ndarray):
        n, c, lim = ctl.arm.nv, ctl.control, ctl.limits
        sub = int(round(c.ik_period / c.period))
        # the path at control-period spacing (linear between the IK waypoints), back and forth
        f = np.linspace(0.0, len(q_path) - 1, sub * (len(q_path) - 1) + 1)
        self.q = np.array([np.interp(f, np.arange(len(q_path)), q_path[:, j]) for j in range(n)]).T
        v = np.gradient(self.q, c.period, axis=0)
        self.v = np.clip(v, -0.9 * lim.velocity, 0.9 * lim.velocity)
        self.otg = ruckig.Ruckig(n, c.period)
        self.inp = ruckig.InputParameter(n)
        self.out = ruckig.OutputParameter(n)
        self.inp.max_velocity = lim.velocity.tolist()
        self.inp.max_acceleration = lim.acceleration.tolist()
        self.inp.max_jerk = lim.jerk.tolist()
        self.inp.current_position = self.q[0].tolist()
        self.inp.current_velocity = [0.0] * n
        self.inp.current_acceleration = [0.0] * n
        # the target of every sample, prepared outside the timed update
        m = len(self.q)
        self.targets = [(self.q[i].tolist(), (self.v[i] if k < m else -self.v[i]).tolist())
                        for k, i in ((k, back_and_forth(m, k)) for k in range(2 * (m - 1)))]
        self.k, self.failures = 0, 0
        self.ok = (ruckig.Result.Working, ruckig.Result.Finished)

    def prepare(self) -> None:
        pos, vel = self.targets[self.k % len(self.targets)]
        self.k += 1
        self.inp.target_position = pos
        self.inp.target_velocity = vel

    def update(self) -> None:
        """The timed part: one update (the output becomes the next input in :meth:`finish`)."""
        self.res = self.otg.update(self.inp, self.out)

    def finish(self) -> None:
        if self.res not in self.ok:
            self.failures += 1
        self.out.pass_to_input(self.inp)


def stats(seconds: np.ndarray) -> dict:
    """Median, p99 and max (ms) and the sample count."""
    ms = 1e3 * np.asarray(seconds, float)
    if not len(ms):
        return {"median_ms": math.nan, "p99_ms": math.nan, "max_ms": math.nan, "samples": 0}
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)), "max_ms": float(np.max(ms)),
            "samples": int(len(ms))}


def profile_replay(sc: Scenario, cache, log, top: int = 25) -> str:
    """One more replay (untimed) under cProfile: the ``top`` functions by cumulative time, as text."""
    import cProfile
    import io
    import pstats

    ctl = make_controller(sc, cache)
    prof = cProfile.Profile()
    prof.enable()
    for t, q, readings in log:
        ctl.step(t, q, readings)
    prof.disable()
    buf = io.StringIO()
    pstats.Stats(prof, stream=buf).sort_stats("cumulative").print_stats(top)
    return buf.getvalue()


def run_links(n: int, seconds: float, repeat: int, seed: int, profile: int = 0) -> dict:
    t_setup = time.perf_counter()
    sc = column_scenario(n)
    cache = SolverCache.for_scenario(sc)
    log, run, q0 = record(sc, cache, seconds, seed)
    t_record = time.perf_counter() - t_setup
    # the baselines get solvers of their own: the structured solver reuses its last chain when started from its
    # last answer, so sharing the controller's would change the controller's solves (by rounding, and their cost)
    probe = make_controller(sc, SolverCache.for_scenario(sc, private=True))
    s_path, q_path = free_path(probe, q0)
    ik = IKAlone(probe, s_path, q_path[0])
    rk = RuckigAlone(probe, q_path)
    t_setup = time.perf_counter() - t_setup

    n_built = len(cache)
    steps = len(log)
    step_t = np.empty((repeat, steps))
    is_ik = np.zeros((repeat, steps), bool)
    ik_t = np.empty(repeat * steps)
    rk_t = np.empty(repeat * steps)
    max_dq = 0.0
    statuses: Counter = Counter()
    bar = tqdm(total=repeat * steps, desc=f"replay N={n}", leave=False)
    for rep in range(repeat):
        ctl = make_controller(sc, cache)
        gc.collect()
        for i, (t, q, readings) in enumerate(log):
            k = rep * steps + i
            for j in range(3):  # rotate the order sample by sample
                what = (k + j) % 3
                if what == 0:
                    t0 = time.perf_counter()
                    cmd = ctl.step(t, q, readings)
                    step_t[rep, i] = time.perf_counter() - t0
                elif what == 1:
                    t0 = time.perf_counter()
                    ik.sample()
                    ik_t[k] = time.perf_counter() - t0
                else:
                    rk.prepare()
                    t0 = time.perf_counter()
                    rk.update()
                    rk_t[k] = time.perf_counter() - t0
                    rk.finish()
            is_ik[rep, i] = ctl._t_ik == t  # the step ran the IK
            if rep == 0:
                statuses[cmd.status] += 1
            if i + 1 < steps:
                max_dq = max(max_dq, float(np.max(np.abs(cmd.q - log[i + 1][1]))))
            bar.update()
    bar.close()
    built = len(cache)
    prof = profile_replay(sc, cache, log, profile) if profile else None
    all_s = stats(step_t.ravel())
    ik_s = stats(step_t[is_ik])
    between = stats(step_t[~is_ik])
    ik_alone, rk_alone = stats(ik_t), stats(rk_t)
    return {
        "N": n, "seconds": seconds, "repeat": repeat, "steps_per_repeat": steps,
        "setup_s": t_setup, "record_s": t_record,
        "path_deg_reached": float(np.degrees(run.s[-1])), "statuses": dict(statuses),
        "readings": int(sum(len(r) for _, _, r in log)), "replay_max_dq": max_dq,
        "step": all_s, "ik_steps": ik_s, "between_steps": between, "ik_alone": ik_alone, "ruckig_alone": rk_alone,
        "ik_alone_failures": ik.failures, "ruckig_failures": rk.failures,
        "solvers": [f"{kind} k={k}" for kind, k in cache.problems], "solvers_built_in_replay": built - n_built,
        "profile": prof,
        "ratios": {"step/IK": all_s["median_ms"] / ik_alone["median_ms"],
                   "step/Ruckig": all_s["median_ms"] / rk_alone["median_ms"],
                   "IK-step/IK": ik_s["median_ms"] / ik_alone["median_ms"]},
    }


def summary_row(r: dict) -> dict:
    return {"N": r["N"], "step median ms": r["step"]["median_ms"], "step p99 ms": r["step"]["p99_ms"],
            "step max ms": r["step"]["max_ms"], "IK-step median ms": r["ik_steps"]["median_ms"],
            "between median ms": r["between_steps"]["median_ms"], "IK median ms": r["ik_alone"]["median_ms"],
            "Ruckig median ms": r["ruckig_alone"]["median_ms"], "step/IK": r["ratios"]["step/IK"],
            "step/Ruckig": r["ratios"]["step/Ruckig"], "IK-step/IK": r["ratios"]["IK-step/IK"]}


def _cell(v) -> str:
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.3g}"
    return str(v)


def markdown(rows: list[dict], columns) -> str:
    lines = ["| " + " | ".join(columns) + " |", "| " + " | ".join("---" for _ in columns) + " |"]
    lines += ["| " + " | ".join(_cell(r[c]) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def detail(r: dict) -> str:
    rows = [{"what": name, **r[key]} for name, key in (
        ("all steps", "step"), ("IK steps", "ik_steps"), ("in-between steps", "between_steps"),
        ("IK alone", "ik_alone"), ("Ruckig update alone", "ruckig_alone"))]
    return markdown(rows, ("what", "median_ms", "p99_ms", "max_ms", "samples"))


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
    ap.add_argument("--n", type=int, nargs="+", default=[4, 16, 64], help="links (default 4 16 64)")
    ap.add_argument("--seconds", type=float, default=6.0, help="closed-loop time recorded and replayed (default 6)")
    ap.add_argument("--repeat", type=int, default=3, help="replays of the recording (default 3)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the simulator (board phases, sensor noise)")
    ap.add_argument("--profile", type=int, default=0, metavar="K",
                    help="after the timed replays, one more under cProfile: print its K top functions")
    ap.add_argument("--json", default=None, help="also write every number to this JSON file")
    args = ap.parse_args(argv)
    if args.seconds <= 0 or args.repeat < 1:
        ap.error("--seconds must be > 0 and --repeat >= 1")
    results = []
    for n in args.n:
        r = run_links(n, args.seconds, args.repeat, args.seed, args.profile)
        results.append(r)
        print(f"N={n}: {r['steps_per_repeat']} steps x {args.repeat}, path reached {r['path_deg_reached']:.1f} deg, "
              f"statuses {r['statuses']}, {r['readings']} readings, replay max |dq| {r['replay_max_dq']:.2g} rad, "
              f"solvers {r['solvers']} ({r['solvers_built_in_replay']} built during the replays), "
              f"setup {r['setup_s']:.1f} s (record {r['record_s']:.1f} s)", flush=True)
    rows = [summary_row(r) for r in results]
    print()
    print(markdown(rows, COLUMNS))
    for r in results:
        print(f"\nN={r['N']}\n")
        print(detail(r))
        if r["profile"]:
            print(f"\nN={r['N']}: one replay under cProfile (untimed)\n{r['profile']}")
    payload = {"seconds": args.seconds, "repeat": args.repeat, "seed": args.seed, "links": args.n,
               "columns": list(COLUMNS), "rows": rows, "runs": results}
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps(_finite(payload), indent=2))
        print(f"\nwritten to {out}")
    return payload


if __name__ == "__main__":
    main()
