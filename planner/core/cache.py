"""Where the planner keeps what it builds once and reuses across runs (compiled kernels, serialised solvers).

The directory is ``$POLYSHAPE_CACHE_DIR`` when set, else
``$XDG_CACHE_HOME/polyshape-planner``, else ``~/.cache/polyshape-planner``.
Entries are keyed by the structure they were built for and the versions of
the libraries that built them (see the users of :func:`cache_dir`), so a
stale entry is never read; deleting the directory is always safe.
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "POLYSHAPE_CACHE_DIR"


def cache_root() -> Path:
    """The cache directory (not created)."""
    if os.environ.get(ENV_VAR):
        return Path(os.environ[ENV_VAR]).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "polyshape-planner"


def cache_dir(*parts: str) -> Path | None:
    """``cache_root() / parts``, created; None when it cannot be created (then nothing is cached)."""
    path = cache_root().joinpath(*parts)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    return path if os.access(path, os.W_OK) else None
