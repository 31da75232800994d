"""The examples run and import only from the front door; the README is a front page; the docs generator.

* every ``examples/*.py`` runs as a script (``__main__``, in this interpreter, from a temporary working
  directory) and prints what its docstring says;
* every Python block of the README and of ``docs/extending.md``, and the front door's docstring example,
  imports only from ``planner`` (``import planner`` or ``from planner import NAME`` with ``NAME`` in
  ``planner.__all__``) and runs;
* ``docs/generate.py`` writes the tables of ``docs/results.md`` from a results folder and ``--check``
  notices a stale page.
"""

from __future__ import annotations

import ast
import importlib.util
import json
import re
import runpy
import sys
import textwrap
import types
from pathlib import Path

import numpy as np
import pytest

import planner
from planner.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
EXAMPLES = sorted((ROOT / "examples").glob("*.py"))
#: the project's own packages: code outside them may use only the front door
PROJECT = ("planner", "robots", "experiments")

_spec = importlib.util.spec_from_file_location("docs_generate", ROOT / "docs" / "generate.py")
generate = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = generate  # its dataclasses look their module up
_spec.loader.exec_module(generate)


def python_blocks(path: Path) -> list[str]:
    """The fenced ``python`` blocks of a Markdown file, in order."""
    return re.findall(r"^```python\n(.*?)^```", path.read_text(), re.M | re.S)


def run_block(code: str, label: str) -> dict:
    """Run ``code`` as a module of its own (as a reader would paste it); its namespace."""
    module = types.ModuleType(re.sub(r"\W", "_", label))
    sys.modules[module.__name__] = module
    try:
        exec(compile(code, label, "exec", dont_inherit=True), module.__dict__)
    finally:
        del sys.modules[module.__name__]
    return module.__dict__


def foreign_imports(code: str) -> list[str]:
    """The imports of ``code`` that reach into the project other than through the front door."""
    bad = []
    for node in ast.walk(ast.parse(code)):
        if isinstance(node, ast.Import):
            bad += [a.name for a in node.names if a.name.split(".")[0] in PROJECT and a.name != "planner"]
        elif isinstance(node, ast.ImportFrom):
            top = (node.module or "").split(".")[0]
            if node.level or (top in PROJECT and node.module != "planner"):
                bad.append(f"from {'.' * node.level}{node.module} import ...")
            elif node.module == "planner":
                bad += [f"from planner import {a.name}" for a in node.names if a.name not in planner.__all__]
    return bad


def docstring_example() -> str:
    """The example of the front door's docstring (the indented block after ``::``)."""
    found = re.search(r"::\n\n((?:    .*\n|\n)+)", planner.__doc__)
    assert found, "planner/__init__.py's docstring has no example"
    return textwrap.dedent(found.group(1))


SOURCES = ([(p.relative_to(ROOT).as_posix(), p.read_text()) for p in EXAMPLES]
           + [(f"README.md block {i + 1}", b) for i, b in enumerate(python_blocks(README))]
           + [(f"docs/extending.md block {i + 1}", b)
              for i, b in enumerate(python_blocks(ROOT / "docs" / "extending.md"))]
           + [("planner/__init__.py docstring", docstring_example())])


def test_the_import_check_tells_the_front_door_from_the_rest():
    assert foreign_imports("import numpy as np\nimport planner\nfrom planner import plan, Column\n") == []
    assert foreign_imports("from planner.world.scenario import paper_column") != []
    assert foreign_imports("import planner.cli") != [] and foreign_imports("import robots") != []
    assert foreign_imports("from planner import smoothing") != []  # a submodule, not a name of the door
    assert foreign_imports("from . import x") != []


@pytest.mark.parametrize("label, code", SOURCES, ids=[s[0] for s in SOURCES])
def test_imports_only_the_front_door(label, code):
    assert foreign_imports(code) == [], label


def test_every_example_is_listed():
    assert {p.name for p in EXAMPLES} == {"plan_around_column.py", "controller_loop.py", "replay_sensor_log.py",
                                          "custom_obstacle.py"}


