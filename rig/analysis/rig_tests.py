"""RMS-gain analysis of run logs (dissertation section 4.2.4, equation (4-83)).

The gain of a response signal is ``rms(response) / rms(road)`` over a steady-state
window. Every signal has its own mean over the window removed first: the rig's
accelerometers are AC-coupled, so the DC part of a record carries no meaning and a
sensor bias must not count towards the rms.
"""

from __future__ import annotations

import json
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from rig.errors import RigError, RunLogError
from rig.log.topics import DAQ_ACCEL, MOTOR_STATUS, PHASE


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


# -- windows ---------------------------------------------------------------------------------

DROP_SETTLED_FRACTION = 0.02
"""The drop response has settled once its envelope stays below this fraction of its peak."""

TWO_PI = 2.0 * np.pi


def _open(log_or_path):
    from rig.log.reader import RunLog

    if isinstance(log_or_path, RunLog):
        return log_or_path, False
    return RunLog.open(log_or_path), True


@contextmanager
def _analysing(log):
    """Turn an exception other than a RigError, from a log that is not as documented, into a RunLogError."""
    try:
        yield
    except RigError:
        raise
    except (ValueError, TypeError, IndexError, KeyError, ArithmeticError) as e:
        detail = " ".join(f"{type(e).__name__}: {e}".split())
        raise RunLogError(f"{log.path}: cannot analyse the run log ({detail})") from e


#: How far before a phase's planned end a log may stop and still hold the whole phase, s.
_CUT_TOLERANCE_S = 0.005


def _planned_duration_s(log, name: str) -> float | None:
    """The duration the experiment planned for phase ``name``, s (run metadata ``phases``)."""
    try:
        phases = json.loads(log.metadata.get("phases", "[]"))
        return next(float(p["duration_s"]) for p in phases if p.get("name") == name)
    except (ValueError, TypeError, KeyError, StopIteration, AttributeError):
        return None


def _span(log, name: str, end_fallback_s: float | None = None, whole: bool = False) -> tuple[float, float]:
    """``(start, end)`` of phase ``name``, s. A phase without its end marker (the run was
    stopped, or the log cut and recovered) ends at ``end_fallback_s``; with ``whole`` that is
    refused when the log ends before the phase's planned end (a window that must be complete,
    e.g. the drop's release-to-settled, would silently shrink)."""
    span = log.phase_span(name)
    if span is None:
        raise RunLogError(f"{log.path}: the run log has no '{name}' phase")
    start_s, end_s = span
    if end_s is None:
        if end_fallback_s is None:
            raise RunLogError(f"{log.path}: the '{name}' phase has no end marker")
        planned_s = _planned_duration_s(log, name)
        if whole and (planned_s is None or start_s + planned_s > end_fallback_s + _CUT_TOLERANCE_S):
            planned = f" of its {planned_s:g} s" if planned_s is not None else ""
            raise RunLogError(
                f"{log.path}: the log ends {end_fallback_s - start_s:.3f} s into the '{name}' phase"
                f"{planned}: the run was cut short (stopped, or a recovered log), so its analysis "
                "window is incomplete")
        end_s = end_fallback_s
    return float(start_s), float(end_s)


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


def sine_window(log, skip_fraction: float = 0.0) -> tuple[float, float]:
    """Steady-state window of a sinusoidal test: whole crank revolutions inside ``excite``.

    The crank's revolutions are counted on the unwrapped ``/motor/status`` crank angle, sampled
    at ``time_s - age_s`` (when the status was measured). The window runs from the first
    boundary (multiple of 2 pi) after ``excite`` start + `skip_fraction` of its duration to
    the last boundary before ``excite`` end, so it holds a whole number of crank cycles.

    Parameters
    ----------
    log : RunLog or path
        The run log.
    skip_fraction : float
        Fraction of the excite phase to skip at its start as settling (0 <= f < 1). The
        default 0 relies on the ``runup`` phase for settling.

    Returns
    -------
    tuple of (float, float)
        ``(start_s, end_s)``, s since the start of the run.

    Raises
    ------
    RunLogError
        If the log has no excite phase, no crank angle, or no whole revolution in the phase.
    """
    if not 0.0 <= skip_fraction < 1.0:
        raise ValueError(f"skip_fraction must be in [0, 1), got {skip_fraction!r}")
    log, opened = _open(log)
    try:
        with _analysing(log):
            boundaries, _ = _sine_boundaries(log, skip_fraction)
        return float(boundaries[0]), float(boundaries[-1])
    finally:
        if opened:
            log.close()


