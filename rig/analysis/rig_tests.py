"""RMS-gain analysis of run logs (dissertation section 4.2.4, equation (4-83)).

The gain of a response signal is ``rms(response) / rms(road)`` over a steady-state
window. Every signal has its own mean over the window removed first: the rig's
accelerometers are AC-coupled, so the DC part of a record carries no meaning and a
sensor bias must not count towards the rms.

The analysis of a log reads the arrays from the log and calls the array functions of
:mod:`rig.analysis.signals` (rms, crank cycles, the sine and drop windows).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from rig.analysis.logs import analysing, phase_window_s, run_completion
from rig.analysis.signals import (DROP_SETTLED_FRACTION, SignalError, drop_window_s, measurement_samples,
                                  rms_of_finite, sine_cycle_boundaries, window_slice)
from rig.errors import RunLogError
from rig.log.topics import DAQ_ACCEL, MOTOR_STATUS, PHASE, SAFETY_EVENT

__all__ = ["ROAD_NOISE_FLOOR_G", "RunResult", "analyze_run", "drop_window", "sine_window"]

#: The road accelerometer's rms over the window below which it "reads no motion", g: about 5
#: times the sensor noise of the default config (0.002 g) and 6.5 LSB of the DAQ (16 bits over
#: +-5 V at 0.1 V/g: 1 LSB = 0.0015 g, what a disconnected channel reads), against 0.14 g (sine)
#: and 0.69 g (drop) on the default rig.
ROAD_NOISE_FLOOR_G = 0.01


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
    with analysing(log) as log:
        boundaries = _sine_boundaries(log, skip_fraction)
    return float(boundaries[0]), float(boundaries[-1])


_STATUS_FIELDS = ("crank_angle_rad", "age_s")
"""The /motor/status fields the sine window needs."""


def _sine_boundaries(log, skip_fraction: float) -> np.ndarray:
    """:func:`rig.analysis.signals.sine_cycle_boundaries` on the log's crank angle and phases."""
    status = log.topic_table(MOTOR_STATUS, _STATUS_FIELDS)
    t_rec = status["time_s"].astype(float)
    if t_rec.size < 2:
        raise RunLogError(f"{log.path}: the run log has no /motor/status crank angle to count revolutions on")
    t_meas, angle = measurement_samples(t_rec, status["age_s"], status["crank_angle_rad"])
    start_s, end_s = phase_window_s(log, "excite", end_fallback_s=float(t_rec[-1]))
    try:
        return sine_cycle_boundaries(t_meas, angle, start_s, end_s, skip_fraction)
    except SignalError as e:
        raise RunLogError(f"{log.path}: {e}") from None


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
    with analysing(log) as log:
        return _drop_window(log, log.accel(), body_period_s, settled_fraction)


def _drop_window(log, accel, body_period_s, settled_fraction) -> tuple[float, float]:
    """:func:`rig.analysis.signals.drop_window_s` on the log's body acceleration and phases."""
    if "body_accel_g" not in accel.channels:
        raise RunLogError(f"{log.path}: the run log has no body_accel_g channel")
    t = accel.time_s
    if t.size == 0:
        raise RunLogError(f"{log.path}: the run log has no accelerometer samples")
    last_s = float(t[-1])
    release_s, _ = phase_window_s(log, "release", end_fallback_s=last_s)
    record_end_s = math.inf
    if log.phase_span("record") is not None:
        record_end_s = phase_window_s(log, "record", end_fallback_s=last_s, whole=True)[1]
    try:
        return drop_window_s(t, accel.channels["body_accel_g"], release_s, record_end_s,
                             body_period_s, settled_fraction)
    except SignalError as e:
        raise RunLogError(f"{log.path}: {e}") from None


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
    complete : bool
        Whether the run ran to its planned end (:func:`rig.analysis.logs.run_completion`).
    stop_reason : str or None
        Why it did not (``"supervisor: ..."``, ``"interrupted: ..."``, ``"recovered: ..."``,
        ...); None when complete.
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
    complete: bool = True
    stop_reason: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """The result as a JSON-ready dict (the keys above)."""
        return asdict(self)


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
        the rms of whole cycles), or whose road accelerometer's rms over the window is below
        :data:`ROAD_NOISE_FLOOR_G` ("the road accelerometer reads no motion").
    ValueError
        If `skip_fraction` is outside ``[0, 1)``.
    """
    if not 0.0 <= skip_fraction < 1.0:
        raise ValueError(f"skip_fraction must be in [0, 1), got {skip_fraction!r}")
    with analysing(path) as log:
        return _analyze(log, skip_fraction)


def _analyze(log, skip_fraction: float) -> RunResult:
    test = log.metadata.get("test", "")
    # one pass over the chunks: samples, phases and (sine) the crank angle columns
    log.preload([DAQ_ACCEL, PHASE, SAFETY_EVENT], tables={MOTOR_STATUS: _STATUS_FIELDS} if test == "sine" else None)
    accel = log.accel()
    missing = [c for c in ("body_accel_g", "wheel_accel_g", "road_accel_g") if c not in accel.channels]
    if missing:
        raise RunLogError(f"{log.path}: the run log lacks accelerometer channel(s) {', '.join(missing)}")
    n_cycles = crank_hz = None
    if test == "sine":
        boundaries = _sine_boundaries(log, skip_fraction)
        start_s, end_s = float(boundaries[0]), float(boundaries[-1])
        n_cycles = int(boundaries.size - 1)
        crank_hz = n_cycles / (end_s - start_s)
    elif test == "drop":
        start_s, end_s = _drop_window(log, accel, None, DROP_SETTLED_FRACTION)
    else:
        raise RunLogError(f"{log.path}: unknown test {test!r} in the run metadata (expected 'sine' or 'drop')")
    window = window_slice(accel.time_s, start_s, end_s, accel.sample_rate_hz)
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
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused below, not warned about
        road_rms = rms_of_finite(road)
        cba_rms, tda_rms = rms_of_finite(body), rms_of_finite(wheel, minus=road)
    for name, value, x in (("road_accel_g", road_rms, road), ("body_accel_g", cba_rms, body),
                           ("wheel_accel_g", tda_rms, wheel)):
        if not math.isfinite(value):
            peak = float(np.max(np.abs(x)))
            raise RunLogError(
                f"{log.path}: the {name} samples in the analysis window {start_s:.3f}-{end_s:.3f} s reach "
                f"{peak:.3g} g, beyond any accelerometer measurement (their rms overflows)")
    if not road_rms >= ROAD_NOISE_FLOOR_G:
        raise RunLogError(
            f"{log.path}: the road accelerometer reads no motion (road_accel_g rms {road_rms:.2g} g over "
            f"the window {start_s:.3f}-{end_s:.3f} s, below the noise floor of {ROAD_NOISE_FLOOR_G:g} g): "
            "is it disconnected?")
    complete, stop_reason = run_completion(log)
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
        complete=complete,
        stop_reason=stop_reason,
    )
