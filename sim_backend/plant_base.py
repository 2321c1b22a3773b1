"""What the simulated backend's two plants share: time advanced in fixed substeps by one
compiled kernel working in place on one float64 vector.

:class:`SteppedPlant` holds the vector, the substep rate and the time, and offers ``step``,
``advance`` and ``time_s``; each plant (:class:`sim_backend.plant.RigPlant`,
:class:`sim_backend.vehicle.VehiclePlant`) supplies its vector's layout, its constants and the
call of its kernel (:mod:`sim_backend.kernels`).
"""

from __future__ import annotations

import numpy as np


def advance_buffer(n_substeps: int, out: np.ndarray | None) -> tuple[int, np.ndarray]:
    """The checked substep count and output array of a plant's ``advance(n_substeps, out)``.

    Parameters
    ----------
    n_substeps : int
        Number of substeps (>= 1).
    out : numpy.ndarray or None
        float64 array of shape (3, >= n_substeps), or None for a new (3, n_substeps) one.

    Returns
    -------
    tuple
        ``(n, out)``: the count as int and the array to write into.

    Raises
    ------
    ValueError
        A count below 1 or an array of another dtype or shape.
    """
    n = int(n_substeps)
    if n < 1:
        raise ValueError(f"advance needs n_substeps >= 1, got {n_substeps}")
    if out is None:
        return n, np.empty((3, n))
    if out.dtype != np.float64 or out.ndim != 2 or out.shape[0] != 3 or out.shape[1] < n:
        raise ValueError(f"advance needs a float64 array of shape (3, >= {n}), "
                         f"got {out.dtype} {out.shape}")
    return n, out


class SteppedPlant:
    """A plant advanced in fixed substeps of ``1 / integration_rate_hz`` by a compiled kernel.

    Parameters
    ----------
    integration_rate_hz : float
        Substep rate, Hz.
    vector_len : int
        Length of the plant's float64 vector (state, outputs, commands, time).
    time_index : int
        Where in the vector the simulated time (s) is kept.

    Notes
    -----
    A subclass fills the vector and implements :meth:`_run_kernel`, the one call of its
    kernel: ``n`` substeps on ``v`` in place; with ``each`` false substeps of ``dt / n`` and no
    samples (one ``step(dt)``), with ``each`` true substeps of ``dt`` and the body, wheel and
    road accelerations after substep ``i`` in column ``i`` of ``accel``.
    """

    def __init__(self, integration_rate_hz: float, vector_len: int, time_index: int):
        self.integration_rate_hz = float(integration_rate_hz)
        self._substep_s = 1.0 / self.integration_rate_hz
        self._no_samples = np.empty((3, 0))
        self._v = np.zeros(vector_len)
        self._time_index = time_index

    def _run_kernel(self, n: int, dt_s: float, each: bool, v: np.ndarray,
                    accel: np.ndarray) -> None:
        raise NotImplementedError

    def _load_kernel(self) -> None:
        """Compile or load the kernel now, not inside the first step of a run (on a scratch
        copy of the vector: the state is not touched)."""
        self._run_kernel(1, self._substep_s, True, self._v.copy(), np.empty((3, 1)))

    def step(self, dt_s: float) -> None:
        """Advance by ``dt_s`` seconds in ``max(1, round(dt_s * integration_rate_hz))`` equal
        substeps (commands held).

        Parameters
        ----------
        dt_s : float
            Time to advance, s (> 0). Taken as ``n = max(1, round(dt_s * integration_rate_hz))``
            substeps of ``dt_s / n``.

        Raises
        ------
        ValueError
            If ``dt_s`` is not positive.
        """
        if not dt_s > 0.0:
            raise ValueError(f"step needs dt_s > 0, got {dt_s}")
        n = int(dt_s * self.integration_rate_hz + 0.5) or 1
        self._run_kernel(n, float(dt_s), False, self._v, self._no_samples)

    def advance(self, n_substeps: int, out: np.ndarray | None = None) -> np.ndarray:
        """Run ``n_substeps`` substeps of ``1 / integration_rate_hz`` s in one call.

        Bit-identical to ``n_substeps`` calls of ``step(1 / integration_rate_hz)`` (the commands
        stay as set for all of them), readouts afterwards included.

        Parameters
        ----------
        n_substeps : int
            Number of substeps (>= 1).
        out : numpy.ndarray, optional
            float64 array of shape (3, >= n_substeps) to write into (columns ``0 .. n - 1``);
            a C-contiguous array avoids a second compilation of the kernel for other layouts.

        Returns
        -------
        numpy.ndarray
            ``out`` (or a new (3, n_substeps) array): rows body, wheel and road vertical
            acceleration without gravity, m/s^2, one column after each substep.
        """
        n, out = advance_buffer(n_substeps, out)
        self._run_kernel(n, self._substep_s, True, self._v, out)
        return out

    @property
    def time_s(self) -> float:
        """Simulated time, s: the sum of the steps taken (``reset_to_equilibrium`` keeps it)."""
        return float(self._v[self._time_index])

    @time_s.setter
    def time_s(self, value_s: float) -> None:
        self._v[self._time_index] = float(value_s)
