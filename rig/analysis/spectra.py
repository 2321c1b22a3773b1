"""Spectra of a run: Welch PSDs of the accelerometers and the transmissibility body/road and
wheel/road with the H1 estimator and its coherence (``rig spectra``, the report's spectra).

Over the run's analysis window (the one ``rig analyze`` uses: whole crank cycles of a sine
test, release to settled of a drop, the record or excite phase of a road test) each signal has
its mean removed per segment (``detrend="constant"``) and is split into Hann-windowed segments
of `nperseg` samples overlapping by half (:func:`scipy.signal.welch`, :func:`scipy.signal.csd`,
:func:`scipy.signal.coherence`, one-sided, density scaling):

- ``psd_<signal>_g2_per_hz``: the PSD of body, wheel, road and TDA (wheel - road), g^2/Hz;
- ``transmissibility_<body|wheel>``: ``|H1|`` with ``H1 = Pxy / Pxx``, ``x`` the road
  accelerometer (the input), ``y`` the body or wheel accelerometer; an acceleration ratio,
  dimensionless (for a rigid road input the same as the displacement ratio ``Z / Zr``);
- ``phase_<body|wheel>_deg``: the angle of ``H1``, degrees in (-180, 180] (negative: the
  response lags the road);
- ``coherence_<body|wheel>``: ``|Pxy|^2 / (Pxx Pyy)``, 0..1; below about 0.9 the
  transmissibility of that bin is not to be trusted (noise, or a bin the road does not excite).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from rig.analysis.logs import analysing
from rig.analysis.rig_tests import analyze_run
from rig.analysis.road_tests import analyze_road_run, json_ready
from rig.analysis.signals import window_slice
from rig.analysis.tables import csv_table
from rig.errors import RunLogError
from rig.log.topics import DAQ_ACCEL, MOTOR_STATUS, PHASE, SAFETY_EVENT
from rig.run.experiments import ROAD_TESTS

__all__ = ["SIGNALS", "SPECTRA_COLUMNS", "Spectra", "compute_spectra", "default_nperseg", "render_spectra",
           "run_spectra"]

#: The signals of the PSD columns: name -> accelerometer channel (tda: wheel - road).
SIGNALS = ("body", "wheel", "road", "tda")

#: The columns of ``rig spectra`` (csv header, json keys of ``columns``), in this order.
SPECTRA_COLUMNS = ("frequency_hz", *(f"psd_{s}_g2_per_hz" for s in SIGNALS), "transmissibility_body",
                   "transmissibility_wheel", "phase_body_deg", "phase_wheel_deg", "coherence_body",
                   "coherence_wheel")

#: The longest default segment, samples (2^15: 0.15 Hz bins at 5 kHz).
MAX_DEFAULT_NPERSEG = 1 << 15
#: The fewest Welch segments the default segment length leaves in the window (with 50 % overlap).
MIN_DEFAULT_SEGMENTS = 7


@dataclass
class Spectra:
    """The spectra of one run over its analysis window.

    Attributes
    ----------
    file, test, case : str
        The run.
    window_s : list of float
        ``[start, end]`` of the analysis window, s since the start of the log.
    sample_rate_hz : float
        DAQ sample rate, Hz.
    nperseg : int
        Samples per Welch segment; the frequency resolution is ``sample_rate_hz / nperseg`` Hz.
    n_segments : int
        Welch segments averaged (50 % overlap).
    columns : dict of str to numpy.ndarray
        One array per entry of :data:`SPECTRA_COLUMNS` (units in the module docstring).
    """

    file: str
    test: str
    case: str
    window_s: list[float]
    sample_rate_hz: float
    nperseg: int
    n_segments: int
    columns: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def resolution_hz(self) -> float:
        """The bin width, Hz."""
        return self.sample_rate_hz / self.nperseg

    def peak_frequency_hz(self, column: str, above_hz: float = 0.0, below_hz: float = np.inf) -> float:
        """The frequency of the largest value of `column` in ``(above_hz, below_hz]``, Hz."""
        f = self.columns["frequency_hz"]
        values = np.where((f > above_hz) & (f <= below_hz), self.columns[column], -np.inf)
        return float(f[int(np.argmax(values))])


def default_nperseg(n_samples: int) -> int:
    """The default Welch segment: the largest power of two that leaves at least
    :data:`MIN_DEFAULT_SEGMENTS` half-overlapping segments in `n_samples` (at least 16 samples,
    at most :data:`MAX_DEFAULT_NPERSEG`)."""
    longest = 2 * n_samples // (MIN_DEFAULT_SEGMENTS + 1)
    nperseg = 16
    while nperseg * 2 <= min(longest, MAX_DEFAULT_NPERSEG):
        nperseg *= 2
    return nperseg


def compute_spectra(body_g, wheel_g, road_g, sample_rate_hz: float, nperseg: int | None = None) -> dict[str, np.ndarray]:
    """The spectra columns of three accelerometer records (:data:`SPECTRA_COLUMNS`).

    Parameters
    ----------
    body_g, wheel_g, road_g : array_like
        Equal-length finite records, g.
    sample_rate_hz : float
        Their sample rate, Hz.
    nperseg : int, optional
        Samples per segment (default :func:`default_nperseg`); at most the record's length.

    Returns
    -------
    dict of str to numpy.ndarray
        The columns, one element per frequency bin from 0 to the Nyquist frequency.

    Raises
    ------
    ValueError
        Unequal or too short records, non-finite samples, a bad `nperseg`, a flat road.
    """
    # lazily: scipy costs a second at start-up, and `rig --help` must not import it
    from scipy import signal as sps

    body, wheel, road = (np.asarray(x, dtype=float) for x in (body_g, wheel_g, road_g))
    if not (body.shape == wheel.shape == road.shape) or body.ndim != 1:
        raise ValueError(f"the spectra need three equal 1-D records, got {body.shape}, {wheel.shape}, {road.shape}")
    if body.size < 16:
        raise ValueError(f"the window holds {body.size} samples, too few for a spectrum (at least 16)")
    if not (np.all(np.isfinite(body)) and np.all(np.isfinite(wheel)) and np.all(np.isfinite(road))):
        raise ValueError("the window holds non-finite accelerometer samples")
    if nperseg is None:
        nperseg = default_nperseg(body.size)
    if not 16 <= nperseg <= body.size:
        raise ValueError(f"--nperseg must be between 16 and the window's {body.size} samples, got {nperseg}")
    kw = {"fs": float(sample_rate_hz), "window": "hann", "nperseg": int(nperseg), "noverlap": int(nperseg) // 2,
          "detrend": "constant"}
    columns: dict[str, np.ndarray] = {}
    f, p_road = sps.welch(road, **kw)
    if not np.any(p_road > 0.0):
        raise ValueError("the road accelerometer is flat over the window: no transmissibility")
    columns["frequency_hz"] = f
    for name, x in (("body", body), ("wheel", wheel), ("road", road), ("tda", wheel - road)):
        columns[f"psd_{name}_g2_per_hz"] = p_road if name == "road" else sps.welch(x, **kw)[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        for name, y in (("body", body), ("wheel", wheel)):
            _, p_xy = sps.csd(road, y, **kw)  # conj(X) Y: the road is the input
            h1 = p_xy / p_road
            columns[f"transmissibility_{name}"] = np.abs(h1)
            columns[f"phase_{name}_deg"] = np.degrees(np.angle(h1))
        for name, y in (("body", body), ("wheel", wheel)):
            columns[f"coherence_{name}"] = sps.coherence(road, y, **kw)[1]
    return {k: columns[k] for k in SPECTRA_COLUMNS}


def run_spectra(path, nperseg: int | None = None) -> Spectra:
    """The spectra of one run log over its analysis window.

    Parameters
    ----------
    path : str, os.PathLike or RunLog
        A run log (any test: rig tests on the rig's accelerometers, road tests on the vehicle
        model's simulated ones).
    nperseg : int, optional
        Samples per Welch segment (default :func:`default_nperseg` of the window).

    Raises
    ------
    RunLogError
        The log cannot be analysed (as ``rig analyze``), or its window is too short for
        `nperseg`.
    """
    with analysing(path) as log:
        test = log.metadata.get("test", "")
        log.preload([DAQ_ACCEL, PHASE, SAFETY_EVENT],
                    tables={MOTOR_STATUS: ("crank_angle_rad", "age_s")} if test == "sine" else None)
        if test in ROAD_TESTS:
            window_s = analyze_road_run(log).window_s
        else:
            window_s = analyze_run(log).window_s
        accel = log.accel()
        inside = window_slice(accel.time_s, window_s[0], window_s[1], accel.sample_rate_hz)
        records = [accel.channels[f"{s}_accel_g"][inside] for s in ("body", "wheel", "road")]
        try:
            columns = compute_spectra(*records, accel.sample_rate_hz, nperseg)
        except ValueError as e:
            raise RunLogError(f"{log.path}: {e} (window {window_s[0]:.3f}-{window_s[1]:.3f} s)") from None
        n = int(records[0].size)
        used = int(nperseg or default_nperseg(n))
        return Spectra(file=str(log.path), test=test, case=log.metadata.get("case", ""),
                       window_s=[float(window_s[0]), float(window_s[1])],
                       sample_rate_hz=float(accel.sample_rate_hz), nperseg=used,
                       n_segments=1 + (n - used) // (used - used // 2), columns=columns)


def render_spectra(spectra: Spectra, fmt: str = "csv") -> str:
    """``rig spectra``'s output: csv (header :data:`SPECTRA_COLUMNS`, one row per bin) or json
    (``file``, ``test``, ``case``, ``window_s``, ``sample_rate_hz``, ``nperseg``,
    ``n_segments``, ``resolution_hz``, ``estimator`` and ``columns``: each column a list, the
    non-finite values, e.g. the transmissibility of a bin without road, as null)."""
    if fmt == "csv":
        rows = np.column_stack([spectra.columns[c] for c in SPECTRA_COLUMNS])
        return csv_table(list(SPECTRA_COLUMNS), [[_cell(v) for v in row] for row in rows])
    if fmt == "json":
        document = {"file": spectra.file, "test": spectra.test, "case": spectra.case, "window_s": spectra.window_s,
                    "sample_rate_hz": spectra.sample_rate_hz, "nperseg": spectra.nperseg,
                    "n_segments": spectra.n_segments, "resolution_hz": spectra.resolution_hz,
                    "estimator": "H1 = Pxy/Pxx, x = road accelerometer; Welch, Hann, 50 % overlap",
                    "columns": {c: [float(v) for v in spectra.columns[c]] for c in SPECTRA_COLUMNS}}
        return json.dumps(json_ready(document), indent=2, allow_nan=False) + "\n"
    raise ValueError(f"unknown spectra format {fmt!r} (csv, json)")


def _cell(value: float) -> str:
    return format(float(value), ".6g") if np.isfinite(value) else ""
