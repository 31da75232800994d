"""Sensing accuracy: trilateration error against noise, spacing d and distance; saturation against a wall.

Thin script over :mod:`planner.sensing`. Writes ``results/sensing_accuracy/``:
``metrics.json``, ``accuracy.csv``, ``saturation.csv`` and PNG figures, and
prints a summary table.

Set-up. A triplet (spacing ``d``) at the origin looks along +X. The target
is a small ball (radius 5 mm) whose centre sits at distance ``D`` from ``O``,
4 degrees off the axis (so all three cones see it and the ranges differ);
the reference point is the ball's surface point nearest ``O``. The sensor
model (:class:`planner.sensing.echo.EchoSensorModel`) gives the exact
first-echo ranges, then Gaussian noise of ``sigma`` and the Uno's 4 us
quantisation; the trial is *lost* when the triplet saturates, a sensor
times out, or trilateration rejects the ranges. Against a wall at distance
``D`` tilted by ``beta`` about the triplet's Z axis, we count how often the
ranges are saturated (the paper's freeze case) and how far the trilaterated
point lands from the wall when they are not.
"""

from __future__ import annotations

import csv
import json
import math
import pathlib

import coal
import matplotlib.pyplot as plt
import numpy as np
import pinocchio as pin

from planner.runs.results import experiment_args, results_dir
from planner.sensing.echo import EchoSensorModel, SensorTriplet
from planner.sensing.trilateration import TrilaterationError, is_saturated, trilaterate

BALL_RADIUS = 0.005
OFF_AXIS = math.radians(4.0)


def _target(distance: float) -> tuple[tuple, np.ndarray]:
    u = np.array([math.cos(OFF_AXIS), math.sin(OFF_AXIS) * math.sqrt(0.5), math.sin(OFF_AXIS) * math.sqrt(0.5)])
    centre = distance * u
    ball = (coal.Sphere(BALL_RADIUS), pin.SE3(np.eye(3), centre))
    return ball, centre - BALL_RADIUS * u


def _noisy_point(sensor: EchoSensorModel, truth, spacing: float, sat_tol: float, rng) -> np.ndarray | str:
    """One noisy firing of a triplet whose sensors' true ranges are ``truth`` (m): the trilaterated point
    ``P`` (m, triplet frame), or why there is none (``timeout``, ``saturated``, ``rejected``)."""
    t = [sensor.echo_time_us(r, rng) for r in truth]
    if 0 in t:
        return "timeout"
    r = [sensor.range_from_time(x) for x in t]
    if is_saturated(*r, sat_tol):
        return "saturated"
    try:
        return trilaterate(*r, spacing)
    except TrilaterationError:
        return "rejected"


def _trials(triplet: SensorTriplet, truth: tuple[float, float, float], ref: np.ndarray, n: int, rng, sat_tol: float) -> dict:
    errors, lost = [], {"saturated": 0, "timeout": 0, "rejected": 0}
    for _ in range(n):
        p = _noisy_point(triplet.sensor, truth, triplet.spacing, sat_tol, rng)
        if isinstance(p, str):
            lost[p] += 1
        else:
            errors.append(float(np.linalg.norm(p - ref)))
    e = np.array(errors)
    return {
        "n": n,
        "valid": int(e.size),
        "rmse": float(np.sqrt(np.mean(e**2))) if e.size else math.nan,
        "median": float(np.median(e)) if e.size else math.nan,
        "p95": float(np.percentile(e, 95)) if e.size else math.nan,
        **lost,
    }


def accuracy_sweep(noises, spacings, distances, n_trials, rng) -> list[dict]:
    rows = []
    for sigma in noises:
        sensor = EchoSensorModel(noise_std=sigma)
        sat_tol = 2 * sensor.resolution
        for d in spacings:
            trip = SensorTriplet(spacing=d, sensor=sensor)
            for D in distances:
                ball, ref = _target(D)
                truth = trip.true_ranges(pin.SE3.Identity(), [ball])
                rows.append({"noise_std": sigma, "spacing": d, "distance": D, **_trials(trip, truth, ref, n_trials, rng, sat_tol)})
    return rows