def run_example(name: str, tmp_path: Path, monkeypatch, capsys) -> str:
    """Run ``examples/<name>`` as ``python examples/<name>`` would (``__main__``, its own ``sys.argv``, the
    working directory ``tmp_path``), in this interpreter: what it prints."""
    path = ROOT / "examples" / name
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "argv", [str(path)])
    capsys.readouterr()
    runpy.run_path(str(path), run_name="__main__")
    assert list(tmp_path.iterdir()) == [], "an example leaves nothing in its working directory"
    return capsys.readouterr().out


def test_plan_around_column(tmp_path, monkeypatch, capsys):
    out = run_example("plan_around_column.py", tmp_path, monkeypatch, capsys)
    scores = dict(re.findall(r"^  (\w+) +(\S+)$", out, re.M))
    assert scores["colliding_waypoints"] == "0" and scores["silent_collisions"] == "0"
    assert float(scores["min_true_clearance_m"]) > 0.03  # the margin, against the true column
    assert "completed fraction 1.00" in out


def test_controller_loop(tmp_path, monkeypatch, capsys):
    out = run_example("controller_loop.py", tmp_path, monkeypatch, capsys)
    rows = re.findall(r"^t = +([\d.]+) s  (\w+) .* true clearance ([+-][\d.]+) m", out, re.M)
    statuses = [s for _, s, _ in rows]
    assert statuses[0] == "moving" and "avoiding" in statuses  # it sensed the column
    assert all(float(c) > 0.0 for _, _, c in rows)
    assert float(rows[-1][0]) >= 5.0
    # two seconds on the wall clock: how the controller kept it (any machine: no number asserted but the count)
    wall = re.search(r"^wall clock: (\d+) deadline miss\(es\) in (\d+) steps", out, re.M)
    assert wall and 0 < int(wall.group(2)) <= 200 and int(wall.group(1)) <= int(wall.group(2))


def test_replay_sensor_log(tmp_path, monkeypatch, capsys):
    out = run_example("replay_sensor_log.py", tmp_path, monkeypatch, capsys)
    assert re.search(r"first line: b'\$ECHO,0,0,\d+,\d+,\d+,0\*[0-9A-F]{2}\\r\\n'", out)
    points = re.findall(r"^seq +(\d+)  (\w+) +critical points \(world, m\): (.*)$", out, re.M)
    assert len(points) == 20
    held = [int(s) for s, _, p in points if p != "-"]
    assert held and points[0][2] == "-" and points[-1][2] == "-"  # created on the way in, released going out
    assert held == list(range(held[0], held[-1] + 1))
    assert "'good': 20" in out and "'garbage': 0" in out


def test_custom_obstacle(tmp_path, monkeypatch, capsys):
    out = run_example("custom_obstacle.py", tmp_path, monkeypatch, capsys)
    rows = re.findall(r"^(\w+) +sensed: (\d+) spheres.*true clearance ([+-][\d.]+) m", out, re.M)
    found = {mode: (int(n), float(c)) for mode, n, c in rows}
    assert set(found) == {"paper", "clearance"}
    assert found["clearance"][0] > 0 and found["clearance"][1] > 0.0  # sensed, and kept clear
    assert found["paper"][1] < found["clearance"][1]


def test_readme_blocks_run():
    blocks = python_blocks(README)
    assert len(blocks) == 3, "the README shows three examples"
    first = run_block(blocks[0], "README.md block 1")
    assert first["scores"]["colliding_waypoints"] == 0 and first["planned"].completed_fraction == 1.0
    second = run_block(blocks[1], "README.md block 2")
    assert second["run"].n_readings > 0 and np.nanmin(second["run"].true_clearance) > 0.0
    # on the wall clock how far the arm gets in 3 s depends on the machine (a loaded one holds it while its
    # planner's answers are overdue), never whether it stays clear; the deterministic avoidance of the column is
    # tests/test_control.py's, in lock-step
    run = second["run"]
    assert run.info["clock"] == "wall" and run.info["steps"] + run.info["skipped_periods"] == len(run.t)
    assert run.info["deadline_misses"] >= 0 and run.planner_requests > 0
    third = run_block(blocks[2], "README.md block 3")
    assert third["result"].success and len(third["result"].coefficients) == 4  # degree 2 + 1


def test_front_door_docstring_example_runs(capsys):
    run_block(docstring_example(), "planner/__init__.py docstring")
    assert float(capsys.readouterr().out.strip().splitlines()[-1]) > 0.0


