"""Stills of a replay by headless chromium, and where a world point lands on them.

:func:`screenshot` renders a replay page (software WebGL, offline) at an
animation time and writes a PNG; :func:`project` gives the pixel of a world
point as the replay's camera sees it (meshcat's perspective camera), which
is how the browser tests check that the arm is drawn where Pinocchio puts it.
"""

from __future__ import annotations

import logging
import math
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image

from planner.core.errors import MissingFile, SolverError
from planner.viz.hud import CURTAIN_RGB
from planner.viz.replay_scene import CAMERA_POSITION

log = logging.getLogger(__name__)

#: meshcat's default camera: vertical field of view, deg
CAMERA_FOV_DEG = 75.0


def project(points: np.ndarray, width: int, height: int, camera: Sequence[float] = CAMERA_POSITION,
            fov_deg: float = CAMERA_FOV_DEG) -> np.ndarray:
    """Pixel coordinates ``(u, v)`` (u right, v down, px) of world points (K, 3) in m, as the replay's camera sees them.

    The replay's camera sits at ``camera`` (world, m), looks at the world origin with +Z up and has
    meshcat's perspective (``fov_deg`` vertical, aspect ``width / height``).
    """
    c = np.asarray(camera, float)
    f = -c / np.linalg.norm(c)  # forward
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = np.asarray(points, float).reshape(-1, 3) - c
    x, y, z = d @ r, d @ u, d @ f
    t = math.tan(math.radians(fov_deg) / 2)
    ndc_x = x / (z * t * width / height)
    ndc_y = y / (z * t)
    return np.column_stack([(ndc_x + 1) / 2 * width, (1 - ndc_y) / 2 * height])


#: flags of a headless, offline, software-WebGL chromium (Debian's ``chromium`` package)
CHROMIUM_FLAGS = ("--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                  "--no-first-run", "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--hide-scrollbars", "--mute-audio")


def find_chromium() -> str | None:
    """Path of a chromium executable (``chromium``, ``chromium-browser``, ``google-chrome``) or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        p = shutil.which(name)
        if p:
            return p
    return None


def screenshot(html: Path | str, png: Path | str, *, t: float | None = None, hud: bool = True,
               width: int = 800, height: int = 600, budget_ms: int = 4000, chromium: str | None = None,
               timeout_s: float = 120.0, retries: int = 3) -> Path:
    """A PNG still of a replay at animation time ``t`` (s; ``None``: as it plays), by headless chromium.

    ``budget_ms`` is chromium's ``--virtual-time-budget`` (virtual ms the page runs before the
    still: loading the inline commands takes a few hundred). A fresh ``--user-data-dir`` in a
    temporary folder is used and removed. The page hides itself behind a curtain until the replay
    is loaded and seeked; a still of the curtain is retaken with twice the budget, up to
    ``retries`` times, so a loaded machine never yields a still of the wrong time.

    Raises:
        FileNotFoundError: no chromium (install Debian's ``chromium``: ``make browser``).
        RuntimeError: chromium failed or wrote no PNG (its stderr is in the message), or the replay
            was still loading after every retry.
    """
    exe = chromium or find_chromium()
    if exe is None:
        raise MissingFile("no chromium found: install it (Debian: apt-get install chromium, or make browser)")
    html, png = Path(html).resolve(), Path(png).resolve()
    if not html.is_file():
        raise MissingFile(f"no replay at {html}")
    png.parent.mkdir(parents=True, exist_ok=True)
    frag = "&".join(([f"t={float(t):g}"] if t is not None else []) + ([] if hud else ["hud=0"]))
    url = html.as_uri() + (f"#{frag}" if frag else "")
    budget = int(budget_ms)
    for attempt in range(retries + 1):
        with tempfile.TemporaryDirectory(prefix="replay-chromium-") as profile:
            cmd = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={int(width)},{int(height)}",
                   f"--virtual-time-budget={budget}", f"--screenshot={png}", url]
            if png.exists():
                png.unlink()
            proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        if proc.returncode != 0 or not png.exists():
            raise SolverError(f"chromium failed (exit {proc.returncode}) on {url}: {proc.stderr.strip()[-2000:]}")
        with Image.open(png) as im:
            px = np.asarray(im.convert("RGB"))
        curtain = np.all(px == np.asarray(CURTAIN_RGB, dtype=px.dtype), axis=2).mean()
        if curtain < 0.5:
            return png
        log.info("replay still loading after %d virtual ms (attempt %d); retrying with twice the budget",
                 budget, attempt + 1)
        budget *= 2
    raise SolverError(f"the replay {html.name} was still loading after {budget // 2} virtual ms "
                       f"({retries + 1} attempts); the still would not show the requested time")
