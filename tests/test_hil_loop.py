"""The board in the loop: the controller closed through simulated Unos (planner.runs.closed_loop.simulate_hil).

Every trigger of the unmodified firmware asks for the range its sensor measures at that board time; the
controller gets the firmware's frames through the project's line classifier, at the first control period
after each frame's last byte. Skipped when the simulated board is not built (``make firmware``), except with
``CI=true``, where that fails (as ``tests/sensing/test_hil.py``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest

from planner.evaluation.metrics import realtime_metrics
from planner.runs.closed_loop import simulate_hil
from planner.planning.settings import ControlSettings
from planner.planning.controller import Controller
from planner.world.scenario import paper_column
from planner.sensing.protocol import MICROS_TICK_US
from planner.world.echoes import TimedEchoSimulator
from planner.world.truth import World
from tests.closed_loop_checks import assert_limits, require_firmware
from planner.planning.solvers import SolverCache

pytestmark = pytest.mark.firmware

# one micros() tick plus the Timer0 interrupt (80 cycles) that may delay one edge (tests/sensing/test_hil.py)
ECHO_TOL_US = MICROS_TICK_US + 5.0
# the link-2/3 triplets that look along the path (+azimuth) and see the column of the paper scenario
# from about -35 deg of azimuth on; the last one sees nothing there (its sensors time out)
FACING = ("tri_2_125_left", "tri_2_208_left", "tri_3_42_left", "tri_3_125_left")


@pytest.fixture(scope="module")
def firmware():
    require_firmware()


@pytest.fixture(scope="module")
def column():
    return paper_column()


def _controller(sc, azimuth_deg: float, **control):
    """A controller of ``sc`` whose path starts at ``azimuth_deg``, and the start configuration there."""
    ctl = Controller.for_scenario(sc, solvers=SolverCache.for_scenario(sc), control=ControlSettings(**control) if control else None)
    ctl.s = math.radians(azimuth_deg)
    return ctl, ctl.planner.start(sc.path.point(ctl.s)).q


def _spy(ctl, fail_at: int | None = None):
    """Record every step's readings (and the echo_sim children alive then); raise at step ``fail_at``."""
    log = {"readings": [], "children": set()}
    step = ctl.step

    def spied(t, q, readings=(), *, wait=False):
        if fail_at is not None and len(log["readings"]) == fail_at:
            raise RuntimeError("a failure inside the loop")
        log["readings"].append((t, list(readings)))
        log["children"] |= set(_echo_sim_children())
        log.setdefault("waits", []).append(wait)
        return step(t, q, readings, wait=wait)

    ctl.step = spied
    return log


def _echo_sim_children() -> list[int]:
    """Child processes of this process running echo_sim (zombies included)."""
    me, out = os.getpid(), []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            stat = Path(f"/proc/{d}/stat").read_text()
        except OSError:
            continue
        comm, rest = stat[stat.index("(") + 1: stat.rindex(")")], stat[stat.rindex(")") + 2:].split()
        if int(rest[1]) == me and comm.startswith("echo_sim"):
            out.append(int(d))
    return out


def test_column_closed_through_four_boards(firmware, column):
    world = World(column.obstacles)
    ctl, q0 = _controller(column, -35.0)
    log = _spy(ctl)
    run = simulate_hil(ctl, world, q0, duration=1.5, frames=FACING)
    info = run.info
    assert len(run.t) == 150 and info["boards"] == 4
    assert all(log["waits"]) and info["clock"] == "lockstep" and run.stepped.all()  # co-simulation: lock-step
    assert all(n > 0 for n in info["frames_per_board"]), info
    assert info["frames"] == sum(info["frames_per_board"]) and info["reader_bad"] == 0
    # three queries a frame (the last cycle of each board may be cut by the end of the run)
    assert 3 * info["frames"] <= info["queries"] <= 3 * (info["frames"] + 4)
    # what the boards sent is what the controller got, each frame once, at or after its board time
    delivered = [r for _, rs in log["readings"] for r in rs]
    assert run.n_readings == len(delivered) > 0 and info["frames"] - run.n_readings <= 4
    assert {r.frame for r in delivered} == set(FACING)
    for t, rs in log["readings"]:
        assert all(t - ctl.control.period < r.t <= t for r in rs)
    lat = info["latency_ms"]
    assert 0 < lat["median"] <= lat["p99"] <= lat["max"] < ctl.control.period * 1e3  # below a frame period too
    # the column comes into range: the sensed model has spheres, and none before the first reading
    first = next(i for i, (_, rs) in enumerate(log["readings"]) if rs)
    assert np.all(run.model_size[:first] == 0) and run.model_size.max() > 0
    assert "avoiding" in run.status and np.nanmin(run.true_clearance) > 0.0
    assert run.s[-1] > run.s[0]
    assert_limits(run, ctl.limits)
    print(f"\n4 boards, 1.5 s: {info}")