_STATUS_FIELDS = ("crank_angle_rad", "age_s")
"""The /motor/status fields the sine window needs."""


def _sine_boundaries(log, skip_fraction: float) -> tuple[np.ndarray, tuple[float, float]]:
    status = log.topic_table(MOTOR_STATUS, _STATUS_FIELDS)
    t_rec = status["time_s"].astype(float)
    angle = status["crank_angle_rad"].astype(float)
    if t_rec.size < 2:
        raise RunLogError(f"{log.path}: the run log has no /motor/status crank angle to count revolutions on")
    age = status["age_s"].astype(float) if status["age_s"].size else np.zeros_like(t_rec)
    t_meas = t_rec - np.where(np.isfinite(age), age, 0.0)
    ok = np.isfinite(angle) & np.isfinite(t_meas)
    t_meas, angle = t_meas[ok], angle[ok]
    # a stale status repeats one measurement: keep each measurement once, in time order (later
    # than every one kept before it, so jitter in the reported ages cannot step time back)
    keep = t_meas > np.concatenate(([-np.inf], np.maximum.accumulate(t_meas)[:-1]))
    t_meas, angle = t_meas[keep], angle[keep]
    last_s = float(t_rec[-1])
    start_s, end_s = _span(log, "excite", end_fallback_s=last_s)
    search_start_s = start_s + skip_fraction * (end_s - start_s)
    boundaries = crank_cycle_boundaries(t_meas, angle, search_start_s, end_s)
    if boundaries.size < 2:
        raise RunLogError(
            f"{log.path}: the excite phase ({start_s:.3f}-{end_s:.3f} s) holds no whole crank revolution"
        )
    return boundaries, (start_s, end_s)


def _dominant_period_s(t: np.ndarray, x: np.ndarray) -> float:
    """Period of the largest spectral peak of a signal (Hann window, no DC), s.

    Non-finite samples count as the mean of the finite ones (nan if fewer than 8 are finite).
    """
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


def drop_window(log, body_period_s: float | None = None, settled_fraction: float = DROP_SETTLED_FRACTION) -> tuple[float, float]:
    """Window of a drop test: from the release to the settled response.

    The window starts at the ``release`` phase start. Its end is the last time the body
    acceleration envelope ``|body - baseline|`` exceeds `settled_fraction` (2 %) of its peak
    after the release, plus one body period, capped at the end of the record (the ``record``
    phase end if it has one, else the last sample). ``baseline`` is the median body
    acceleration before the release (0 if there are no samples before it). Non-finite samples
    are ignored here (nan-safe median and peak); :func:`analyze_run` refuses a window that
    holds any.

    Parameters
    ----------
    log : RunLog or path
        The run log.
    body_period_s : float, optional
        Period of the body's response, s. Default: the period of the largest peak of the
        spectrum of the body acceleration between release and the last exceedance.
    settled_fraction : float
        Threshold of the envelope, fraction of its peak.

    Returns
    -------
    tuple of (float, float)
        ``(start_s, end_s)``, s since the start of the run.

    Raises
    ------
    RunLogError
        If the log has no release phase or no finite body samples after it.
    """
    log, opened = _open(log)
    try:
        with _analysing(log):
            return _drop_window(log, log.accel(), body_period_s, settled_fraction)
    finally:
        if opened:
            log.close()


def _drop_window(log, accel, body_period_s, settled_fraction) -> tuple[float, float]:
    if "body_accel_g" not in accel.channels:
        raise RunLogError(f"{log.path}: the run log has no body_accel_g channel")
    t = accel.time_s
    body = accel.channels["body_accel_g"]
    if t.size == 0:
        raise RunLogError(f"{log.path}: the run log has no accelerometer samples")
    last_s = float(t[-1])
    release_s, _ = _span(log, "release", end_fallback_s=last_s)
    cap_s = last_s
    if log.phase_span("record") is not None:
        cap_s = min(last_s, _span(log, "record", end_fallback_s=last_s, whole=True)[1])
    after = (t >= release_s) & (t <= cap_s)
    if np.count_nonzero(after) < 2:
        raise RunLogError(f"{log.path}: no body acceleration samples after the release at {release_s:.3f} s")
    before = (t < release_s) & np.isfinite(body)
    baseline = float(np.median(body[before])) if np.any(before) else 0.0
    ta, envelope = t[after], np.abs(body[after] - baseline)
    finite = np.isfinite(envelope)
    if np.count_nonzero(finite) < 2:
        raise RunLogError(
            f"{log.path}: {np.count_nonzero(~finite)} of the {finite.size} body acceleration samples after "
            f"the release at {release_s:.3f} s are non-finite"
        )
    peak = float(np.max(envelope[finite]))
    if peak == 0.0:
        raise RunLogError(f"{log.path}: the body acceleration is flat after the release")
    last_exceed_s = float(ta[np.flatnonzero(envelope > settled_fraction * peak)[-1]])
    if body_period_s is None:
        response = ta <= last_exceed_s
        body_period_s = _dominant_period_s(ta[response], body[after][response])
        if not np.isfinite(body_period_s):
            body_period_s = 0.0
    return float(release_s), float(min(last_exceed_s + body_period_s, cap_s))


