"""Wall time of ``make demo`` after set-up: a first run on a fresh clone with empty caches, then a second run.

``make demo`` is ``python -m planner.cli experiment demo`` once the virtualenv
exists (set-up: ``make install``, not timed here). This script clones the
repository (``git clone`` of the current checkout's HEAD) into a temporary
folder and runs the demo there twice with this interpreter:

1. **first run**: a fresh clone (no ``results/``) with an empty planner cache
   (``POLYSHAPE_CACHE_DIR``: compiled numba kernels, serialised trajopt
   solvers) and an empty matplotlib cache (``MPLCONFIGDIR``), as on a machine
   that has just been set up;
2. **second run**: the same clone and caches, as a user who runs it again.

Each run's wall time is printed with the time of each experiment (from one
"results written to" line of the demo's output to the next; the first one
includes the interpreter's start and imports). On two cores the demo runs as
two concurrent processes whose output arrives whole when each ends
(``planner experiment demo --jobs 2``: the smoothing comparison's parts beside
the other experiments, gathered at the end), so these per-experiment times are
the gaps between the ends of the experiments, not their durations; the total is
exact. The comparison's parts' own wall times are in its ``metrics.json``
(``parts_wall_time_s``). The issue's targets: first run within 120 s, second
within 60 s on the 2-core machine.

Run: ``python benchmarks/demo_time.py [--json OUT] [--keep]``
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TARGETS = {"first": 120.0, "second": 60.0}  # s


def run_demo(clone: Path, env: dict) -> tuple[float, dict[str, float], int]:
    """One demo in ``clone``: ``(wall time s, per-experiment wall time s, exit status)``."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "planner.cli", "experiment", "demo"], cwd=clone, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    stamps: dict[str, float] = {}
    last = t0
    for line in proc.stdout:  # each experiment ends with "results written to <folder>"
        if line.startswith("results written to"):
            now = time.perf_counter()
            stamps[Path(line.split("results written to", 1)[1].strip()).name] = now - last
            last = now
    rc = proc.wait()
    return time.perf_counter() - t0, stamps, rc


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", default=None, help="also write the timings as JSON")
    ap.add_argument("--keep", action="store_true", help="keep the temporary clone (its path is printed)")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="demo_time_"))
    clone = tmp / "clone"
    subprocess.run(["git", "clone", "--quiet", str(REPO), str(clone)], check=True)
    env = {**os.environ, "POLYSHAPE_CACHE_DIR": str(tmp / "cache"), "MPLCONFIGDIR": str(tmp / "mpl"),
           "MPLBACKEND": "Agg", "PYTHONPATH": str(clone)}
    out = {"commit": subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=clone, capture_output=True,
                                    text=True).stdout.strip(),
           "load_average_before": os.getloadavg(), "runs": {}}
    for name in ("first", "second"):
        wall, per, rc = run_demo(clone, env)
        out["runs"][name] = {"wall_s": wall, "experiments_s": per, "exit_status": rc}
        verdict = "PASS" if rc == 0 and wall <= TARGETS[name] else "FAIL"
        parts = ", ".join(f"{k} {v:.1f} s" for k, v in per.items())
        print(f"{name} run: {wall:.1f} s (target {TARGETS[name]:.0f} s: {verdict}; exit {rc}) [{parts}]", flush=True)
    out["load_average_after"] = os.getloadavg()
    print(f"load average before {out['load_average_before'][0]:.2f}, after {out['load_average_after'][0]:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))
    if args.keep:
        print(f"clone kept in {clone}")
    else:
        subprocess.run(["rm", "-rf", str(tmp)], check=False)
    return out


if __name__ == "__main__":
    main()
