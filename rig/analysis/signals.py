"""Signal functions on arrays: the building blocks of the analysis (section 4.2.4).

Everything here takes numpy arrays (sample times in s, signals in their own unit) and returns
numbers or arrays; nothing reads a run log. The analysis of a log (:mod:`rig.analysis.rig_tests`,
:mod:`rig.analysis.road_tests`) reads the arrays from the log and calls these functions, and so
can anything else that holds the samples in memory.

- :func:`rms`, :func:`rms_gain`, :func:`rms_of_finite`: rms with each signal's own mean over the
  window removed (the rig's accelerometers are AC-coupled: the DC part of a record carries no
  meaning and a sensor bias must not count), and the gain of equation (4-83);
- :func:`crank_cycle_boundaries`, :func:`measurement_samples`, :func:`sine_cycle_boundaries`,
  :func:`sine_window_s`: the whole crank revolutions of a sinusoidal test;
- :func:`dominant_period_s`, :func:`drop_window_s`: the drop test's window, release to settled;
- :func:`window_samples`, :func:`window_slice`: the samples of a window.

A window that cannot be found from the given samples raises :class:`SignalError` (a
``ValueError``); its message says what is missing, the analysis of a log prefixes the file.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

DROP_SETTLED_FRACTION = 0.02
"""The drop response has settled once its envelope stays below this fraction of its peak."""

TWO_PI = 2.0 * np.pi

_RMS_PIECE = 1 << 20  # samples per piece: bounded temporaries for a window of any length


class SignalError(ValueError):
    """The samples do not hold what a window needs (no whole revolution, a flat response, ...)."""


# -- rms -------------------------------------------------------------------------------------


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
        If the signals differ in length, are empty, or the road rms is zero (up to rounding).
    """
    r = np.asarray(response, dtype=float)
    u = np.asarray(road, dtype=float)
    if r.shape != u.shape:
        raise ValueError(f"rms_gain: response {r.shape} and road {u.shape} differ in shape")
    road_rms = rms(u)
    if road_rms <= 1e-12 * max(1.0, float(np.max(np.abs(u)))):  # flat up to rounding
        raise ValueError("rms_gain: the road signal has zero rms over the window")
    return rms(r) / road_rms


def rms_of_finite(x: np.ndarray, minus: np.ndarray | None = None) -> float:
    """:func:`rms` of ``x`` (or of ``x - minus``), computed piecewise, for finite samples.

    The same two passes as :func:`rms` (the mean, then the mean square about it), with
    temporaries of at most 2**20 samples instead of copies of the whole window, so that a
    window of an hour of 5 kHz samples costs no more memory than a short one. The sums run
    piece by piece, so the result can differ from :func:`rms`'s in the last digits. Both sums
    are numpy's pairwise ones (no BLAS), so the result is the same on every machine and BLAS
    thread count.

    Parameters
    ----------
    x : numpy.ndarray
        Finite samples of one signal over the window, 1-D, non-empty (any unit, e.g. g).
    minus : numpy.ndarray, optional
        A second signal of the same shape and unit, subtracted sample by sample (e.g. the road
        from the wheel for TDA).

    Returns
    -------
    float
        The rms about the window mean, in the unit of `x`. The caller checks that the samples
        are finite (this function does not, to make no copy).
    """
    n = x.size
    total = 0.0
    for a in range(0, n, _RMS_PIECE):
        piece = x[a : a + _RMS_PIECE] if minus is None else x[a : a + _RMS_PIECE] - minus[a : a + _RMS_PIECE]
        total += float(np.sum(piece, dtype=float))
    mean = total / n
    acc = 0.0
    for a in range(0, n, _RMS_PIECE):
        if minus is None:
            piece = x[a : a + _RMS_PIECE] - mean
        else:  # the same two subtractions, the second in place: one temporary piece, not two
            piece = x[a : a + _RMS_PIECE] - minus[a : a + _RMS_PIECE]
            if piece.dtype.kind != "f":  # integer samples: the in-place float subtraction needs floats
                piece = piece.astype(float)
            piece -= mean
        # squares summed pairwise by numpy (not np.dot: BLAS's last digits depend on its
        # thread count and CPU): the same figures on every machine
        np.multiply(piece, piece, out=piece)
        acc += float(np.sum(piece))
    return float(np.sqrt(acc / n))