# -- the result of a run ----------------------------------------------------------------------


@dataclass
class RunResult:
    """The rms gains of one run (Table 4-1, equation (4-83)).

    Attributes
    ----------
    file : str
        The run log.
    test : str
        ``"sine"`` or ``"drop"``.
    case : str
        ``"fixed"``, ``"passive"``, ...
    road_rms_g, cba_rms_g, tda_rms_g : float
        RMS over the window (own mean removed) of the road, body (CBA) and wheel - road (TDA)
        accelerations, g.
    cba_gain, tda_gain : float
        ``cba_rms_g / road_rms_g`` and ``tda_rms_g / road_rms_g``.
    window_s : list of float
        ``[start, end]`` of the window, s since the start of the run's log.
    n_cycles : int or None
        Whole crank revolutions in the window (sine test).
    crank_frequency_hz : float or None
        Mean crank frequency over the window, Hz (sine test).
    seed : int or None
        The run's seed (``sim.seed``; ``None`` when the log has none).
    n_samples : int
        Accelerometer samples in the window.
    sample_rate_hz : float
        DAQ sample rate, Hz.
    """

    file: str
    test: str
    case: str
    road_rms_g: float
    cba_rms_g: float
    tda_rms_g: float
    cba_gain: float
    tda_gain: float
    window_s: list[float]
    n_cycles: int | None = None
    crank_frequency_hz: float | None = None
    seed: int | None = None
    n_samples: int = 0
    sample_rate_hz: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        """The result as a JSON-ready dict (the keys above)."""
        return asdict(self)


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
    tol_s = 1e-3 / sample_rate_hz if sample_rate_hz and np.isfinite(sample_rate_hz) else 0.0
    return (time_s >= start_s - tol_s) & (time_s < end_s - tol_s)


def _window_index(time_s: np.ndarray, start_s: float, end_s: float, sample_rate_hz: float):
    """The samples of :func:`window_samples` as a slice when `time_s` is sorted (a view, no copy), else the mask."""
    t = np.asarray(time_s)
    if t.size and bool(np.all(t[1:] >= t[:-1])):
        tol_s = 1e-3 / sample_rate_hz if sample_rate_hz and np.isfinite(sample_rate_hz) else 0.0
        lo = int(np.searchsorted(t, start_s - tol_s, side="left"))
        hi = int(np.searchsorted(t, end_s - tol_s, side="left"))
        return slice(lo, max(lo, hi))
    return window_samples(t, start_s, end_s, sample_rate_hz)


_RMS_PIECE = 1 << 20  # samples per piece: bounded temporaries for a window of any length


def _rms_of_finite(x: np.ndarray, minus: np.ndarray | None = None) -> float:
    """:func:`rms` of ``x`` (or ``x - minus``) of finite samples, computed piecewise.

    The same two passes as :func:`rms` (mean, then the mean square about it), with temporaries
    of at most :data:`_RMS_PIECE` samples instead of copies of the whole window.
    """
    n = x.size
    total = 0.0
    for a in range(0, n, _RMS_PIECE):
        piece = x[a : a + _RMS_PIECE] if minus is None else x[a : a + _RMS_PIECE] - minus[a : a + _RMS_PIECE]
        total += float(np.sum(piece, dtype=float))
    mean = total / n
    acc = 0.0
    for a in range(0, n, _RMS_PIECE):
        piece = x[a : a + _RMS_PIECE] - mean if minus is None else (x[a : a + _RMS_PIECE] - minus[a : a + _RMS_PIECE]) - mean
        acc += float(np.dot(piece, piece))
    return float(np.sqrt(acc / n))