def _subcommands(capsys) -> set[str]:
    capsys.readouterr()
    assert cli_main(["--help"]) == 0
    out = capsys.readouterr().out
    return set(re.search(r"\{([\w,-]+)\}", out).group(1).split(","))


def test_readme_is_a_front_page(capsys):
    text = README.read_text()
    assert len(text.splitlines()) <= 200
    fences = re.findall(r"^```(\w*)\n(.*?)^```", text, re.M | re.S)
    quick = [body for lang, body in fences if lang == "sh" and "make demo" in body]
    assert quick and [ln.split("#")[0].strip() for ln in quick[0].splitlines()] == ["make demo", "make test"]
    assert not re.search(r"\b(?=[0-9a-f]*[a-f])(?=[0-9a-f]*\d)[0-9a-f]{7,40}\b", text), "no commit hashes"
    assert "load average" not in text
    listed = set(re.findall(r"^\| `planner (\w+)", text, re.M))
    assert listed == _subcommands(capsys), "the CLI table lists every subcommand"
    for target in re.findall(r"\]\(([^)#]+)", text):
        if "://" not in target:
            assert (ROOT / target).exists(), target


# ------------------------------------------------------------------------------------------- docs/generate.py
def _write(path: Path, doc) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc))


@pytest.fixture
def results(tmp_path):
    """A small results folder in the experiments' and benchmarks' shapes."""
    r = tmp_path / "results"
    _write(r / "semicircle_free" / "metrics.json",
           {"n_waypoints": 61, "ik_success_rate": 1.0, "ik_solve_time_ms": {"median": 0.0213, "p99": 1.5},
            "arm": {"n_links": 4, "link_lengths_m": [0.25] * 4}})
    _write(r / "paper_semicircle_column" / "metrics.json",
           {"n_waypoints": 61, "min_clearance_m": {"free": -0.06, "paper": -0.0496, "clearance": 0.06117},
            "collision_waypoints": {"free": 17, "paper": 17, "clearance": 0},
            "status_counts": {"paper": {"ok": 61, "frozen": 0}, "clearance": {"ok": 60, "frozen": 1}},
            "offline_vs_closed_loop": [{"run": "offline plan (clearance)", "min_true_clearance_m": 0.06117},
                                       {"run": "closed loop (controller)", "min_true_clearance_m": 0.08939}],
            "closed_loop": {"done": True, "step_ms_median": 1.3345}})
    _write(r / "compare_smoothing" / "comparison.json",
           [{"scenario": "paper_semicircle_column", "method": "raw", "peak_acceleration": 68.5496},
            {"scenario": "paper_semicircle_column", "method": "ruckig", "peak_acceleration": 10.0}])
    _write(r / "compare_smoothing" / "metrics.json",
           {"quick": True, "ratios_raw_over_method": {"paper_semicircle_column": {"ruckig": {"peak_acceleration": 6.855}}},
            "wall_time_s": 12.5})
    _write(r / "benchmarks" / "demo_time.json",
           {"commit": "abc1234", "load_average_before": [0.5, 0.4, 0.3],
            "runs": {"first": {"wall_s": 58.7, "exit_status": 0}, "second": {"wall_s": 46.8, "exit_status": 0}}})
    doc = tmp_path / "results.md"
    doc.write_text((ROOT / "docs" / "results.md").read_text())
    return r, doc


def _block(text: str, name: str) -> str:
    return generate._marker(name).search(text).group(2)


