"""Wall time of the whole test suite as ``make test`` runs it, with empty caches and the machine's load.

``make test`` (once the virtualenv exists and the firmware is built) is ``python -m pytest`` with the
options of ``pyproject.toml`` and ``-n auto --dist loadfile`` (pytest-xdist on every core, a test file on one worker so that its module fixtures are built once), as the Makefile runs it. This script builds the firmware
(``make -C firmware all``, not timed), runs the suite in this checkout with this interpreter and with
empty planner and matplotlib caches (as on a machine just set up), and prints:

* the wall time of the run and pytest's closing line (passed, failed, skipped);
* the commit and whether the work tree has uncommitted changes;
* the load average (1 min) before and after, and the number of cores: a figure measured under load
  is not the quiet-machine figure, and is said to be so;
* the machine's speed before and after: the seconds one core takes for a fixed pure-Python loop (the sum of
  the squares below 10^7; about 0.7 s on the quiet development machine): a virtual machine's host may slow
  it down with no load inside it, and the suite's wall time then grows in proportion;
* the 15 slowest tests and the 12 slowest test files (pytest's ``--durations=0``, setup, call and teardown
  summed per file: with ``--dist loadfile`` a file runs on one worker, so the slowest file bounds the wall time);
  ``--json`` also keeps every test's setup, call and teardown time, slowest first.

The target of the redesign: the whole suite within 240 s on the quiet 2-core machine.

Run: ``python benchmarks/test_time.py [--json OUT] [-- PYTEST_ARGS...]``
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TARGET_S = 240.0
#: the fixed loop's time on one core of the quiet development machine, s
QUIET_CORE_S = 0.70
DURATION = re.compile(r"^\s*([\d.]+)s (?:setup|call|teardown)\s+([^:\s]+)::")


def core_speed_s() -> float:
    """Seconds for the sum of the squares below 10^7 in pure Python (the best of three runs)."""
    best = float("inf")
    for _ in range(3):
        t = time.perf_counter()
        sum(i * i for i in range(10**7))
        best = min(best, time.perf_counter() - t)
    return best


def quiet_note(load_before: float, speed_before: float) -> str:
    """What says a figure is not the quiet machine's: load before the run (the load after it is the suite's own,
    about the number of cores) or a core slower than the quiet one by a fifth."""
    notes = ([f"measured under load {load_before:.2f}"] if load_before >= 1.5 else []) + (
        [f"on a host slowed to {speed_before / QUIET_CORE_S:.2f} x the quiet core time"]
        if speed_before > 1.2 * QUIET_CORE_S else [])
    return "".join(", " + n for n in notes)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON here")
    ap.add_argument("pytest_args", nargs="*", help="extra pytest arguments (after --)")
    args = ap.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="test-time-"))
    subprocess.run(["make", "-s", "-C", str(REPO / "firmware"), "all"], check=True, stdout=subprocess.DEVNULL)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True,
                            text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "status", "--porcelain"], cwd=REPO, capture_output=True,
                                text=True).stdout.strip())
    env = dict(os.environ, MPLBACKEND="Agg", POLYSHAPE_CACHE_DIR=str(tmp / "cache"),
               MPLCONFIGDIR=str(tmp / "mpl"))
    load0 = os.getloadavg()[0]
    speed0 = core_speed_s()
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "pytest", "-n", "auto", "--dist", "loadfile", "-p", "no:cacheprovider",
                           "--durations=0", "--durations-min=0",
                           *args.pytest_args], cwd=REPO, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    load1 = os.getloadavg()[0]
    speed1 = core_speed_s()
    lines = proc.stdout.strip().splitlines()
    closing = next((ln for ln in reversed(lines) if re.search(r"\d+ (passed|failed)", ln)), "(no closing line)")
    timed = sorted(((float(m.group(1)), m.string.strip(), m.group(2)) for m in map(DURATION.match, lines) if m),
                   reverse=True)  # (seconds, the report's line, the test file), slowest first
    slowest = [ln for _, ln, _ in timed[:15]]
    per_file: dict[str, float] = {}
    for sec, _, f in timed:
        per_file[f] = per_file.get(f, 0.0) + sec
    files = sorted(per_file.items(), key=lambda kv: -kv[1])
    print(f"commit {commit}{' (with uncommitted changes)' if dirty else ''}")
    print(f"cores {os.cpu_count()}, load average (1 min) {load0:.2f} before, {load1:.2f} after")
    print(f"core speed: {speed0:.2f} s before, {speed1:.2f} s after for the fixed loop (quiet machine: about "
          f"{QUIET_CORE_S:.2f} s)")
    print(f"whole suite: {wall:.1f} s  (target {TARGET_S:.0f} s on the quiet 2-core machine: "
          f"{'PASS' if wall <= TARGET_S else 'FAIL'}{quiet_note(load0, speed0)})")
    print(closing)
    if slowest:
        print("slowest:\n  " + "\n  ".join(slowest))
    if files:
        print(f"test time {sum(per_file.values()):.0f} s in {len(files)} files; slowest files:")
        print("\n".join(f"  {sec:7.1f} s  {f}" for f, sec in files[:12]))
    if args.json:
        # the machine's conditions under the names docs/generate.py shows as conditions
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "wall_s": wall, "target_s": TARGET_S, "passes_target": wall <= TARGET_S, "closing": closing,
            "returncode": proc.returncode, "commit": commit + (" (with uncommitted changes)" if dirty else ""),
            "cpu_count": os.cpu_count(), "load_average_before": load0, "load_average_after": load1,
            "core_speed_s_before": speed0, "core_speed_s_after": speed1, "core_speed_s_quiet": QUIET_CORE_S,
            "test_time_s": sum(per_file.values()),
            "slowest": slowest,
            "slowest_files": [{"file": f, "seconds": sec} for f, sec in files[:12]],
            "per_file": [{"file": f, "seconds": sec} for f, sec in files],
            "durations": [ln for _, ln, _ in timed]}, indent=2))
    subprocess.run(["rm", "-rf", str(tmp)], check=False)
    return proc.returncode


if __name__ == "__main__":
    raise SystemExit(main())