def test_frame_ranges_agree_with_the_timed_simulator(firmware, column):
    """The arm (nearly) still: each board's echo times are the noise-free ones of the pure-Python simulator of
    the same pose, within the firmware's tick; the frame period is the controller's FirmwareTiming's."""
    world = World(column.obstacles)
    frames = ("tri_2_125_left", "tri_2_208_left", "tri_1_42_right")  # partial, all three, none
    ctl, q0 = _controller(column, -30.0, path_rate=1e-6)
    log = _spy(ctl)
    run = simulate_hil(ctl, world, q0, duration=1.0, frames=frames)
    assert np.max(np.abs(run.q - q0)) < 1e-5  # the same static pose throughout
    sim = TimedEchoSimulator(world, column.arm, frames, column.sensor, rng=None, timing=ctl.timing)
    expect = {}
    for r in sim.poll(1.0, q0):
        expect.setdefault(r.frame, []).append(r)
    got = {}
    for _, rs in log["readings"]:
        for r in rs:
            got.setdefault(r.frame, []).append(r)
    assert set(got) == set(frames)
    for f in frames:
        ref = expect[f][0].echo_us
        assert all(r.echo_us == ref for r in expect[f])  # static: every cycle alike
        for r in got[f]:
            for us, us_ref in zip(r.echo_us, ref):
                assert (us == 0) == (us_ref == 0), (f, r.echo_us, ref)
                assert abs(us - us_ref) <= ECHO_TOL_US, (f, r.echo_us, ref)
        # the cycle the controller's timing model assumes (it dates readings with it) is the board's
        period = np.diff([r.t for r in got[f]])
        period_ref = np.diff([r.t for r in expect[f]])
        assert np.ptp(period) < 5e-4  # a digit more in the line: ~0.1 ms
        assert abs(np.mean(period) - np.mean(period_ref)) < 2e-3, (f, period, period_ref)
    assert [len(got[f]) for f in frames] != [0, 0, 0]
    echoing = [us for r in got["tri_2_208_left"] for us in r.echo_us]
    assert all(us > 0 for us in echoing) and got["tri_1_42_right"][0].echo_us == (0, 0, 0)


def test_boards_closed_after_a_run_and_after_an_exception(firmware, column):
    world = World(column.obstacles)
    assert _echo_sim_children() == []
    runs = []
    for _ in range(2):
        ctl, q0 = _controller(column, -30.0)
        log = _spy(ctl)
        runs.append(simulate_hil(ctl, world, q0, duration=0.3, frames=FACING[1:3]))
        assert len(log["children"]) == 2  # one board a triplet, running during the loop
        assert _echo_sim_children() == [] and not any(os.path.exists(f"/proc/{p}") for p in log["children"])
    # deterministic: the same co-simulation twice, the same run (but for the wall times of its steps)
    a, b = runs
    timing = set(realtime_metrics(a))
    assert {k: v for k, v in a.info.items() if k not in timing} == {k: v for k, v in b.info.items() if k not in timing}
    assert a.status == b.status and a.info["skipped_periods"] == b.info["skipped_periods"] == 0
    assert np.array_equal(a.q, b.q) and np.array_equal(a.model_size, b.model_size)

    ctl, q0 = _controller(column, -30.0)
    log = _spy(ctl, fail_at=12)
    with pytest.raises(RuntimeError, match="a failure inside the loop"):
        simulate_hil(ctl, world, q0, duration=0.3, frames=FACING[1:3])
    assert len(log["children"]) == 2
    assert _echo_sim_children() == [] and not any(os.path.exists(f"/proc/{p}") for p in log["children"])


def test_bad_frames_are_refused_before_any_board_starts(column):
    ctl, q0 = _controller(column, -30.0)
    with pytest.raises(KeyError, match="not a triplet frame"):
        simulate_hil(ctl, World(column.obstacles), q0, duration=0.1, frames=["tri_9_42_left"])
    with pytest.raises(ValueError, match="at least one"):
        simulate_hil(ctl, World(column.obstacles), q0, duration=0.1, frames=[])
    assert _echo_sim_children() == []