# -- the sine test's whole crank revolutions -------------------------------------------------


def crank_cycle_boundaries(time_s: ArrayLike, crank_angle_rad: ArrayLike, start_s: float, end_s: float) -> np.ndarray:
    """Times at which the crank passes whole revolutions (multiples of 2 pi) in a window.

    Parameters
    ----------
    time_s : array_like
        Sample times of the crank angle, s, increasing.
    crank_angle_rad : array_like
        Crank angle, rad, wrapped or not (it is unwrapped here).
    start_s, end_s : float
        The window, s.

    Returns
    -------
    numpy.ndarray
        Boundary times, s, increasing: every time inside ``[start_s, end_s]`` at which the
        unwrapped angle first reaches a multiple of 2 pi (linear interpolation between samples).
        The crank may turn either way; angle ripple and backlash (a locally decreasing angle)
        do not make a boundary count twice, because the running extreme of the angle is used.
    """
    t = np.asarray(time_s, dtype=float)
    theta = np.unwrap(np.asarray(crank_angle_rad, dtype=float))
    inside = (t >= start_s) & (t <= end_s)
    # one sample either side of the window, for interpolation at its edges
    idx = np.flatnonzero(inside)
    if idx.size == 0:
        return np.array([], dtype=float)
    lo, hi = max(idx[0] - 1, 0), min(idx[-1] + 1, t.size - 1)
    t, theta = t[lo : hi + 1], theta[lo : hi + 1]
    if theta[-1] < theta[0]:
        theta = -theta
    theta = np.maximum.accumulate(theta)
    theta_start = float(np.interp(start_s, t, theta))
    theta_end = float(np.interp(end_s, t, theta))
    k_first = int(np.floor(theta_start / TWO_PI)) + 1
    k_last = int(np.floor(theta_end / TWO_PI))
    if np.isclose(theta_start / TWO_PI, k_first - 1, rtol=0, atol=1e-12):
        k_first -= 1  # the window starts exactly on a boundary
    if k_last < k_first:
        return np.array([], dtype=float)
    levels = TWO_PI * np.arange(k_first, k_last + 1)
    i = np.searchsorted(theta, levels, side="left")  # first sample at or above each level
    i = np.clip(i, 1, theta.size - 1)
    t0, t1, a0, a1 = t[i - 1], t[i], theta[i - 1], theta[i]
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(a1 > a0, (levels - a0) / (a1 - a0), 1.0)
    times = t0 + np.clip(frac, 0.0, 1.0) * (t1 - t0)
    exact = theta[i - 1] >= levels  # only possible for i == 1: the level is reached at the start
    times = np.where(exact, t0, times)
    return times[(times >= start_s - 1e-12) & (times <= end_s + 1e-12)]


