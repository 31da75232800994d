"""Execute the notebooks on results that exist, and (with ``--write``) save them with their outputs.

    python notebooks/execute.py --results DIR [--write] [NOTEBOOK ...]

Every notebook reads its inputs from ``PLANNER_RESULTS`` (a folder with one folder per experiment,
``DIR/<experiment>/``; the study notebook reads ``STUDY_RESULTS``, default ``DIR/n_noise_mode_quick``)
and runs no experiment itself: ``make notebooks`` runs the experiments into ``results/`` first, then
this script with ``--write``. The kernel is this interpreter's (a kernel spec in a temporary folder),
started in a temporary working directory with this checkout first on ``PYTHONPATH``. Saved notebooks carry no execution timings, no
``language_info`` (it names this machine's Python) and figures re-encoded as small PNGs (at most
:data:`MAX_WIDTH` px wide, 256 colours), so that a regenerated notebook differs only where its
results do. The tests run :func:`execute` on temporary results and never write.
"""

from __future__ import annotations

import argparse
import base64
import io
import os
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
NOTEBOOKS = sorted(HERE.glob("*.ipynb"))
#: widest figure kept in a saved notebook, px (wider PNGs are scaled down)
MAX_WIDTH = 900


def execute(path: Path | str, env: dict[str, str] | None = None, *, timeout: float = 900.0):
    """``path`` executed top to bottom with ``env`` added to the kernel's environment: the notebook node
    (outputs inline; the file is not written). Raises :class:`nbclient.exceptions.CellExecutionError`
    on the first failing cell."""
    import nbformat
    from ipykernel.kernelspec import install
    from nbclient import NotebookClient

    nb = nbformat.read(str(path), as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs, cell.execution_count = [], None
            cell.metadata.pop("execution", None)
    with tempfile.TemporaryDirectory(prefix="notebook-") as tmp:
        # the kernel is this interpreter (a kernel spec of its own: no other "python3" on JUPYTER_PATH wins)
        install(prefix=str(Path(tmp) / "kernel"), kernel_name="python3")
        kernel_env = {**os.environ, **(env or {}), "MPLBACKEND": "module://matplotlib_inline.backend_inline",
                      # tqdm.auto in a kernel without ipywidgets warns (with this machine's paths) on import
                      "PYTHONWARNINGS": "ignore:IProgress not found",
                      # this checkout's planner, whatever the working directory and the installed copy
                      "PYTHONPATH": os.pathsep.join(filter(None, [str(HERE.parent), (env or {}).get(
                          "PYTHONPATH", os.environ.get("PYTHONPATH", ""))])),
                      "JUPYTER_PATH": os.pathsep.join([str(Path(tmp) / "kernel" / "share" / "jupyter"),
                                                       os.environ.get("JUPYTER_PATH", "")])}
        saved = {k: os.environ.get(k) for k in ("JUPYTER_PATH",)}
        os.environ["JUPYTER_PATH"] = kernel_env["JUPYTER_PATH"]
        try:
            work = Path(tmp) / "cwd"
            work.mkdir()
            client = NotebookClient(nb, kernel_name="python3", timeout=timeout, record_timing=False,
                                    resources={"metadata": {"path": str(work)}})
            client.execute(env=kernel_env)
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    return nb


def text_of(nb) -> str:
    """Everything the code cells printed (stream and plain-text outputs)."""
    parts = []
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        for o in cell.get("outputs", []):
            parts.append(o.get("text", "") or o.get("data", {}).get("text/plain", ""))
    return "".join(parts)


def images_of(nb) -> int:
    """How many PNG figures the outputs hold."""
    return sum("image/png" in o.get("data", {}) for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))


def _small_png(b64: str) -> str:
    """A PNG (base64) scaled to at most :data:`MAX_WIDTH` px wide and quantised to 256 colours (base64)."""
    from PIL import Image

    im = Image.open(io.BytesIO(base64.b64decode(b64)))
    im.load()
    if im.width > MAX_WIDTH:
        im = im.resize((MAX_WIDTH, round(im.height * MAX_WIDTH / im.width)), Image.LANCZOS)
    im = im.convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    out = io.BytesIO()
    im.save(out, format="PNG", optimize=True)
    small = base64.b64encode(out.getvalue()).decode("ascii")
    return small if len(small) < len(b64) else b64


def tidy(nb) -> None:
    """What :func:`execute` leaves that is noise in a committed notebook: interpreter details, big figures."""
    nb.metadata.pop("language_info", None)
    nb.metadata.pop("widgets", None)
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        cell.metadata.pop("execution", None)
        for o in cell.get("outputs", []):
            data = o.get("data", {})
            if "image/png" in data:
                data["image/png"] = _small_png(data["image/png"].replace("\n", ""))
            o.get("metadata", {}).pop("image/png", None)  # sizes of the original figure


def main(argv=None) -> int:
    import nbformat

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("notebooks", nargs="*", type=Path, help="default: every notebooks/*.ipynb")
    ap.add_argument("--results", type=Path, required=True, help="the results folder (PLANNER_RESULTS)")
    ap.add_argument("--write", action="store_true", help="save each notebook in place with its outputs")
    ap.add_argument("--timeout", type=float, default=900.0, help="per cell, s")
    args = ap.parse_args(argv)
    env = {"PLANNER_RESULTS": str(args.results.resolve())}
    for path in args.notebooks or NOTEBOOKS:
        print(f"executing {path}", flush=True)
        nb = execute(path, env, timeout=args.timeout)
        if args.write:
            tidy(nb)
            nbformat.write(nb, str(path))
            print(f"  written with {images_of(nb)} figure(s), {path.stat().st_size / 1e3:.0f} kB", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
