"""Float arrays as one bytes string: the compact form of the data that crosses a process boundary every period.

The fast loop sends its planner worker a request every IK period and gets an answer back
(:mod:`planner.planning.worker`). Pickled as they are, the few small arrays of a request (the state, the
critical points, the sensed model's spheres) each cost a reduction of their own (dtype, shape, buffer: about
3 us apiece on the 2-core machine, more with a cold cache) on both sides of the pipe. :func:`pack` writes them
as one ``float64`` byte string and their shapes, :func:`unpack` reads them back as fresh writable arrays:
the same values bit for bit (``tests/test_worker_wire.py``).
"""

from __future__ import annotations

import numpy as np

from planner.core.errors import InvalidSetting


def pack(*arrays) -> tuple[tuple, bytes]:
    """``(shapes, data)``: the arrays' shapes (None for a None) and their values, C order, as one ``float64``
    byte string."""
    shapes, parts = [], []
    for a in arrays:
        if a is None:
            shapes.append(None)
            continue
        if type(a) is not np.ndarray or a.dtype != np.float64:
            a = np.asarray(a, dtype=np.float64)
        shapes.append(a.shape)
        parts.append(a.tobytes())  # C order, whatever the array's layout
    return tuple(shapes), b"".join(parts)


def unpack(shapes: tuple, data: bytes) -> list:
    """The arrays of :func:`pack` (fresh writable ``float64`` arrays; None where a None was packed).

    Raises:
        InvalidSetting: ``data`` does not hold the values of ``shapes``.
    """
    flat = np.frombuffer(data, dtype=np.float64).copy() if data else np.zeros(0)
    out, i = [], 0
    for shape in shapes:
        if shape is None:
            out.append(None)
            continue
        n = 1
        for d in shape:
            n *= d
        out.append(flat[i:i + n].reshape(shape))
        i += n
    if i != flat.size:
        raise InvalidSetting(f"packed data holds {flat.size} values, the shapes {shapes} {i}")
    return out


__all__ = ["pack", "unpack"]
