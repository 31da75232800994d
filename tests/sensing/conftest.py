"""Fixtures of the sensing tests: the firmware ELF and the simavr harness."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
FIRMWARE_ELF = REPO / "firmware" / "build-uno" / "echo_triplet.elf"
HARNESS = REPO / "firmware" / "sim" / "build" / "echo_sim"


def _in_ci() -> bool:
    return os.environ.get("CI", "").lower() in ("1", "true", "yes")


@pytest.fixture(scope="session")
def firmware_paths() -> tuple[Path, Path]:
    """(ELF, harness); skipped with a reason when not built, except in CI, where that fails."""
    missing = [str(p) for p in (FIRMWARE_ELF, HARNESS) if not p.exists()]
    if missing:
        msg = f"firmware not built ({', '.join(missing)} missing): run `make firmware`"
        if _in_ci():
            pytest.fail(msg + " (CI=true: the firmware tests must run)")
        pytest.skip(msg)
    return FIRMWARE_ELF, HARNESS


class SimBoard:
    """A running echo_sim in --pty mode."""

    def __init__(self, harness: Path, elf: Path, args: list[str], tmp: Path) -> None:
        self.stderr_path = tmp / "echo_sim.stderr"
        self._stderr = open(self.stderr_path, "wb")
        self.proc = subprocess.Popen(
            [str(harness), "--pty", *args, str(elf)], stdout=subprocess.PIPE, stderr=self._stderr
        )
        line = self.proc.stdout.readline().decode()  # type: ignore[union-attr]
        if not line.startswith("PTY "):
            self.stop()
            raise RuntimeError(f"echo_sim did not announce a pty: {line!r}, stderr: {self.stderr_path.read_text()}")
        self.pty = line.split()[1]

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._stderr.close()


@pytest.fixture
def sim_board(firmware_paths, tmp_path):
    """Factory: ``sim_board(args) -> SimBoard`` (stopped at teardown)."""
    elf, harness = firmware_paths
    boards: list[SimBoard] = []

    def start(args: list[str]) -> SimBoard:
        b = SimBoard(harness, elf, args, tmp_path)
        boards.append(b)
        return b

    yield start
    for b in boards:
        b.stop()


def wait_for(pred, timeout: float = 5.0, step: float = 0.02) -> bool:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(step)
    return bool(pred())