def wall_sweep(tilts_deg, distances, spacing, n_trials, rng, sigmas=(0.0, 0.002)) -> list[dict]:
    rows = []
    for sigma in sigmas:
        rows += _wall_sweep(tilts_deg, distances, spacing, n_trials, rng, sigma)
    return rows


def _wall_sweep(tilts_deg, distances, spacing, n_trials, rng, sigma) -> list[dict]:
    sensor = EchoSensorModel(noise_std=sigma)
    trip = SensorTriplet(spacing=spacing, sensor=sensor)
    rows = []
    for D in distances:
        for beta in tilts_deg:
            b = math.radians(beta)
            n = np.array([-math.cos(b), -math.sin(b), 0.0])  # outward normal, towards the triplet
            wall = (coal.Halfspace(n, -D), pin.SE3.Identity())  # plane at distance D from O
            truth = trip.true_ranges(pin.SE3.Identity(), [wall])
            sat = valid = 0
            miss = []
            for _ in range(n_trials):
                p = _noisy_point(sensor, truth, spacing, 2 * sensor.resolution, rng)
                if isinstance(p, str):
                    sat += p == "saturated"
                    continue
                valid += 1
                miss.append(abs(float(n @ p) + D))  # distance of P from the wall plane
            rows.append(
                {
                    "noise_std": sigma,
                    "distance": D,
                    "tilt_deg": beta,
                    "n": n_trials,
                    "saturated_fraction": sat / n_trials,
                    "trilaterated": valid,
                    "median_offset_from_wall": float(np.median(miss)) if miss else math.nan,
                }
            )
    return rows


