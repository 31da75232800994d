"""notebooks/sensing.ipynb runs top to bottom (it runs the quick experiment when results are missing)."""

from __future__ import annotations

import sys
from pathlib import Path

import nbformat
from nbclient import NotebookClient

REPO = Path(__file__).resolve().parents[2]


def test_sensing_notebook_executes(tmp_path, monkeypatch):
    nb = nbformat.read(REPO / "notebooks" / "sensing.ipynb", as_version=4)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    # the kernel must be the venv's python (the one running the tests)
    from ipykernel.kernelspec import install

    kdir = tmp_path / "kernels"
    install(prefix=str(kdir), kernel_name="python3")
    monkeypatch.setenv("JUPYTER_PATH", str(kdir / "share" / "jupyter"))
    assert Path(sys.executable).exists()
    client = NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(REPO / "notebooks")}})
    client.execute()
    outputs = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "facing wall saturated: 100% noise-free" in outputs
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors, errors
