"""notebooks/sensing.ipynb runs top to bottom on a quick sensing_accuracy run of its own (in a temporary folder)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_sensing_notebook_executes(tmp_path):
    sys.path.insert(0, str(REPO / "experiments"))
    import sensing_accuracy

    from tests.notebook_checks import executor, run_notebook

    sensing_accuracy.run(out_dir=tmp_path / "sensing_accuracy", quick=True)
    nb, text = run_notebook("sensing.ipynb", {"PLANNER_RESULTS": str(tmp_path)}, timeout=300)
    n = json.loads((tmp_path / "sensing_accuracy" / "metrics.json").read_text())["n_trials"]
    assert f"trials per configuration: {n} (quick)" in text
    assert "facing wall saturated: 100% noise-free" in text
    assert executor.images_of(nb) >= 2  # the two figures, inline
