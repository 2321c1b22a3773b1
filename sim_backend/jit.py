"""The one way the simulated backend compiles its kernels: :func:`compiled`.

The compiled functions are those of :mod:`sim_backend.kernels` (the plants' substep loops and
the road) and the force elements' scalar functions of :mod:`sim_backend.actuators`.
"""

from __future__ import annotations

from typing import Callable

import numba


def compiled(func: Callable) -> Callable:
    """``numba.njit`` with an on-disk cache, or without one where no cache directory is writable.

    numba keeps the cache in ``__pycache__`` beside the function's file, else in the user's
    cache directory (``NUMBA_CACHE_DIR`` overrides both); it raises ``RuntimeError`` at
    decoration time when none of them is writable, and then the kernel is compiled in memory on
    first use of each process. ``NUMBA_DISABLE_JIT=1`` runs the same function interpreted.

    Parameters
    ----------
    func : callable
        A function numba's nopython mode can compile.

    Returns
    -------
    numba dispatcher
        Compiled lazily, on the first call for each argument type signature.
    """
    try:
        return numba.njit(cache=True)(func)
    except RuntimeError:
        return numba.njit(cache=False)(func)