def _write_csv(path: pathlib.Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _save(fig, ax, path: pathlib.Path, xlabel: str, ylabel: str, title: str, **grid) -> str:
    """Label, grid and legend ``ax``, write ``fig`` to ``path`` (120 dpi) and close it; the file's name."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, alpha=0.3, **grid)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path.name


def _figures(out: pathlib.Path, acc: list[dict], wall: list[dict], noises, spacings, distances) -> list[str]:
    names = []
    sigma_ref = 0.002 if 0.002 in noises else noises[len(noises) // 2]
    fig, ax = plt.subplots(figsize=(6, 4))
    for d in spacings:
        pts = [(r["distance"], r["rmse"]) for r in acc if r["spacing"] == d and r["noise_std"] == sigma_ref]
        ax.semilogy(*zip(*pts), "o-", label=f"d = {d * 100:.0f} cm")
    names.append(_save(fig, ax, out / "error_vs_distance.png", "distance to obstacle (m)", "RMS position error (m)",
                       f"Trilateration error, noise {sigma_ref * 1e3:.0f} mm + 4 us quantisation", which="both"))

    d_ref = 0.02 if 0.02 in spacings else spacings[0]
    fig, ax = plt.subplots(figsize=(6, 4))
    for D in distances[:: max(1, len(distances) // 4)]:
        pts = [(r["noise_std"] * 1e3, r["rmse"]) for r in acc if r["spacing"] == d_ref and r["distance"] == D]
        ax.semilogy(*zip(*pts), "o-", label=f"D = {D:.2f} m")
    names.append(_save(fig, ax, out / "error_vs_noise.png", "range noise sigma (mm)", "RMS position error (m)",
                       f"Trilateration error vs noise, d = {d_ref * 100:.0f} cm", which="both"))

    fig, ax = plt.subplots(figsize=(6, 4))
    for sigma, style in ((0.0, "o-"), (0.002, "s--")):
        for D in sorted({r["distance"] for r in wall}):
            pts = [(r["tilt_deg"], r["saturated_fraction"]) for r in wall if r["distance"] == D and r["noise_std"] == sigma]
            ax.plot(*zip(*pts), style, label=f"wall at {D:.1f} m, noise {sigma * 1e3:.0f} mm")
    names.append(_save(fig, ax, out / "wall_saturation.png", "wall tilt (deg)", "fraction of readings saturated",
                       "Saturation against a wall (freeze case)"))
    return names


def run(out_dir: pathlib.Path | None = None, quick: bool = False) -> dict:
    """Run the experiment; returns the metrics dict (also written to ``metrics.json``)."""
    out = results_dir("sensing_accuracy", out_dir)
    rng = np.random.default_rng(12345)
    noises = [0.0, 0.001, 0.002, 0.003, 0.005]
    spacings = [0.01, 0.02, 0.05, 0.10]
    distances = [0.1, 0.2, 0.3, 0.5, 0.8, 1.2] if quick else [0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.65, 0.8, 1.0, 1.2, 1.5]
    n_trials = 40 if quick else 300
    acc = accuracy_sweep(noises, spacings, distances, n_trials, rng)
    tilts = [0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 7.0, 10.0]
    wall = wall_sweep(tilts, [0.3, 1.0, 2.0], 0.02, 40 if quick else 300, rng)
    _write_csv(out / "accuracy.csv", acc)
    _write_csv(out / "saturation.csv", wall)
    figures = _figures(out, acc, wall, noises, spacings, distances)

    def pick(sigma, d, D):
        return next(r for r in acc if r["noise_std"] == sigma and r["spacing"] == d and r["distance"] == D)

    metrics = {
        "experiment": "sensing_accuracy",
        "quick": quick,
        "n_trials": n_trials,
        "ball_radius_m": BALL_RADIUS,
        "off_axis_deg": math.degrees(OFF_AXIS),
        "sensor": {"half_angle_deg": 7.5, "span_m": [0.02, 4.0], "tick_us": 4, "resolution_m": EchoSensorModel().resolution},
        "rmse_noise_free_d2cm_0.5m": pick(0.0, 0.02, 0.5)["rmse"],
        "rmse_2mm_d2cm_0.5m": pick(0.002, 0.02, 0.5)["rmse"],
        "rmse_2mm_d10cm_0.5m": pick(0.002, 0.10, 0.5)["rmse"],
        "valid_fraction_2mm_d2cm_0.5m": pick(0.002, 0.02, 0.5)["valid"] / n_trials,
        "wall_saturated_fraction_facing_noise_free": float(np.mean([r["saturated_fraction"] for r in wall if r["tilt_deg"] == 0.0 and r["noise_std"] == 0.0])),
        "wall_saturated_fraction_facing_2mm": float(np.mean([r["saturated_fraction"] for r in wall if r["tilt_deg"] == 0.0 and r["noise_std"] == 0.002])),
        "wall_saturated_fraction_tilt5deg_noise_free": float(np.mean([r["saturated_fraction"] for r in wall if r["tilt_deg"] == 5.0 and r["noise_std"] == 0.0])),
        "accuracy": acc,
        "wall": wall,
        "figures": figures,
    }
    with open(out / "metrics.json", "w") as f:
        json.dump(_json_safe(metrics), f, indent=1, allow_nan=False)
    _print_summary(acc, wall, noises)
    return metrics


def _json_safe(x):
    """NaN (no valid trial) becomes null, so that metrics.json is strict JSON."""
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_json_safe(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def _print_summary(acc, wall, noises) -> None:
    sigma = 0.002
    print(f"Trilateration RMS error (mm), noise {sigma * 1e3:.0f} mm + 4 us quantisation; valid/total in brackets")
    ds = sorted({r["spacing"] for r in acc})
    print("distance (m) | " + " | ".join(f"d = {d * 100:4.0f} cm" for d in ds))
    for D in sorted({r["distance"] for r in acc}):
        cells = []
        for d in ds:
            r = next(x for x in acc if x["noise_std"] == sigma and x["spacing"] == d and x["distance"] == D)
            cells.append(f"{r['rmse'] * 1e3:7.1f} ({r['valid']:3d}/{r['n']})")
        print(f"{D:12.2f} | " + " | ".join(cells))
    for sigma in sorted({r["noise_std"] for r in wall}):
        print(f"\nWall: fraction of readings saturated (freeze), d = 2 cm, noise {sigma * 1e3:.0f} mm")
        for D in sorted({r["distance"] for r in wall}):
            row = [r for r in wall if r["distance"] == D and r["noise_std"] == sigma]
            print(f"  D = {D:.1f} m: " + "  ".join(f"{r['tilt_deg']:g} deg: {r['saturated_fraction']:.2f}" for r in row))


if __name__ == "__main__":
    args = experiment_args(__doc__)
    run(out_dir=args.out, quick=args.quick)
