"""Packaging: the wheel's package list, the experiments' command lines and result folders, no import-time side effects."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tomllib  # Python >= 3.11 (the test environment)
import urllib.request
from pathlib import Path

import pytest

from planner.cli import app as cli
from planner.runs.results import default_results_dir, experiment_args, results_dir

REPO = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())


def test_every_package_of_the_tree_is_shipped():
    st = PYPROJECT["tool"]["setuptools"]
    declared = set(st["packages"])
    mapped = {k: REPO / v for k, v in st["package-dir"].items()}
    on_disk = set()
    for top in ("planner", "robots"):
        for init in (REPO / top).rglob("__init__.py"):
            if "__pycache__" not in init.parts:
                on_disk.add(".".join(init.parent.relative_to(REPO).parts))
    on_disk.add("planner.experiments")
    assert declared == on_disk, f"pyproject packages {sorted(declared)} != tree {sorted(on_disk)}"
    assert (mapped["planner.experiments"] / "__init__.py").exists()
    for pkg in ("planner", "robots"):
        assert "py.typed" in st["package-data"][pkg] and (REPO / pkg / "py.typed").exists()


def test_metadata_license_and_extras():
    proj = PYPROJECT["project"]
    assert proj["license"] == "BSD-3-Clause" and (REPO / "LICENSE").read_text().startswith("BSD 3-Clause License")
    # SPDX license strings need setuptools >= 77
    req = next(r for r in PYPROJECT["build-system"]["requires"] if r.startswith("setuptools"))
    assert int(re.search(r">=\s*(\d+)", req).group(1)) >= 77
    assert {"plotting", "serial", "viewer", "test"} <= set(proj["optional-dependencies"])
    assert proj["authors"] and proj["urls"]


def test_results_default_to_the_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert default_results_dir("x") == tmp_path / "results" / "x"
    assert results_dir("x").is_dir()
    assert results_dir("x", tmp_path / "elsewhere") == tmp_path / "elsewhere"


def test_experiment_args():
    a = experiment_args("doc", ["--quick", "--out", "/tmp/somewhere"])
    assert a.quick and a.out == Path("/tmp/somewhere")
    assert experiment_args("doc", []).out is None


@pytest.mark.parametrize("name", cli._experiment_names())
def test_every_experiment_takes_out(name):
    src = cli.experiment_path(name).read_text()
    assert re.search(r"--out\b|experiment_args\(", src), f"{name} has no --out"
    assert "REPO" not in src.replace("REPO_ROOT", ""), f"{name} writes relative to the checkout"


LIBRARY = sorted(p for top in ("planner", "robots") for p in (REPO / top).rglob("*.py") if "__pycache__" not in p.parts)
SIDE_EFFECTS = re.compile(r"^\s*(matplotlib\.use\(|logging\.getLogger\([^)]+\)\.(setLevel|disabled)|"
                          r"logging\.(basicConfig|disable)\(|warnings\.(filterwarnings|simplefilter)\()", re.M)
#: known offenders, owned by another branch: strict xfail, so fixing them makes this list fail until updated
KNOWN: set[str] = set()


@pytest.mark.parametrize("path", LIBRARY, ids=[str(p.relative_to(REPO)) for p in LIBRARY])
def test_no_import_time_side_effects(path, request):
    rel = str(path.relative_to(REPO))
    if rel in KNOWN:
        request.applymarker(pytest.mark.xfail(strict=True, reason="silences toppra's logger at import (smoothing owners)"))
    top_level = [m.group(0).strip() for m in SIDE_EFFECTS.finditer(path.read_text()) if not m.group(0).startswith((" ", "\t"))]
    assert not top_level, f"{rel} changes global state at import: {top_level}"


def test_view_print_only_and_errors(tmp_path, capsys):
    (tmp_path / "replay.html").write_text("<html><body>x</body></html>")
    assert cli.main(["view", str(tmp_path), "--print-only"]) == 0
    assert capsys.readouterr().out.strip() == (tmp_path / "replay.html").resolve().as_uri()
    assert cli.main(["view", str(tmp_path / "missing"), "--print-only"]) == 2
    assert "no result folder" in capsys.readouterr().err
    assert cli.main(["view", str(tmp_path), "--file", "replay_paper.html"]) == 2
    assert "it has replay.html" in capsys.readouterr().err


def test_view_serves_the_replay_on_localhost(tmp_path):
    (tmp_path / "replay.html").write_text("<html><body>the replay</body></html>")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-m", "planner.cli", "view", str(tmp_path), "--no-browser"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        url = proc.stdout.readline().strip()
        assert re.fullmatch(r"http://127\.0\.0\.1:\d+/replay\.html", url), (url, proc.stderr.read() if proc.poll() else "")
        with urllib.request.urlopen(url, timeout=30) as r:
            assert r.status == 200 and "the replay" in r.read().decode()
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        proc.stdout.close()
        proc.stderr.close()


def test_toppra_is_quiet_only_during_a_solve():
    import logging

    from planner.smoothing.toppra import quiet_toppra

    lg = logging.getLogger("toppra")
    assert lg.level == logging.NOTSET  # importing the smoothers left toppra's logger alone
    with quiet_toppra():
        assert lg.level == logging.ERROR
    assert lg.level == logging.NOTSET
    lg.setLevel(logging.INFO)  # an application that wants toppra's messages keeps them
    try:
        with quiet_toppra():
            assert lg.level == logging.INFO
    finally:
        lg.setLevel(logging.NOTSET)