def analyze_run(path, skip_fraction: float = 0.0) -> RunResult:
    """RMS gains of one run log.

    Parameters
    ----------
    path : str, os.PathLike or RunLog
        The run log.
    skip_fraction : float
        Settling fraction of the excite phase skipped by :func:`sine_window`.

    Returns
    -------
    RunResult
        CBA = body accelerometer, TDA = wheel - road accelerometer, gains per equation (4-83)
        over :func:`sine_window` (sine test) or :func:`drop_window` (drop test).

    Raises
    ------
    RunLogError
        If the log is unreadable or corrupt, of an unknown test, lacks what the window needs,
        or holds a non-finite body, wheel or road sample in the window (the message names the
        file and the count: such samples are refused, not skipped, because a gap would bias
        the rms of whole cycles).
    ValueError
        If `skip_fraction` is outside ``[0, 1)``.
    """
    if not 0.0 <= skip_fraction < 1.0:
        raise ValueError(f"skip_fraction must be in [0, 1), got {skip_fraction!r}")
    log, opened = _open(path)
    try:
        with _analysing(log):
            return _analyze(log, skip_fraction)
    finally:
        if opened:
            log.close()


def _analyze(log, skip_fraction: float) -> RunResult:
    test = log.metadata.get("test", "")
    # one pass over the chunks: samples, phases and (sine) the crank angle columns
    log.preload([DAQ_ACCEL, PHASE], tables={MOTOR_STATUS: _STATUS_FIELDS} if test == "sine" else None)
    accel = log.accel()
    missing = [c for c in ("body_accel_g", "wheel_accel_g", "road_accel_g") if c not in accel.channels]
    if missing:
        raise RunLogError(f"{log.path}: the run log lacks accelerometer channel(s) {', '.join(missing)}")
    n_cycles = crank_hz = None
    if test == "sine":
        boundaries, _ = _sine_boundaries(log, skip_fraction)
        start_s, end_s = float(boundaries[0]), float(boundaries[-1])
        n_cycles = int(boundaries.size - 1)
        crank_hz = n_cycles / (end_s - start_s)
    elif test == "drop":
        start_s, end_s = _drop_window(log, accel, None, DROP_SETTLED_FRACTION)
    else:
        raise RunLogError(f"{log.path}: unknown test {test!r} in the run metadata (expected 'sine' or 'drop')")
    window = _window_index(accel.time_s, start_s, end_s, accel.sample_rate_hz)
    body = accel.channels["body_accel_g"][window]
    wheel = accel.channels["wheel_accel_g"][window]
    road = accel.channels["road_accel_g"][window]
    n_samples = int(body.size)
    if n_samples < 2:
        raise RunLogError(f"{log.path}: the window {start_s:.3f}-{end_s:.3f} s holds no accelerometer samples")
    bad = {name: int(np.count_nonzero(~np.isfinite(x))) for name, x in
           (("body_accel_g", body), ("wheel_accel_g", wheel), ("road_accel_g", road))}
    if any(bad.values()):
        n_bad = int(np.count_nonzero(~(np.isfinite(body) & np.isfinite(wheel) & np.isfinite(road))))
        per_channel = ", ".join(f"{name} {n}" for name, n in bad.items() if n)
        raise RunLogError(
            f"{log.path}: {n_bad} of the {n_samples} accelerometer samples in the analysis window "
            f"{start_s:.3f}-{end_s:.3f} s are non-finite ({per_channel})"
        )
    road_rms = _rms_of_finite(road)
    if road_rms == 0.0:
        raise RunLogError(f"{log.path}: the road acceleration has zero rms over the window")
    cba_rms, tda_rms = _rms_of_finite(body), _rms_of_finite(wheel, minus=road)
    return RunResult(
        file=str(log.path),
        test=test,
        case=log.metadata.get("case", ""),
        road_rms_g=road_rms,
        cba_rms_g=cba_rms,
        tda_rms_g=tda_rms,
        cba_gain=cba_rms / road_rms,
        tda_gain=tda_rms / road_rms,
        window_s=[start_s, end_s],
        n_cycles=n_cycles,
        crank_frequency_hz=crank_hz,
        seed=log.seed,
        n_samples=n_samples,
        sample_rate_hz=float(accel.sample_rate_hz),
    )