def test_generator_writes_the_tables(results):
    r, doc = results
    assert generate.main(["--results", str(r), "--doc", str(doc)]) == 0
    text = doc.read_text()
    col = _block(text, "paper_semicircle_column")
    assert "Command: `planner experiment paper_semicircle_column` (input: " \
           "`results/paper_semicircle_column/metrics.json`)." in col
    assert "Machine conditions: not recorded in the JSON." in col
    assert "| mode | min_clearance_m | collision_waypoints |" in col
    assert "| clearance | 0.06117 | 0 |" in col and "| free | -0.06 | 17 |" in col
    assert "| clearance | 60 | 1 |" in col  # the statuses per mode
    assert "| closed loop (controller) | 0.08939 |" in col
    assert "| closed_loop.done | yes |" in col and "| closed_loop.step_ms_median | 1.335 |" in col
    free = _block(text, "semicircle_free")
    assert "| ik_solve_time_ms.median | 0.0213 |" in free and "link_lengths_m" not in free
    smooth = _block(text, "compare_smoothing_ratios")
    assert "`planner experiment compare_smoothing --quick`" in smooth
    assert "| scenario | method | peak_acceleration |" in smooth and "| paper_semicircle_column | ruckig | 6.855 |" in smooth and "| wall_time_s | 12.5 |" in smooth
    assert "| paper_semicircle_column | ruckig | 10 |" in _block(text, "compare_smoothing")
    demo = _block(text, "demo_time")
    assert "Machine conditions: commit abc1234, load_average_before 0.5 / 0.4 / 0.3." in demo
    assert "| first | 58.7 | 0 |" in demo
    # a section without input keeps what it had
    assert _block(text, "random_scenes") == _block((ROOT / "docs" / "results.md").read_text(), "random_scenes")
    # ... and the prose around the markers is untouched
    assert text.split("<!--")[0] == (ROOT / "docs" / "results.md").read_text().split("<!--")[0]


def test_generator_check_finds_a_stale_page(results, capsys):
    r, doc = results
    generate.main(["--results", str(r), "--doc", str(doc)])
    assert generate.main(["--results", str(r), "--doc", str(doc), "--check"]) == 0
    written = doc.read_text()
    _write(r / "paper_semicircle_column" / "metrics.json", {"n_waypoints": 181})
    assert generate.main(["--results", str(r), "--doc", str(doc), "--check"]) == 1
    assert "stale in paper_semicircle_column" in capsys.readouterr().out
    assert doc.read_text() == written  # --check writes nothing
    assert generate.main(["--results", str(r / "nothing"), "--doc", str(doc), "--check"]) == 2
    doc.write_text(written.replace("<!-- END generated: ik_latency -->", ""))
    assert generate.main(["--results", str(r), "--doc", str(doc)]) == 2  # a marker is missing


def test_committed_results_page_has_every_marker_once():
    text = (ROOT / "docs" / "results.md").read_text()
    for section in generate.SECTIONS:
        assert text.count(f"<!-- BEGIN generated: {section.name} -->") == 1, section.name
        assert text.count(f"<!-- END generated: {section.name} -->") == 1, section.name


def test_generator_writes_the_suite_time_with_its_conditions(tmp_path):
    """benchmarks/test_time.py's JSON: the core speed is a condition, the slowest files a table, and the
    per-test durations (a list of 2000-odd lines) stay out of the page."""
    spec = importlib.util.spec_from_file_location("bench_test_time", ROOT / "benchmarks" / "test_time.py")
    test_time = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(test_time)
    assert test_time.quiet_note(0.4, test_time.QUIET_CORE_S) == ""
    note = test_time.quiet_note(1.6, 1.3 * test_time.QUIET_CORE_S)
    assert "under load 1.60" in note and "slowed to 1.30 x" in note
    doc = {"wall_s": 208.1, "target_s": 240.0, "passes_target": True, "commit": "abc1234", "cpu_count": 2,
           "load_average_before": 0.88, "load_average_after": 2.68, "core_speed_s_before": 0.74,
           "core_speed_s_after": 0.69, "core_speed_s_quiet": 0.7, "test_time_s": 384.0,
           "slowest": ["21.22s setup    tests/test_comparison.py::test_rows"],
           "slowest_files": [{"file": "tests/test_control.py", "seconds": 28.6}],
           "per_file": [{"file": "tests/test_control.py", "seconds": 28.6}],
           "durations": ["21.22s setup    tests/test_comparison.py::test_rows", "0.01s call    tests/a.py::b"]}
    (section,) = [s for s in generate.SECTIONS if s.name == "test_time"]
    block = generate.render(section, doc)
    assert "Command: `python benchmarks/test_time.py --json results/benchmarks/test_time.json`" in block
    assert "cpu_count 2, load_average_before 0.88, load_average_after 2.68, core_speed_s_before 0.74" in block
    assert "| tests/test_control.py | 28.6 |" in block and "| wall_s | 208.1 |" in block
    assert "| passes_target | yes |" in block and "tests/a.py::b" not in block
