"""The offline run: a scenario's echo simulator (the scene) feeding a path planner (no scene).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from planner.planning.path_planner import PathPlanner, PlannedPath
from planner.planning.settings import DEFAULT_MODE, Mode, check_mode
from planner.planning.solvers import SolverCache
from planner.runs import reuse
from planner.world.echoes import EchoSimulator
from planner.world.scenario import Scenario


def plan(
    scenario: Scenario,
    mode: Mode | str = DEFAULT_MODE,
    *,
    n_waypoints: int | None = None,
    seed: int | None = 0,
    solvers: SolverCache | None = None,
    progress: bool = False,
    simulator: EchoSimulator | None = None,
) -> PlannedPath:
    """Simulate the scenario: its :class:`EchoSimulator` (the truth, :attr:`Scenario.world`) feeds a
    :class:`PathPlanner` (no scene).

    ``seed`` seeds the sensor noise (None: noise-free, ranges rounded to the tick). Inside
    :func:`planner.runs.reuse.reusing_plans` an identical earlier plan (same scenario content, mode, waypoints
    and seed, the default simulator) is returned as a copy instead of planned again.
    """
    mode = check_mode(mode)
    n = n_waypoints or scenario.n_waypoints
    key = reuse.fingerprint("plan", scenario, mode, n, seed) if simulator is None else None
    earlier = reuse.lookup(key)
    if earlier is not None:
        return earlier
    sim = simulator or EchoSimulator(scenario.world, scenario.arm, scenario.triplets, scenario.sensor,
                                     None if seed is None else np.random.default_rng(seed))
    planner = PathPlanner(scenario.arm, scenario.path, mode, settings=scenario.settings, known=scenario.known,
                          sensor=scenario.sensor, solvers=solvers)
    p = replace(planner.run(sim.fire, n, progress=f"{scenario.name} [{mode}]" if progress else False),
                scenario_name=scenario.name)
    reuse.store(key, p)
    return p