def measurement_samples(received_s: ArrayLike, age_s: ArrayLike, values: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """The measurements of a status stream, each once, at the time it was measured.

    A device status received at ``received_s`` reports a value measured ``age_s`` earlier; a
    stale status repeats the previous measurement.

    Parameters
    ----------
    received_s : array_like
        Times the statuses were received, s.
    age_s : array_like
        Age of each status' measurement, s, same length (empty: every age 0; a non-finite age
        counts as 0).
    values : array_like
        The measured value of each status (any unit, e.g. the crank angle in rad).

    Returns
    -------
    tuple of numpy.ndarray
        ``(measured_s, values)``: the samples with a finite value and time, measured at
        ``received_s - age_s``, each measurement kept once in time order (a sample is kept
        only if it is later than every one kept before it, so jitter in the reported ages
        cannot step time back).
    """
    t_rec = np.asarray(received_s, dtype=float)
    values = np.asarray(values, dtype=float)
    age = np.asarray(age_s, dtype=float)
    if age.size == 0:
        age = np.zeros_like(t_rec)
    t_meas = t_rec - np.where(np.isfinite(age), age, 0.0)
    ok = np.isfinite(values) & np.isfinite(t_meas)
    t_meas, values = t_meas[ok], values[ok]
    keep = t_meas > np.concatenate(([-np.inf], np.maximum.accumulate(t_meas)[:-1]))
    return t_meas[keep], values[keep]


def sine_cycle_boundaries(time_s: ArrayLike, crank_angle_rad: ArrayLike, excite_start_s: float,
                          excite_end_s: float, skip_fraction: float = 0.0) -> np.ndarray:
    """The crank-revolution boundaries of a sinusoidal test's steady-state window.

    Parameters
    ----------
    time_s, crank_angle_rad : array_like
        When the crank angle was measured, s, and the angle, rad (see
        :func:`measurement_samples`).
    excite_start_s, excite_end_s : float
        The ``excite`` phase, s.
    skip_fraction : float
        Fraction of the phase skipped at its start as settling (0 <= f < 1).

    Returns
    -------
    numpy.ndarray
        The boundaries (:func:`crank_cycle_boundaries`) from ``excite_start_s + skip_fraction *
        (excite_end_s - excite_start_s)`` to ``excite_end_s``, s, at least two: the window
        ``[first, last]`` holds ``size - 1`` whole revolutions.

    Raises
    ------
    SignalError
        If the phase holds no whole revolution.
    """
    search_start_s = excite_start_s + skip_fraction * (excite_end_s - excite_start_s)
    boundaries = crank_cycle_boundaries(time_s, crank_angle_rad, search_start_s, excite_end_s)
    if boundaries.size < 2:
        raise SignalError(
            f"the excite phase ({excite_start_s:.3f}-{excite_end_s:.3f} s) holds no whole crank revolution"
        )
    return boundaries


def sine_window_s(time_s: ArrayLike, crank_angle_rad: ArrayLike, excite_start_s: float,
                  excite_end_s: float, skip_fraction: float = 0.0) -> tuple[float, float]:
    """Steady-state window of a sinusoidal test: whole crank revolutions inside ``excite``.

    Parameters
    ----------
    time_s, crank_angle_rad, excite_start_s, excite_end_s, skip_fraction
        As :func:`sine_cycle_boundaries`.

    Returns
    -------
    tuple of (float, float)
        ``(start_s, end_s)``: the first and the last boundary, s.

    Raises
    ------
    SignalError
        If the phase holds no whole revolution.
    """
    b = sine_cycle_boundaries(time_s, crank_angle_rad, excite_start_s, excite_end_s, skip_fraction)
    return float(b[0]), float(b[-1])


# -- the drop test's window ------------------------------------------------------------------


def dominant_period_s(time_s: ArrayLike, x: ArrayLike) -> float:
    """Period of the largest spectral peak of a signal (Hann window, no DC), s.

    Parameters
    ----------
    time_s : array_like
        Sample times, s, evenly spaced (the median spacing is used).
    x : array_like
        The signal at those times (any unit). Non-finite samples count as the mean of the
        finite ones.

    Returns
    -------
    float
        ``1 / f`` of the largest peak of ``|rfft(hann * (x - mean))|`` without its DC bin, s;
        nan if fewer than 8 samples (or finite samples) are given.
    """
    t = np.asarray(time_s, dtype=float)
    x = np.asarray(x, dtype=float)
    n = x.size
    finite = np.isfinite(x)
    if n < 8 or np.count_nonzero(finite) < 8:
        return float("nan")
    dt = float(np.median(np.diff(t)))
    ac = np.where(finite, x - np.mean(x[finite]), 0.0)
    spectrum = np.abs(np.fft.rfft(ac * np.hanning(n)))
    freqs = np.fft.rfftfreq(n, dt)
    spectrum[0] = 0.0
    k = int(np.argmax(spectrum))
    return 1.0 / freqs[k] if freqs[k] > 0 else float("nan")


def drop_window_s(time_s: ArrayLike, body: ArrayLike, release_s: float, record_end_s: float,
                  body_period_s: float | None = None,
                  settled_fraction: float = DROP_SETTLED_FRACTION) -> tuple[float, float]:
    """Window of a drop test: from the release to the settled response, s.

    The window starts at `release_s`. Its end is the last time the body acceleration envelope
    ``|body - baseline|`` exceeds `settled_fraction` (2 %) of its peak after the release, plus
    one body period, capped at the end of the record (`record_end_s` or the last sample,
    whichever comes first). ``baseline`` is the median body acceleration before the release
    (0 if there are no samples before it). Non-finite samples are ignored (nan-safe median and
    peak).

    Parameters
    ----------
    time_s : array_like
        Sample times, s, increasing.
    body : array_like
        Body acceleration at those times (any unit, e.g. g).
    release_s : float
        The release, s.
    record_end_s : float
        End of the record, s (the ``record`` phase's end; ``inf``: the last sample).
    body_period_s : float, optional
        Period of the body's response, s. Default: :func:`dominant_period_s` of the body
        acceleration between the release and the last exceedance (0 if it has none).
    settled_fraction : float
        Threshold of the envelope, fraction of its peak.

    Returns
    -------
    tuple of (float, float)
        ``(start_s, end_s)``, s.

    Raises
    ------
    SignalError
        If there are fewer than two (finite) samples after the release, or the body is flat.
    """
    t = np.asarray(time_s, dtype=float)
    body = np.asarray(body, dtype=float)
    cap_s = min(float(t[-1]), record_end_s)
    after = (t >= release_s) & (t <= cap_s)
    if np.count_nonzero(after) < 2:
        raise SignalError(f"no body acceleration samples after the release at {release_s:.3f} s")
    before = (t < release_s) & np.isfinite(body)
    baseline = float(np.median(body[before])) if np.any(before) else 0.0
    ta, envelope = t[after], np.abs(body[after] - baseline)
    finite = np.isfinite(envelope)
    if np.count_nonzero(finite) < 2:
        raise SignalError(
            f"{np.count_nonzero(~finite)} of the {finite.size} body acceleration samples after "
            f"the release at {release_s:.3f} s are non-finite"
        )
    peak = float(np.max(envelope[finite]))
    if peak == 0.0:
        raise SignalError("the body acceleration is flat after the release")
    last_exceed_s = float(ta[np.flatnonzero(envelope > settled_fraction * peak)[-1]])
    if body_period_s is None:
        response = ta <= last_exceed_s
        body_period_s = dominant_period_s(ta[response], body[after][response])
        if not np.isfinite(body_period_s):
            body_period_s = 0.0
    return float(release_s), float(min(last_exceed_s + body_period_s, cap_s))


# -- the samples of a window -----------------------------------------------------------------


def _edge_tolerance_s(sample_rate_hz: float | None) -> float:
    return 1e-3 / sample_rate_hz if sample_rate_hz and np.isfinite(sample_rate_hz) else 0.0


def window_samples(time_s: np.ndarray, start_s: float, end_s: float, sample_rate_hz: float | None = None) -> np.ndarray:
    """Boolean mask of the samples of the window ``[start_s, end_s)``.

    Parameters
    ----------
    time_s : numpy.ndarray
        Sample times, s.
    start_s, end_s : float
        The window, s.
    sample_rate_hz : float, optional
        Sample rate, Hz. A sample within a thousandth of a sample period of a window edge
        counts as on the edge (boundaries are interpolated, so they carry rounding errors of
        about 1e-13 s).

    Returns
    -------
    numpy.ndarray of bool
        Half-open, so that a window of whole cycles holds ``duration * rate`` samples.
    """
    tol_s = _edge_tolerance_s(sample_rate_hz)
    return (time_s >= start_s - tol_s) & (time_s < end_s - tol_s)


def window_slice(time_s: ArrayLike, start_s: float, end_s: float, sample_rate_hz: float | None = None):
    """The samples of :func:`window_samples` as a slice when `time_s` is sorted, else the mask.

    Parameters
    ----------
    time_s : array_like
        Sample times, s.
    start_s, end_s : float
        The window, s.
    sample_rate_hz : float, optional
        Sample rate, Hz (the edge tolerance of :func:`window_samples`).

    Returns
    -------
    slice or numpy.ndarray of bool
        A slice (indexing with it gives a view, no copy) of the same samples as the mask.
    """
    t = np.asarray(time_s)
    if t.size and bool(np.all(t[1:] >= t[:-1])):
        tol_s = _edge_tolerance_s(sample_rate_hz)
        lo = int(np.searchsorted(t, start_s - tol_s, side="left"))
        hi = int(np.searchsorted(t, end_s - tol_s, side="left"))
        return slice(lo, max(lo, hi))
    return window_samples(t, start_s, end_s, sample_rate_hz)
