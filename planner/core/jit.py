"""Optional numba compilation of the library's numerical kernels (the structured solver, the geometry, the fast loop).

:func:`jit` compiles a plain-Python kernel with numba when numba is
importable (``nopython``, ``nogil``, NumPy's error model, so a division by
zero gives inf or NaN as in NumPy) and returns it unchanged otherwise: the
kernels are written so that both give identical results, the interpreted
path only slower. ``POLYSHAPE_NO_NUMBA=1`` forces the interpreted path. The
machine code is cached in :func:`planner.core.cache.cache_dir` ``/numba``
(unless ``NUMBA_CACHE_DIR`` says otherwise), so a later run loads it instead
of compiling again.
"""

from __future__ import annotations

import os

from planner.core.cache import cache_dir

try:  # pragma: no cover - exercised by whichever path the environment has
    if os.environ.get("POLYSHAPE_NO_NUMBA"):
        raise ImportError("disabled by POLYSHAPE_NO_NUMBA")
    import numba

    _NUMBA_CACHE = cache_dir("numba")
    if _NUMBA_CACHE is not None and not os.environ.get("NUMBA_CACHE_DIR"):
        numba.config.CACHE_DIR = str(_NUMBA_CACHE)  # compiled kernels persist across runs

    def jit(f):
        """``f`` compiled by numba (machine code cached on disk when the cache directory is writable)."""
        return numba.njit(cache=_NUMBA_CACHE is not None, nogil=True, error_model="numpy")(f)

    #: whether the kernels run as numba machine code
    COMPILED = True
except ImportError:  # pragma: no cover
    def jit(f):
        """``f`` itself: numba is not available (or disabled), the kernel runs as plain Python."""
        return f

    COMPILED = False
