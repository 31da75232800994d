"""Running a notebook in a test: on the inputs the test made, in a temporary working directory, never saved.

The executor is the one ``make notebooks`` uses (``notebooks/execute.py``).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ROOT / "notebooks"

_spec = importlib.util.spec_from_file_location("notebook_execute", NOTEBOOKS / "execute.py")
executor = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(executor)


def run_notebook(name: str, env: dict[str, str], timeout: float = 600.0):
    """``notebooks/<name>`` executed with ``env`` (e.g. ``PLANNER_RESULTS``): ``(notebook, printed text)``.

    Asserts that no cell raised and that the run wrote nothing into ``notebooks/`` (the committed notebook,
    with its outputs, is left as it is)."""
    path = NOTEBOOKS / name
    before = {p.name: p.read_bytes() for p in NOTEBOOKS.iterdir() if p.is_file()}
    nb = executor.execute(path, env, timeout=timeout)
    after = {p.name: p.read_bytes() for p in NOTEBOOKS.iterdir() if p.is_file()}
    assert after == before, "executing a notebook changed notebooks/"
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors, errors
    return nb, executor.text_of(nb)
