"""RMS-gain analysis of run logs (dissertation section 4.2.4, equation (4-83)).

The gain of a response signal is ``rms(response) / rms(road)`` over a steady-state
window. Every signal has its own mean over the window removed first: the rig's
accelerometers are AC-coupled, so the DC part of a record carries no meaning and a
sensor bias must not count towards the rms.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def rms(x: ArrayLike) -> float:
    """Root mean square of a signal after removing its mean.

    Parameters
    ----------
    x : array_like
        Samples of one signal over the window (any unit, e.g. g).

    Returns
    -------
    float
        ``sqrt(mean((x - mean(x))**2))`` in the unit of `x`. The mean is removed
        because the accelerometers are AC-coupled: the DC part carries no meaning
        and a sensor bias must not count.

    Raises
    ------
    ValueError
        If `x` is empty or not one-dimensional, or contains non-finite values.
    """
    a = np.asarray(x, dtype=float)
    if a.ndim != 1 or a.size == 0:
        raise ValueError(f"rms needs a non-empty 1-D signal, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("rms: signal contains NaN or infinite values")
    ac = a - a.mean()
    return float(np.sqrt(np.mean(ac * ac)))


def rms_gain(response: ArrayLike, road: ArrayLike) -> float:
    """RMS gain of a response relative to the road input, equation (4-83).

    Parameters
    ----------
    response : array_like
        Response acceleration over the window, in g (e.g. body for CBA, wheel - road
        for TDA).
    road : array_like
        Road (base) acceleration over the same window and samples, in g.

    Returns
    -------
    float
        ``rms(response) / rms(road)`` (dimensionless), each signal with its own mean
        over the window removed (AC-coupled accelerometers: a sensor bias must not
        count).

    Raises
    ------
    ValueError
        If the signals differ in length, are empty, or the road rms is zero.
    """
    r = np.asarray(response, dtype=float)
    u = np.asarray(road, dtype=float)
    if r.shape != u.shape:
        raise ValueError(f"rms_gain: response {r.shape} and road {u.shape} differ in shape")
    road_rms = rms(u)
    if road_rms == 0.0:
        raise ValueError("rms_gain: the road signal has zero rms over the window")
    return rms(r) / road_rms
