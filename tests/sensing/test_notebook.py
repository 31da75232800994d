"""notebooks/sensing.ipynb runs top to bottom on a quick sensing_accuracy run of its own (in a temporary folder)."""

from __future__ import annotations

import json

from experiments import sensing_accuracy
from tests.notebook_checks import executor, run_notebook


def test_sensing_notebook_executes(tmp_path):
    sensing_accuracy.run(out_dir=tmp_path / "sensing_accuracy", quick=True)
    nb, text = run_notebook("sensing.ipynb", {"PLANNER_RESULTS": str(tmp_path)}, timeout=300)
    n = json.loads((tmp_path / "sensing_accuracy" / "metrics.json").read_text())["n_trials"]
    assert f"trials per configuration: {n} (quick)" in text
    assert "facing wall saturated: 100% noise-free" in text
    assert executor.images_of(nb) >= 2  # the two figures, inline
