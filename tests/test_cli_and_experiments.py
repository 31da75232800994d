import importlib.util
import json

import numpy as np
import pytest

from planner.cli.app import main, run_experiment
from planner.ik import PolynomialIK
from planner.runs.results import REPO_ROOT
from robots import nlink_arm


def test_cli_ik_prints_solution(capsys):
    assert main(["ik", "--n-links", "6", "--target", "0.8", "0.3", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "success: True" in out and "shape residual" in out


def test_cli_ik_unreachable_exits_nonzero(capsys):
    assert main(["ik", "--target", "5", "0", "0"]) == 1
    assert "out of reach" in capsys.readouterr().out


def test_cli_ik_with_critical_point_and_reference(capsys):
    arm = nlink_arm(4)
    r = PolynomialIK(arm).solve([0.7, 0.0, 0.2])
    mid = arm.chain_points(r.q)[2] + [0, 0, 0.005]
    args = ["ik", "--target", "0.7", "0", "0.2", "--critical-point", *map(str, mid)]
    assert main(args + ["--solver", "reference"]) == 0
    assert main(args) == 0


def test_unknown_experiment():
    with pytest.raises(SystemExit, match="unknown experiment"):
        run_experiment("nope")


def test_semicircle_free_experiment(tmp_path):
    metrics = run_experiment("semicircle_free", quick=True, out_dir=tmp_path)
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["ik_success_rate"] == 1.0 and metrics["ik_success_rate"] == 1.0
    assert saved["max_ee_error_m"] < 1e-6 and saved["max_shape_residual_m"] < 1e-6
    assert saved["nlp_vs_reference_max_dq_rad"] < 1e-6
    assert {"median", "p99"} <= set(saved["ik_solve_time_ms"])
    for png in ("joint_profiles.png", "arm_views.png"):
        assert (tmp_path / png).stat().st_size > 10_000
    if importlib.util.find_spec("meshcat"):  # the 3D replay (viewer extra)
        assert (tmp_path / "replay.html").stat().st_size > 500_000
    data = np.load(tmp_path / "joint_profiles.npz")
    # on a semicircle centred on the base only the base joint moves (paper, Fig. 6 in R1/R3)
    assert np.ptp(data["q_nlp"][:, 1:], axis=0).max() < 1e-6
    np.testing.assert_allclose(data["q_nlp"][:, 0], data["s"], atol=1e-9)


def test_benchmark_script_runs_small(tmp_path, capsys):
    spec = importlib.util.spec_from_file_location("ik_latency", REPO_ROOT / "benchmarks" / "ik_latency.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main(["--links", "4", "--steps", "5", "--reference", "--cold", "--json", str(tmp_path / "ik.json")])
    assert (tmp_path / "ik.json").exists()
    assert {r["solver"] for r in out["rows"]} >= {"structured (default)", "newton (CasADi rootfinder)", "ipopt",
                                                  "ipopt (cold)", "reference", "pinocchio DLS", "pink + daqp"}
    assert all(r["success"] == 1.0 for r in out["rows"])
    assert all(r["max_tip_error_m"] < 1e-6 for r in out["rows"])


def test_demo_jobs_run_every_demo_experiment_once_and_parts_are_checked(capsys):
    """DEMO_JOBS runs what DEMO names: each experiment whole or every one of its parts, once; a part that an
    experiment does not have is refused before anything runs (exit 2, naming the parts)."""
    import planner.cli.app as app

    names = [n for g in app.DEMO_JOBS for n in g]
    assert len(names) == len(set(names))
    covered = {}
    for n in names:
        base, part = app.split_part(n)
        covered.setdefault(base, []).append(part)
    assert sorted(covered) == sorted(app.DEMO)
    for base, parts in covered.items():
        assert parts == [None] or sorted(parts) == sorted(app.experiment_parts(base)), base
    assert main(["experiment", "compare_smoothing:nonsense"]) == 2
    assert "has no part 'nonsense'; its parts: paper_semicircle_column" in capsys.readouterr().err
    assert main(["experiment", "semicircle_free:x"]) == 2
    assert "is not made of parts" in capsys.readouterr().err


def test_demo_as_two_jobs_and_several_names(tmp_path, capsys, monkeypatch):
    """``planner experiment demo --jobs 2`` runs DEMO_JOBS as concurrent processes, each printing its output
    whole, each experiment in its own folder under --out; several names run in one process, in order."""
    import planner.cli.app as app

    monkeypatch.setattr(app, "DEMO_JOBS", (("semicircle_free",), ("sensing_accuracy",)))
    assert main(["experiment", "demo", "--quick", "--jobs", "2", "--out", str(tmp_path / "d")]) == 0
    out = capsys.readouterr().out
    assert "2 jobs at once: semicircle_free | sensing_accuracy" in out
    assert "Trilateration RMS error" in out and "results written to" in out
    for name in ("semicircle_free", "sensing_accuracy"):
        assert (tmp_path / "d" / name / "metrics.json").is_file()
    assert main(["experiment", "semicircle_free", "sensing_accuracy", "--quick", "--out", str(tmp_path / "s")]) == 0
    assert (tmp_path / "s" / "sensing_accuracy" / "metrics.json").is_file()
    with pytest.raises(ValueError, match="stand alone"):
        app._cmd_experiment(app.build_parser().parse_args(["experiment", "demo", "semicircle_free"]))
