"""Reproducing the paper's obstacle scenarios (Figs. 4-8): plan every mode, measure, draw.

:func:`reproduce` runs :func:`planner.runs.offline.plan` in the modes ``free``,
``paper``, ``clearance`` and ``relaxed`` with echo sensing, from the sensors alone (the scene is the simulator's and
the scorer's), measures the true clearance along each (coal and the floor),
linearises the paper-mode profile by eqs. 3-4
(:func:`planner.smoothing.linearise.linearise_profile`) and measures the
end-effector deviation it causes inside the obstacle regions, and draws:
top and side views (Fig. 4), regions (Fig. 5), joint profiles (Fig. 6), the
linearised profile (Fig. 7), the end-effector path (Fig. 8) and the arm
beside the obstacles. Units: m, rad (degrees in figures and in the
``*_deg`` metrics).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from planner.viz import plotting
from planner.viz import replay as viz
from planner.model import regions as reg
from planner.planning.path_planner import PlannedPath
from planner.planning.status import STATUSES
from planner.world.scenario import Scenario
from planner.evaluation.scoring import clearance_along
from planner.planning.settings import MODES, nominal_dt
from planner.runs.offline import plan
from planner.runs.results import print_summary, results_dir, write_metrics
from planner.model.shape import to_plane
from planner.smoothing.linearise import linearise_profile, region_knots
from planner.model.trajectory import Waypoints
from planner.core.errors import InvalidSetting
from planner.planning.solvers import SolverCache



def waypoints_of(s: Scenario, p: PlannedPath, dt: float = 1.0) -> Waypoints:
    """The planned path as smoother input, at nominal step ``dt`` (s).

    Regions are the runs with active critical points; each run's middle knot (eqs. 3-4) is the mean
    azimuth of the critical points the run used (what the sensors saw, not the scene). Every jump that the
    planner executes as a reconfiguration is inserted as its joint-space segment, sampled so that no step
    exceeds ``p.max_step`` (the arm stops, moves along it and resumes), so that no smoother interpolates a
    jump through an obstacle on its own. Frozen waypoints are left out (the arm holds the pose before them);
    the rows of a global recovery (status ``recovering``) are kept: the arm moves through them.
    """
    labels = reg.region_labels(p.n_critical)
    q = np.asarray(p.q, dtype=float)
    reconf = {j.index for j in p.jumps if j.reconfiguration}
    # a frozen waypoint holds the previous pose; a recovering one is a pose of the recovery's motion
    keep = [i for i, st in enumerate(p.status) if st in ("ok", "recovering")]
    if len(keep) < 2:
        raise InvalidSetting(f"{p.scenario_name} [{p.mode}]: fewer than two reached waypoints to smooth")
    rows_q, rows_s, rows_l = [q[keep[0]]], [p.s[keep[0]]], [labels[keep[0]]]
    for a, i in zip(keep[:-1], keep[1:]):
        if i in reconf:
            n = int(np.ceil(np.max(np.abs(q[i] - q[a])) / p.max_step))
            for f in np.linspace(0.0, 1.0, n + 1)[1:-1]:
                rows_q.append((1 - f) * q[a] + f * q[i])
                rows_s.append((1 - f) * p.s[a] + f * p.s[i])
                rows_l.append(labels[a])
        rows_q.append(q[i])
        rows_s.append(p.s[i])
        rows_l.append(labels[i])
    Q, S, L = np.array(rows_q), np.array(rows_s), np.array(rows_l)
    obstacle_s = {}
    for k, first, last in Waypoints.uniform(Q, dt, S, L).runs():
        cps = [c for i in range(len(p.s)) if labels[i] == k and len(p.critical_points[i])
               for c in p.critical_points[i]]
        if cps:
            cps = np.array(cps)
            obstacle_s[k] = float(np.mean(np.unwrap(np.arctan2(cps[:, 1], cps[:, 0]))))
    return Waypoints.uniform(Q, dt, S, L, obstacle_s)


def linearised(s: Scenario, p: PlannedPath) -> tuple[Waypoints, np.ndarray]:
    """Waypoints of a planned path and their eqs. 3-4 profile."""
    wp = waypoints_of(s, p)
    return wp, linearise_profile(wp)


def arm_to_critical_distance(arm, p: PlannedPath) -> float:
    """Largest in-plane distance (m) from an active critical point to the arm itself (links as segments).

    The IK puts the critical point, projected into the arm plane, on the
    configuration *curve*; the links are chords of that curve between the
    joints, so the arm can pass far from a point the curve goes through.
    Measured in the arm plane of each waypoint; NaN when no critical point was active.
    """
    worst = np.nan
    for q, crit in zip(p.q, p.critical_points):
        if not len(crit) or not np.all(np.isfinite(q)):
            continue
        a_b = to_plane(arm.chain_points(q), float(q[0]), arm.shoulder_height)
        a, b = a_b[:-1], a_b[1:]
        for c in to_plane(crit, float(q[0]), arm.shoulder_height):
            t = np.clip(np.einsum("ij,ij->i", c - a, b - a) / np.einsum("ij,ij->i", b - a, b - a), 0, 1)
            d = float(np.min(np.linalg.norm(a + t[:, None] * (b - a) - c, axis=1)))
            worst = d if not np.isfinite(worst) else max(worst, d)
    return worst


def analyse(s: Scenario, out: Path, quick: bool) -> dict:
    """Plan every mode along the scenario's path, measure, draw the paper's figures into ``out``; the metrics."""
    n = 61 if quick else s.n_waypoints  # quick: 3 degree steps (the full run: the scenario's own, 1 degree)
    solvers = SolverCache.for_scenario(s)
    runs = {m: plan(s, m, n_waypoints=n, solvers=solvers, progress=True) for m in MODES}
    clear = {m: clearance_along(s, p.q) for m, p in runs.items()}
    paper = runs["paper"]
    wp, q_lin = linearised(s, paper)
    tips_ik = np.array([s.arm.tip_position(q) for q in wp.q])  # the reached waypoints (frozen ones left out)
    tips_lin = np.array([s.arm.tip_position(q) for q in q_lin])
    in_r2 = np.asarray(wp.region) > 0
    dev = s.path.deviation(tips_lin[in_r2]) if np.any(in_r2) else np.array([np.nan])
    knots = region_knots(wp)
    knot_err = max((float(np.max(np.abs(q_lin[list(kn)] - wp.q[list(kn)]))) for *_, kn in knots), default=0.0)
    on_off = paper.on_off_deg()

    def jumps(p: PlannedPath) -> list[dict]:
        return [{"base_angle_deg": float(np.rad2deg(t.s_after)), "k_before": t.k_before, "k_after": t.k_after,
                 "jump_rad": t.jump.tolist(), "max_abs_pitch_jump_rad": float(np.nanmax(np.abs(t.jump[1:])))}
                for t in p.transitions]

    times = np.concatenate([1e3 * p.solve_times for p in runs.values()])
    metrics = {
        "n_waypoints": n,
        "critical_point_on_deg": on_off[0][0] if on_off else None,
        "critical_point_off_deg": on_off[0][1] if on_off else None,
        "critical_point_runs_deg": {m: p.on_off_deg() for m, p in runs.items() if m != "free"},
        "transition_jumps_rad": jumps(paper),
        "transition_jumps_rad_by_mode": {m: jumps(p) for m, p in runs.items() if m != "free"},
        "min_clearance_m": {"free": float(np.nanmin(clear["free"])), "paper": float(np.nanmin(clear["paper"])),
                            "clearance": float(np.nanmin(clear["clearance"])),
                            "relaxed": float(np.nanmin(clear["relaxed"]))},
        "safety_margin_m": s.margin,
        "collision_waypoints": {m: int(np.sum(c < 0)) for m, c in clear.items()},
        "linearised_ee_deviation_m": {"max": float(np.max(dev)), "rms": float(np.sqrt(np.mean(dev**2)))},
        "linearised_knot_max_error_rad": knot_err,
        "linearised_max_step_rad": float(np.max(np.abs(np.diff(q_lin[:, 1:], axis=0)))),
        "ik_success_rate": {m: p.success_rate for m, p in runs.items()},
        "ik_solve_time_ms": {"median": float(np.median(times)), "p99": float(np.percentile(times, 99))},
        "max_degree": {m: int(np.max(p.degrees)) for m, p in runs.items()},
        "arm_to_critical_point_max_m": {m: arm_to_critical_distance(s.arm, p) for m, p in runs.items()
                                        if m in ("paper", "clearance")},
        "solvers_built": len(solvers),
        "saturated_readings": int(sum(p.n_saturated.sum() for p in runs.values())),
        "partial_readings": int(sum(p.n_partial.sum() for p in runs.values())),
        "status_counts": {m: {st: int(sum(x == st for x in p.status)) for st in STATUSES}
                          for m, p in runs.items()},
        "completed_fraction": {m: p.completed_fraction for m, p in runs.items()},
        "freezes": {m: p.freezes for m, p in runs.items()},
        "silent_collisions": {m: int(np.sum((np.nan_to_num(clear[m], nan=1.0) < 0) & p.success))
                              for m, p in runs.items()},
        "jumps": {m: p.jump_report() for m, p in runs.items()},
        "continuity_bound_rad": runs["paper"].max_step,
        "sensor_layout": str(s.coverage),
    }
    np.savez(out / "profiles.npz", s=paper.s, **{f"q_{m.replace('+', '_')}": p.q for m, p in runs.items()},
             q_linearised=q_lin, s_linearised=wp.s, n_critical=paper.n_critical, **{f"clearance_{m.replace('+', '_')}": c
                                                                 for m, c in clear.items()})
    figures(s, runs, clear, wp, q_lin, tips_ik, tips_lin, out)
    for mode, name in (("clearance", "replay.html"), ("paper", "replay_paper.html")):
        scene = dataclasses.replace(viz.ReplayScene.of_scenario(s), targets=runs[mode].targets)
        viz.replay_or_skip(out, viz.Replay(s.arm, viz.ReplayFrames.of_planned(runs[mode], nominal_dt(s.path, n)),
                                           scene, title=f"{s.name}: {mode} mode"), filename=name)
    return metrics


def _spans(p: PlannedPath) -> list[tuple[float, float]]:
    return [(r.s_start, r.s_end) for r in p.regions if not r.is_free]


def figures(s, runs, clear, wp, q_lin, tips_ik, tips_lin, out: Path) -> None:
    paper, arm = runs["paper"], s.arm
    obst = list(s.obstacles)
    picks = [int(np.argmin(np.abs(paper.s - np.deg2rad(a)))) for a in (-60, -20, -10, 0, 10, 20, 60)]
    cps = np.concatenate([c for c in paper.critical_points if len(c)] or [np.zeros((0, 3))])
    fig = plotting.arm_views(arm, [paper.q[i] for i in picks], path_points=paper.targets,
                             coefficients=[paper.results[i].coefficients for i in picks], obstacles=obst,
                             critical_points=cps, title=f"{s.name}: top and side views, paper mode (cf. Fig. 4)")
    plotting.save(fig, out / "fig4_top_side.png")
    # Fig. 5: regions, paper mode (the paper's release rule) beside clearance mode (the safe rule)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.5))
    R = s.path.radius
    for ax, mode in zip(axes, ("paper", "clearance")):
        p = runs[mode]
        for r in p.regions:
            th = np.linspace(r.s_start, r.s_end, 50)
            ax.fill(np.r_[0, R * 1.1 * np.cos(th), 0], np.r_[0, R * 1.1 * np.sin(th), 0],
                    color="tab:red" if not r.is_free else "tab:green", alpha=0.15 if r.is_free else 0.3)
            mid = 0.5 * (r.s_start + r.s_end)
            ax.text(0.8 * R * np.cos(mid), 0.8 * R * np.sin(mid), f"{r.name}\nk={r.n_critical}", ha="center")
        ax.plot(p.targets[:, 0], p.targets[:, 1], "k:")
        for ob in obst:
            plotting.draw_top(ob, ax)
        pts = np.concatenate([c for c in p.critical_points if len(c)] or [np.zeros((0, 3))])
        if len(pts):
            ax.plot(pts[:, 0], pts[:, 1], "r.", ms=3, label="critical points")
            ax.legend(loc="lower left")
        spans = ", ".join(f"{a:+.0f} to {b:+.0f} deg" for a, b in
                          ((np.rad2deg(r.s_start), np.rad2deg(r.s_end)) for r in p.regions if not r.is_free))
        ax.set_aspect("equal")
        ax.set_title(f"{mode} mode: critical point active {spans or 'nowhere'}", fontsize=9)
    fig.suptitle("regions (cf. Fig. 5): red = critical point active; paper mode releases by the paper's rule, "
                 "clearance mode once the arm is past", fontsize=9)
    plotting.save(fig, out / "fig5_regions.png")
    # Fig. 6
    fig = plotting.joint_profiles(paper.s, {"paper": paper.q, "clearance": runs["clearance"].q}, regions=_spans(paper),
                                  title="joint profiles with jumps at the region boundaries (cf. Fig. 6)")
    plotting.save(fig, out / "fig6_joint_profiles.png")
    # Fig. 7
    fig = plotting.joint_profiles(wp.s, {"IK (paper)": wp.q, "linearised eqs. 3-4": q_lin},
                                  regions=_spans(paper), title="linearised profile (cf. Fig. 7)")
    plotting.save(fig, out / "fig7_linearised.png")
    # Fig. 8
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.5))
    a.plot(tips_ik[:, 0], tips_ik[:, 1], "k-", label="IK (on the semicircle)")
    a.plot(tips_lin[:, 0], tips_lin[:, 1], "r--", label="after linearisation")
    for ob in obst:
        plotting.draw_top(ob, a)
    a.set_aspect("equal")
    a.legend(loc="upper right", fontsize=8)
    a.set_title("end-effector path (cf. Fig. 8)")
    b.plot(np.rad2deg(wp.s), 1e3 * s.path.deviation(tips_lin), "r-")
    b.set_xlabel("base angle [deg]")
    b.set_ylabel("deviation from the semicircle [mm]")
    b.grid(alpha=0.3)
    plotting.save(fig, out / "fig8_ee_path.png")
    # the arm beside the obstacles, side views per mode, and clearance along the path
    at = [int(np.argmin(np.abs(paper.s - np.deg2rad(a)))) for a in (-15, 0, 15)]
    fig, axes = plt.subplots(1, len(at) + 1, figsize=(16, 4))
    for ax, i in zip(axes, at):
        q0 = paper.s[i]
        for ob in obst:
            plotting.draw_side(ob, ax, q0, arm.shoulder_height)
        for m, style in (("free", "k:"), ("paper", "r-"), ("clearance", "b-")):
            q = runs[m].q[i]
            if np.all(np.isfinite(q)):
                xz = to_plane(arm.chain_points(q), q0, arm.shoulder_height)
                ax.plot(xz[:, 0], xz[:, 1] + arm.shoulder_height, style, marker="o", ms=3, label=m)
        ax.set_aspect("equal")
        ax.set_title(f"arm plane at {np.rad2deg(q0):.0f} deg")
        ax.legend(fontsize=7)
    ax = axes[-1]
    for m, c in clear.items():
        ax.plot(np.rad2deg(paper.s), 1e3 * c, label=m)
    ax.axhline(0, color="k", lw=0.8)
    ax.axhline(1e3 * s.margin, color="b", ls="--", lw=0.8, label="margin")
    ax.set_ylim(-100, 250)
    ax.set_xlabel("base angle [deg]")
    ax.set_ylabel("min arm-obstacle distance (coal) [mm]")
    ax.legend(fontsize=7)
    plotting.save(fig, out / "arm_beside_obstacle.png")



def reproduce(s: Scenario, out_dir: Path | None = None, quick: bool = False) -> dict:
    """Run :func:`analyse` for scenario ``s`` into ``results/<name>/`` (or ``out_dir``), write and print the metrics."""
    out = results_dir(s.name, out_dir)
    metrics = analyse(s, out, quick)
    write_metrics(out, metrics)
    print_summary(s.name, metrics)
    print(f"results written to {out}")
    return metrics
