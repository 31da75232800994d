"""The paper's semicircular task in free space (paper Figs. 4-6 without the obstacle).

The end effector follows a horizontal semicircle centred on the base, base
angle from -90 to +90 degrees; the IK is solved at every waypoint with the
CasADi NLP and with the reference (circle-intersection) method, and the two
are compared. Writes ``results/semicircle_free/``.

Run: ``python experiments/semicircle_free.py`` or ``planner experiment semicircle_free``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import robots
from planner.viz import plotting
from planner.viz import replay as viz
from planner.ik import PolynomialIK, ReferenceIK
from planner.model.paths import SemicirclePath
from planner.runs.results import experiment_args, print_summary, results_dir, write_metrics
from planner.planning.settings import nominal_dt
from planner.ik.tracking import track

RADIUS = 0.7  # m, semicircle radius
HEIGHT = 0.15  # m, semicircle height (the shoulder is at 0.3 m)


def run(out_dir: Path | None = None, quick: bool = False) -> dict:
    out = results_dir("semicircle_free", out_dir)
    arm = robots.nlink_arm(4)
    path = SemicirclePath(RADIUS, HEIGHT)
    s, targets = path.samples(61 if quick else 181)
    nlp = track(PolynomialIK(arm).solve, s, targets, progress="NLP IK")
    ref_solver = ReferenceIK(arm)
    # the reference is started from the NLP's answer at the first waypoint, then follows itself
    ref = track(ref_solver.solve, s, targets, q_start=nlp.q[0], progress="reference IK")
    both = nlp.success & ref.success
    dq = np.abs(nlp.q[both] - ref.q[both])
    times_ms = 1e3 * nlp.solve_times
    metrics = {
        "n_waypoints": len(s),
        "ik_success_rate": nlp.success_rate,
        "reference_success_rate": ref.success_rate,
        "max_ee_error_m": nlp.max_ee_error,
        "max_shape_residual_m": nlp.max_shape_residual,
        "nlp_vs_reference_max_dq_rad": float(dq.max()) if dq.size else float("nan"),
        "ik_solve_time_ms": {"median": float(np.median(times_ms)), "p99": float(np.percentile(times_ms, 99))},
        "reference_solve_time_ms": {"median": float(np.median(1e3 * ref.solve_times)),
                                    "p99": float(np.percentile(1e3 * ref.solve_times, 99))},
        "path": {"radius_m": RADIUS, "height_m": HEIGHT, "base_angle_deg": [-90, 90]},
        "arm": {"n_links": arm.n_links, "link_lengths_m": arm.link_lengths.tolist(),
                "shoulder_height_m": arm.shoulder_height},
    }
    np.savez(out / "joint_profiles.npz", s=s, targets=targets, q_nlp=nlp.q, q_reference=ref.q,
             coefficients=np.array([r.coefficients for r in nlp.results]))
    plotting.save(plotting.joint_profiles(s, {"NLP": nlp.q, "reference": ref.q},
                                          title="Joint profiles along the free semicircle (cf. paper Fig. 6)"),
                  out / "joint_profiles.png")
    picks = np.linspace(0, len(s) - 1, 7).astype(int)
    fig = plotting.arm_views(arm, [nlp.q[i] for i in picks], path_points=targets,
                             coefficients=[nlp.results[i].coefficients for i in picks],
                             title="4-link arm on the free semicircle")
    plotting.save(fig, out / "arm_views.png")
    frames = viz.ReplayFrames(nlp.q, nominal_dt(path, len(s)), coefficients=[r.coefficients for r in nlp.results])
    viz.replay_or_skip(out, viz.Replay(arm, frames, viz.ReplayScene(targets=targets),
                                       title="semicircle_free: NLP IK, free space"))
    write_metrics(out, metrics)
    print_summary("semicircle_free", metrics)
    print(f"results written to {out}")
    return metrics


if __name__ == "__main__":
    args = experiment_args(__doc__)
    run(out_dir=args.out, quick=args.quick)
