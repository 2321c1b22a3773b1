"""Frequency-response sweeps: variance gains (4-84) over many simulated points, serial or on Dask.

A sweep is a list of :class:`SweepPoint` (case, frequency, road amplitude, cycles, seed). A
*point function* ``point_function(point) -> dict[str, float]`` runs one point (for example one
simulated run of the rig to steady state) and returns its variance gains. :func:`run_sweep`
evaluates the points serially in-process (``workers=1``), on a loopback-only
``dask.distributed.LocalCluster`` with one single-threaded worker process per core
(``workers=None``, the default, or ``workers=N``), or on an existing Dask cluster
(``scheduler="tcp://HOST:PORT"``). Results are appended to a JSON-lines cache as they arrive, so
a rerun skips the points already computed and a killed sweep loses at most the points in flight.
The local cluster's workers take one point at a time, longest first, and a worker that has
closed normally ends with ``os._exit(0)`` once its logging and standard streams are flushed
(:func:`dask_setup`): no Python teardown, and no ``atexit`` handler registered before the
worker's own runs (a point function must not rely on one). :func:`write_sweep_outputs` writes the curves as CSV, JSON and a PNG figure, one subplot per
response and one line per case (compare several cases in one figure, like figures 2-7..2-9 and
4-14..4-16 of the dissertation). The machinery (cache, workers, progress) takes other kinds of
point too: ``run_sweep(..., point_type=...)`` with a class that has ``COLUMNS``, ``from_record``,
``key``, ``sort_key``, ``to_dict`` and ``cost_s`` (the rig's torque sweep,
:class:`rig.studies.torque_sweep.TorquePoint`, with its own outputs).

Variance gain, equation (4-84)
------------------------------
The road is excited with ``r = A sin(w t)`` for ``N`` whole cycles and the gain of a response
``z`` is ``G(w) = sqrt( integral z^2 dt / integral A^2 sin^2(w t) dt )`` over the record; see
:func:`rig.analysis.road_tests.variance_gain` (what ``rig sweep``'s points compute from the plant's
true state). ``G`` has the units of ``z`` per metre of road: (m/s^2)/m for body
acceleration, m/m for suspension and tire deflection.

Value names
-----------
A point function may return any names; these three are the responses of (4-84) and come first,
in this order, in every output (:data:`GAIN_NAMES`):

``body_accel``             car-body acceleration gain, (m/s^2)/m
``suspension_deflection``  suspension deflection ``zs - zu`` gain, m/m
``tire_deflection``        tire deflection ``zu - zr`` gain, m/m

Other names follow in alphabetical order.

Point key and seed
------------------
``SweepPoint.key`` is ``"CASE|f=FREQUENCY|A=AMPLITUDE|N=CYCLES|seed=SEED"`` with the floats in
Python's shortest round-trip ``repr`` (``"passive|f=2.5|A=0.01|N=40|seed=3412776529"``). The seed
of :meth:`SweepPoint.create` / :func:`make_points` is :func:`derive_seed`: the first 4 bytes
(big-endian) of SHA-256 of ``"rig-sweep-seed/1|BASE|CASE|repr(FREQUENCY)"``, an integer in
``[0, 2**32)`` usable by ``numpy.random.default_rng``, ``RandomState`` and ``random.seed``.

Cache format (``OUT_DIR/sweep-cache.jsonl``; ``rig sweep`` names it
``sweep-cache-<digest>.jsonl`` after its set-up, :func:`rig.studies.frequency_response.cache_name`)
---------------------------------------------
One JSON object per line, appended, flushed and fsync'ed as each point finishes (a *result
record*)::

    {"v": 1, "key": "...", "case": "passive", "frequency_hz": 2.5, "amplitude_m": 0.01,
     "cycles": 40, "seed": 3412776529, "status": "ok", "values": {"body_accel": 12.3, ...},
     "error": null}

``status`` is ``"ok"`` or ``"failed"``; a failed record has ``"values": {}`` and ``error`` the
one-line message (``"ZeroDivisionError: float division by zero"``). When a key occurs more than
once the last line wins. Lines that do not parse (a line cut short by a kill) are ignored. On a
rerun the points with an ``"ok"`` record are skipped; failed points are run again unless
``retry_failed=False``. Result records are also what :func:`run_sweep` returns (without
``"v"``), sorted by (case, frequency_hz, amplitude_m, cycles, seed).

CSV format (``OUT_DIR/STEM.csv``)
---------------------------------
Header ``case,frequency_hz,amplitude_m,cycles,seed,<value names>,status,error``: the value names
in the order above (only those present in some result), one row per point in result order,
floats in shortest round-trip form, empty value cells for a failed point.

JSON format (``OUT_DIR/STEM.json``)
-----------------------------------
An object with keys

``format``       ``"rig-sweep/1"``
``value_names``  the value names in output order
``units``        ``{name: unit string}`` for each value name
``summary``      ``{"total": n, "ok": n, "failed": n}``
``points``       the result records (keys as in the cache, without ``"v"``)
``curves``       one entry per curve (case, amplitude, cycles) with ``label``, ``case``,
                 ``amplitude_m``, ``cycles``, ``frequency_hz`` (list, ascending) and ``values``
                 (``{name: list}``), from the ``"ok"`` points only

:func:`load_sweep_json` reads the points back (to compare sweeps of several cases later).

PNG (``OUT_DIR/STEM.png``)
--------------------------
One subplot per value name, one line per curve, frequency in Hz on a log axis, gain on a log
axis (``loglog=False``: linear gain axis), rendered with matplotlib's Agg canvas (no pyplot).
"""

from __future__ import annotations

import atexit
import csv
import hashlib
import io
import json
import logging
import math
import os
import re
import sys
import tempfile
import time
import weakref
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rig.errors import BackendUnavailable, RigConfigError
from rig.files import atomic_output, make_folder

#: Most frequencies one ``--freq-hz`` may ask for (each is a whole simulated run).
MAX_POINTS_PER_CASE = 10_000

GAIN_NAMES: tuple[str, ...] = ("body_accel", "suspension_deflection", "tire_deflection")
"""The three responses of (4-84), in output order."""

GAIN_UNITS: dict[str, str] = {
    "body_accel": "(m/s^2)/m",
    "suspension_deflection": "m/m",
    "tire_deflection": "m/m",
}
"""Units of the gains in :data:`GAIN_NAMES` (response units per metre of road amplitude)."""

GAIN_TITLES: dict[str, str] = {
    "body_accel": "car body acceleration",
    "suspension_deflection": "suspension deflection",
    "tire_deflection": "tire deflection",
    # the rig's torque sweep (rig.studies.torque_sweep): rms gains and the fundamental's transmissibility
    "cba": "CBA rms gain, body / road",
    "tda": "TDA rms gain, (wheel - road) / road",
    "transmissibility_body_fundamental": "body / road at the crank frequency",
    "transmissibility_wheel_fundamental": "wheel / road at the crank frequency",
    "phase_body_fundamental_deg": "phase of body / road at the crank frequency",
    "phase_wheel_fundamental_deg": "phase of wheel / road at the crank frequency",
}
"""Titles in words of the value names (panel titles and axis labels of the figure)."""

POINT_COLUMNS: tuple[str, ...] = ("case", "frequency_hz", "amplitude_m", "cycles", "seed")
"""The point's fields, the first CSV columns."""

CACHE_FILENAME = "sweep-cache.jsonl"
CACHE_VERSION = 1
JSON_FORMAT = "rig-sweep/1"
SEED_LIMIT = 2**32

_SEED_PREFIX = "rig-sweep-seed/1"
_CASE_FORBIDDEN = re.compile(r"[|\x00-\x1f\x7f]")

PointFunction = Callable[["SweepPoint"], Mapping[str, float]]


# -- frequency specs ------------------------------------------------------------------------------

def parse_frequency_spec(text: str, what: str = "frequency", unit: str = "Hz") -> np.ndarray:
    """Parse ``"START:STOP:COUNT"`` (optionally ``":log"`` or ``":lin"``) into frequencies.

    Parameters
    ----------
    text : str
        ``START:STOP:COUNT[:SPACING]``: first and last frequency in Hz (both > 0,
        ``STOP >= START``), the number of points (integer >= 1) and an optional spacing,
        ``lin`` (default, ``numpy.linspace``) or ``log`` (``numpy.geomspace``). ``COUNT`` 1 needs
        ``START == STOP``; ``START == STOP`` needs ``COUNT`` 1.
    what, unit : str, optional
        The quantity and its unit in the error messages (``rig sweep --torque-nm``: ``"torque"``,
        ``"N m"``); the spec's form is the same.

    Returns
    -------
    numpy.ndarray
        Strictly increasing float64 values (frequencies in Hz; in `unit`); the first is START and
        the last STOP exactly.

    Raises
    ------
    ValueError
        One line naming the field and the bad value.
    """
    if not isinstance(text, str):
        raise ValueError(f"{what} spec must be a string 'START:STOP:COUNT', got {text!r}")
    fields = [f.strip() for f in text.strip().split(":")]
    if len(fields) not in (3, 4):
        raise ValueError(f"{what} spec {text!r}: expected START:STOP:COUNT[:log], "
                         f"got {len(fields)} field(s)")
    values = []
    for name, raw in (("START", fields[0]), ("STOP", fields[1])):
        try:
            value = float(raw)
        except ValueError:
            raise ValueError(f"{what} spec {text!r}: {name} {raw!r} is not a number") from None
        if not math.isfinite(value):
            raise ValueError(f"{what} spec {text!r}: {name} {raw!r} is not finite")
        if value <= 0.0:
            raise ValueError(f"{what} spec {text!r}: {name} {raw!r} {unit} must be > 0")
        values.append(value)
    start_hz, stop_hz = values
    try:
        count = int(fields[2])
    except ValueError:
        raise ValueError(f"{what} spec {text!r}: COUNT {fields[2]!r} is not an integer") from None
    if count < 1:
        raise ValueError(f"{what} spec {text!r}: COUNT {count} must be >= 1")
    if count > MAX_POINTS_PER_CASE:
        raise ValueError(f"{what} spec {text!r}: COUNT {count} is more than {MAX_POINTS_PER_CASE} "
                         "points per case")
    if stop_hz < start_hz:
        raise ValueError(f"{what} spec {text!r}: STOP {stop_hz!r} {unit} is below START {start_hz!r} {unit}")
    if count == 1 and stop_hz != start_hz:
        raise ValueError(f"{what} spec {text!r}: COUNT 1 needs START == STOP")
    if count > 1 and stop_hz == start_hz:
        raise ValueError(f"{what} spec {text!r}: START == STOP needs COUNT 1, got {count}")
    spacing = fields[3].lower() if len(fields) == 4 else "lin"
    if spacing not in ("lin", "log"):
        raise ValueError(f"{what} spec {text!r}: spacing {fields[3]!r} must be 'lin' or 'log'")
    if spacing == "log":
        frequencies_hz = np.geomspace(start_hz, stop_hz, count)
    else:
        frequencies_hz = np.linspace(start_hz, stop_hz, count)
    frequencies_hz[0], frequencies_hz[-1] = start_hz, stop_hz
    if count > 1 and not np.all(np.diff(frequencies_hz) > 0):
        raise ValueError(f"{what} spec {text!r}: COUNT {count} too large for distinct values")
    return frequencies_hz


# -- variance gain (4-84) -------------------------------------------------------------------------

def derive_seed(base_seed: int, case: str, frequency_hz: float) -> int:
    """Deterministic seed of one sweep point from a base seed, the case and the frequency.

    Parameters
    ----------
    base_seed : int
        The sweep's base seed (>= 0).
    case : str
        Case name.
    frequency_hz : float
        Excitation frequency in Hz.

    Returns
    -------
    int
        First 4 bytes (big-endian) of SHA-256 of ``"rig-sweep-seed/1|BASE|CASE|repr(f)"``, in
        ``[0, 2**32)``; the same on every machine and Python run (never ``hash()``).
    """
    if isinstance(base_seed, bool) or not isinstance(base_seed, (int, np.integer)) or base_seed < 0:
        raise ValueError(f"base_seed must be an integer >= 0, got {base_seed!r}")
    text = f"{_SEED_PREFIX}|{int(base_seed)}|{case}|{float(frequency_hz)!r}"
    return int.from_bytes(hashlib.sha256(text.encode("utf-8")).digest()[:4], "big")


@dataclass(frozen=True)
class SweepPoint:
    """One point of a sweep: a case excited at one frequency.

    Parameters
    ----------
    case : str
        Case name (non-empty; no ``|`` or control characters).
    frequency_hz : float
        Excitation frequency in Hz (> 0).
    amplitude_m : float
        Road amplitude ``A`` in m (> 0).
    cycles : int
        Number of excitation cycles ``N`` (>= 1).
    seed : int
        Seed for any randomness of the run, in ``[0, 2**32)``; see :meth:`create`.

    Notes
    -----
    Numeric fields are normalised to Python ``int``/``float`` so that :attr:`key` is stable
    whatever numeric type was passed.
    """

    case: str
    frequency_hz: float
    amplitude_m: float
    cycles: int
    seed: int

    def __post_init__(self) -> None:
        if not isinstance(self.case, str) or not self.case or _CASE_FORBIDDEN.search(self.case):
            raise ValueError(f"case must be a non-empty string without '|' or control characters, "
                             f"got {self.case!r}")
        for name in ("frequency_hz", "amplitude_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise ValueError(f"{name} must be a number, got {value!r}")
            value = float(value)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a finite value > 0, got {value!r}")
            object.__setattr__(self, name, value)
        for name, low, high in (("cycles", 1, None), ("seed", 0, SEED_LIMIT)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"{name} must be an integer, got {value!r}")
            value = int(value)
            if value < low or (high is not None and value >= high):
                bound = f"in [{low}, {high})" if high is not None else f">= {low}"
                raise ValueError(f"{name} must be {bound}, got {value!r}")
            object.__setattr__(self, name, value)

    @classmethod
    def create(cls, case: str, frequency_hz: float, amplitude_m: float, cycles: int,
               base_seed: int = 0) -> "SweepPoint":
        """Make a point whose seed is :func:`derive_seed` of ``base_seed``, case and frequency.

        Parameters
        ----------
        case : str
            Case name.
        frequency_hz : float
            Excitation frequency in Hz.
        amplitude_m : float
            Road amplitude in m.
        cycles : int
            Number of excitation cycles.
        base_seed : int, optional
            The sweep's base seed (default 0).

        Returns
        -------
        SweepPoint
        """
        return cls(case, frequency_hz, amplitude_m, cycles,
                   derive_seed(base_seed, case, float(frequency_hz)))

    @property
    def key(self) -> str:
        """Stable identity string ``"CASE|f=F|A=A|N=N|seed=S"`` (floats as shortest ``repr``)."""
        return (f"{self.case}|f={self.frequency_hz!r}|A={self.amplitude_m!r}|"
                f"N={self.cycles}|seed={self.seed}")

    def sort_key(self) -> tuple:
        """Output order: (case, frequency_hz, amplitude_m, cycles, seed)."""
        return (self.case, self.frequency_hz, self.amplitude_m, self.cycles, self.seed)

    #: The point's fields, in record and CSV order.
    COLUMNS = POINT_COLUMNS

    @classmethod
    def from_record(cls, record: Mapping[str, Any]) -> "SweepPoint":
        """The point of a result or cache record (its :attr:`COLUMNS`); KeyError or ValueError
        when the record does not hold a valid point."""
        return cls(*(record[c] for c in cls.COLUMNS))

    @property
    def cost_s(self) -> float:
        """About how long the point's excitation lasts, s (``cycles / frequency_hz``): the longest
        points go to the workers first."""
        return self.cycles / self.frequency_hz

    def to_dict(self) -> dict[str, Any]:
        """The point's fields as a dict (keys of :data:`POINT_COLUMNS`)."""
        return {name: getattr(self, name) for name in POINT_COLUMNS}


def make_points(cases: Iterable[str], frequencies_hz: Iterable[float], *, amplitude_m: float,
                cycles: int, base_seed: int = 0) -> list[SweepPoint]:
    """The grid of points: every case at every frequency.

    Parameters
    ----------
    cases : iterable of str
        Case names (distinct).
    frequencies_hz : iterable of float
        Frequencies in Hz (distinct), e.g. from :func:`parse_frequency_spec`.
    amplitude_m : float
        Road amplitude in m, the same for every point.
    cycles : int
        Excitation cycles per point.
    base_seed : int, optional
        Base seed for :func:`derive_seed` (default 0).

    Returns
    -------
    list of SweepPoint
        Sorted by (case, frequency).
    """
    cases = list(cases)
    frequencies = [float(f) for f in frequencies_hz]
    if not cases:
        raise ValueError("cases must name at least one case, got none")
    if not frequencies:
        raise ValueError("frequencies_hz must hold at least one frequency, got none")
    points = [SweepPoint.create(c, f, amplitude_m, cycles, base_seed) for c in cases for f in frequencies]
    _check_unique(points)
    return sorted(points, key=SweepPoint.sort_key)


def _check_unique(points: Sequence[SweepPoint]) -> None:
    seen: set[str] = set()
    for p in points:
        if p.key in seen:
            raise ValueError(f"points holds the point {p.key!r} twice")
        seen.add(p.key)


# -- evaluating one point -------------------------------------------------------------------------

def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def evaluate_point(point_function: PointFunction, point: SweepPoint, abort_on: tuple = ()) -> dict[str, Any]:
    """Run one point and return its result record (never raises for an ``Exception`` other than
    those of `abort_on`).

    Parameters
    ----------
    point_function : callable
        ``point_function(point) -> mapping of str to float``.
    point : SweepPoint
        The point.
    abort_on : tuple of exception classes, optional
        Errors that are not a failed point but the end of the sweep (the lab rig did not start):
        they propagate.

    Returns
    -------
    dict
        ``{"key", "case", "frequency_hz", "amplitude_m", "cycles", "seed", "status", "values",
        "error"}``: ``status`` ``"ok"`` with ``values`` a dict of finite floats, or ``"failed"``
        with ``error`` the one-line ``"ExceptionType: message"`` (also when the function returns
        something other than a mapping of names to finite numbers). ``BaseException`` that is
        not an ``Exception`` (``KeyboardInterrupt``) propagates.
    """
    record: dict[str, Any] = {"key": point.key, **point.to_dict(), "status": "ok", "values": {},
                              "error": None}
    try:
        raw = point_function(point)
        if not isinstance(raw, Mapping):
            raise TypeError(f"point_function returned {type(raw).__name__}, expected a mapping of str to float")
        values: dict[str, float] = {}
        for name, value in raw.items():
            if not isinstance(name, str) or not name:
                raise TypeError(f"point_function returned a value name {name!r}; names must be non-empty str")
            if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
                raise TypeError(f"point_function returned {name}={value!r}; values must be numbers")
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"point_function returned {name}={value!r}; values must be finite")
            values[name] = value
    except abort_on:
        raise
    except Exception as exc:  # a failed point is data, not the end of the sweep
        record["status"] = "failed"
        record["error"] = _one_line(f"{type(exc).__name__}: {exc}")
        return record
    record["values"] = dict(sorted(values.items(), key=lambda kv: _value_order_key(kv[0])))
    return record


def _value_order_key(name: str) -> tuple:
    return (GAIN_NAMES.index(name), "") if name in GAIN_NAMES else (len(GAIN_NAMES), name)


def value_names(results: Iterable[Mapping[str, Any]]) -> list[str]:
    """Value names present in any result, in output order (:data:`GAIN_NAMES` first, then sorted).

    Parameters
    ----------
    results : iterable of dict
        Result records.

    Returns
    -------
    list of str
    """
    names = {name for r in results for name in (r.get("values") or {})}
    return sorted(names, key=_value_order_key)


# -- cache ----------------------------------------------------------------------------------------

def read_cache(path: str | os.PathLike, point_type: type = SweepPoint) -> dict[str, dict[str, Any]]:
    """Read a sweep cache file: the last valid record of each key.

    Parameters
    ----------
    path : path-like
        The JSON-lines cache (missing file: empty result).
    point_type : type, optional
        The class of the points (:class:`SweepPoint`, or another with ``COLUMNS``,
        ``from_record``, ``key`` and ``to_dict``, such as
        :class:`rig.studies.torque_sweep.TorquePoint`).

    Returns
    -------
    dict
        ``{key: record}``; lines that do not parse as a complete record are skipped.
    """
    path = Path(path)
    records: dict[str, dict[str, Any]] = {}
    if not path.exists():
        return records
    with path.open("r", encoding="utf-8", errors="replace") as f:
        for line in f:
            record = _parse_cache_line(line, point_type)
            if record is not None:
                records[record["key"]] = record
    return records


def _parse_cache_line(line: str, point_type: type = SweepPoint) -> dict[str, Any] | None:
    try:
        data = json.loads(line)
    except ValueError:
        return None
    if not isinstance(data, dict) or data.get("v") != CACHE_VERSION:
        return None
    try:
        point = point_type.from_record(data)
    except (KeyError, ValueError, TypeError):
        return None
    status, values = data.get("status"), data.get("values")
    if point.key != data.get("key") or status not in ("ok", "failed") or not isinstance(values, dict):
        return None
    if status == "ok" and not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                  and math.isfinite(v) for v in values.values()):
        return None
    return {"key": point.key, **point.to_dict(), "status": status,
            "values": {k: float(v) for k, v in values.items()}, "error": data.get("error")}


class _CacheWriter:
    """Append-only JSON-lines writer: one line per record, flushed and fsync'ed."""

    def __init__(self, path: Path):
        self.path = path
        needs_newline = False
        if path.exists() and path.stat().st_size > 0:
            with path.open("rb") as f:
                f.seek(-1, os.SEEK_END)
                needs_newline = f.read(1) != b"\n"
        self._file = path.open("a", encoding="utf-8")
        if needs_newline:  # a line cut short by a kill: do not glue the next record onto it
            self._file.write("\n")

    def append(self, record: Mapping[str, Any]) -> None:
        self._file.write(json.dumps({"v": CACHE_VERSION, **record}, allow_nan=False) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        self._file.close()


# -- running a sweep ------------------------------------------------------------------------------

@dataclass(frozen=True)
class SweepSummary:
    """Counts of one :func:`run_sweep` call.

    Attributes
    ----------
    total : int
        Points requested.
    computed : int
        Points evaluated in this call (ok or failed).
    skipped : int
        Points taken from the cache without evaluation.
    failed : int
        Points whose result is ``"failed"`` (computed now or, with ``retry_failed=False``,
        cached).
    mode : str
        ``"serial"``, ``"local-cluster"``, ``"scheduler"`` or ``"none"`` (nothing to compute).
    workers : int
        Worker processes used (1 for serial, 0 when nothing was computed).
    cache_path : str
        The cache file.
    """

    total: int
    computed: int
    skipped: int
    failed: int
    mode: str
    workers: int
    cache_path: str

    def line(self) -> str:
        """One-line human summary."""
        return (f"sweep: {self.total} points, {self.computed} computed, {self.skipped} skipped "
                f"(cached), {self.failed} failed; {self.mode} on {self.workers} worker(s); "
                f"cache {self.cache_path}")


class SweepResults(list):
    """The result records of a sweep (a ``list`` of dicts) plus its :class:`SweepSummary`.

    Attributes
    ----------
    summary : SweepSummary
    """

    def __init__(self, records: Iterable[dict[str, Any]], summary: SweepSummary):
        super().__init__(records)
        self.summary = summary


class _Progress:
    """A rich progress bar on stderr (done/total, skipped, failed), or nothing."""

    def __init__(self, enabled: bool, total: int, skipped: int, description: str):
        self._progress = None
        self.failed = 0
        self.skipped = skipped
        if not enabled:
            return
        # lazily: rich is needed only with a progress bar
        from rich.console import Console
        from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                                   TimeElapsedColumn)
        self._progress = Progress(
            TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
            TextColumn("skipped {task.fields[skipped]}  failed {task.fields[failed]}"),
            TimeElapsedColumn(), console=Console(stderr=True), transient=False)
        self._task = self._progress.add_task(description, total=total, completed=skipped,
                                             skipped=skipped, failed=0)
        self._progress.start()

    def advance(self, record: Mapping[str, Any]) -> None:
        if record["status"] != "ok":
            self.failed += 1
        if self._progress is not None:
            self._progress.update(self._task, advance=1, failed=self.failed)

    def close(self, summary: SweepSummary | None) -> None:
        if self._progress is not None:
            self._progress.stop()
            if summary is not None:
                self._progress.console.print(summary.line(), highlight=False, soft_wrap=True)


def _default_workers() -> int:
    return max(1, os.cpu_count() or 1)


def start_local_cluster(n_workers: int):
    """Start a loopback-only LocalCluster: processes, one thread each, no dashboard.

    Parameters
    ----------
    n_workers : int
        Worker processes (>= 1).

    Returns
    -------
    distributed.LocalCluster
        Bound to 127.0.0.1 (scheduler, workers and the scheduler's health HTTP endpoint on a
        random port), with :data:`LOCAL_CLUSTER_CONFIG` and :func:`dask_setup` in every worker.
        Close it (context manager or ``close()``).
    """
    if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
        raise ValueError(f"n_workers must be an integer >= 1, got {n_workers!r}")
    # lazily: dask costs a second at start-up, needed only in parallel
    import dask
    from distributed import LocalCluster

    with dask.config.set(LOCAL_CLUSTER_CONFIG):  # read as the scheduler and the nannies are made
        return LocalCluster(
            n_workers=n_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address=None, worker_dashboard_address=None,
            scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
            preload=[__name__],  # dask_setup below: a closed worker ends without Python's teardown
            silence_logs=logging.CRITICAL)  # a failing task is reported by its caller, in one line


#: Dask settings of :func:`start_local_cluster`'s cluster: no statistical profiler in the
#: workers (100 samples a second of the point's stack, for a dashboard the cluster does not
#: have; it doubled an idle worker's CPU), and one task at a time per worker, so the points go
#: out strictly longest first as workers free up (the list schedule that ends the workers
#: together) instead of a second one queued on a worker that may finish first; the system
#: monitor (for the dashboard) every 2 s instead of 0.5 s and the memory monitor every 1 s
#: instead of 0.1 s (together 0.1 CPU s in 10 s of the cluster, measured idle).
LOCAL_CLUSTER_CONFIG = {"distributed.worker.profile.enabled": False,
                        "distributed.scheduler.worker-saturation": 1.0,
                        "distributed.admin.system-monitor.interval": "2s",
                        "distributed.worker.memory.monitor-interval": "1s"}


def dask_setup(worker) -> None:
    """Dask's preload hook, run in each worker process of :func:`start_local_cluster` as it
    starts: once the worker has closed normally, its process ends at interpreter exit without
    Python's teardown of every module and object (0.4-0.8 s of a closing cluster on the 2-core
    VM, the process's whole state being thrown away anyway); a worker that ends otherwise
    (not closed: a crash, a kill) exits as before.

    Parameters
    ----------
    worker : distributed.Worker
        The starting worker (held weakly).
    """
    atexit.register(_end_closed_worker, weakref.ref(worker))


def _end_closed_worker(worker_ref) -> None:
    worker = worker_ref()
    if worker is None or getattr(worker.status, "name", None) != "closed":
        return
    logging.shutdown()  # what the skipped teardown would flush
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed or gone: nothing left to flush
            pass
    os._exit(0)


def _run_on_client(client, point_function: PointFunction, pending: Sequence[SweepPoint],
                   on_record: Callable[[dict[str, Any]], None]) -> None:
    from distributed import as_completed  # lazily: dask, only in parallel
    # Longest first (a run lasts about cycles / frequency): the last tasks are short, so the
    # workers finish together. Dask runs tasks roughly in submission order.
    order = sorted(pending, key=lambda p: (-p.cost_s, p.sort_key()))
    futures = {client.submit(evaluate_point, point_function, p, pure=False): p for p in order}
    try:
        for future in as_completed(list(futures), loop=client.loop):
            point = futures[future]
            try:
                record = future.result()
            except Exception as exc:  # the worker died (KilledWorker), or the task could not run
                record = {"key": point.key, **point.to_dict(), "status": "failed", "values": {},
                          "error": _one_line(f"{type(exc).__name__}: {exc}")}
            future.release()
            on_record(record)
    finally:
        client.cancel([f for f in futures if not f.done()])


def check_parallel_flags(workers: int | None, scheduler: str | None) -> None:
    """The CLI's ``--workers N`` / ``--scheduler tcp://HOST:PORT`` (of ``rig sweep`` and ``rig
    reproduce``): refuse a worker count below 1 and both flags at once.

    Raises
    ------
    RigConfigError
        One line naming the flag.
    """
    if workers is not None and workers < 1:
        raise RigConfigError(f"--workers must be >= 1, got {workers}")
    if workers is not None and scheduler:
        raise RigConfigError("--workers and --scheduler exclude each other")
    if scheduler is not None and not re.fullmatch(r"[a-z][a-z0-9+.-]*://\S+", scheduler):
        raise RigConfigError(f"--scheduler must be a Dask scheduler address like tcp://HOST:PORT, got {scheduler!r}")


def _scheduler_client(scheduler: str):
    """A Dask client on the cluster at ``scheduler``; an address that does not answer within
    10 s is a one-line :class:`rig.errors.BackendUnavailable`."""
    from distributed import Client  # lazily: dask, only on a cluster

    try:
        return Client(scheduler, set_as_default=False, timeout="10s")
    except (OSError, TimeoutError) as err:
        raise BackendUnavailable(f"cannot reach the Dask scheduler at {scheduler}: {err}") from None


def run_batch(function: Callable[[Any], Any], items: Sequence[Any], *, workers: int | None = None,
              scheduler: str | None = None) -> list[Any]:
    """Run ``function(item)`` for every item, in parallel like :func:`run_sweep`, without a cache.

    For batches of simulated runs that are not sweep points (``rig reproduce``): every core by
    default on a loopback LocalCluster, serially in-process with ``workers=1`` (or one item, or
    one core), or on the Dask cluster at ``scheduler``. ``function`` must be picklable (module
    level, or a ``functools.partial`` of such a function).

    Parameters
    ----------
    function : callable
        Called once per item.
    items : sequence
        Picklable arguments.
    workers : int or None, optional
        Worker processes (default: one per core).
    scheduler : str or None, optional
        ``"tcp://HOST:PORT"`` of a running Dask scheduler; excludes ``workers``.

    Returns
    -------
    list
        The results in the order of ``items``.

    Raises
    ------
    Exception
        The first exception an item raised (after the others finished or were cancelled).
    """
    if workers is not None and scheduler is not None:
        raise ValueError("give workers or scheduler, not both")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    items = list(items)
    n = min(len(items), workers if workers is not None else _default_workers())
    if scheduler is None and n <= 1:
        return [function(item) for item in items]
    from distributed import Client  # lazily: dask, only in parallel

    if scheduler is not None:
        client_cm = _scheduler_client(scheduler)
        cluster = None
    else:
        cluster = start_local_cluster(n)
        client_cm = Client(cluster)
    try:
        with client_cm as client:
            futures = [client.submit(function, item, pure=False) for item in items]
            results, first_error = [], None
            for future in futures:
                try:
                    results.append(future.result())
                except Exception as exc:  # noqa: BLE001 - re-raised below, once all are done
                    results.append(None)
                    first_error = first_error or exc
            if first_error is not None:
                raise first_error
            return results
    finally:
        if cluster is not None:
            cluster.close()


def run_sweep(points: Iterable[SweepPoint], point_function: PointFunction, *,
              out_dir: str | os.PathLike, workers: int | None = None, scheduler: str | None = None,
              progress: bool = True, cache_name: str = CACHE_FILENAME,
              retry_failed: bool = True, description: str = "sweep", point_type: type = SweepPoint,
              stop_after_failure: bool = False, abort_on: tuple = ()) -> SweepResults:
    """Evaluate sweep points in parallel with a resumable cache.

    Parameters
    ----------
    points : iterable of SweepPoint
        The points (distinct keys).
    point_function : callable
        ``point_function(point) -> {name: float}`` (e.g. ``body_accel``, ``suspension_deflection``,
        ``tire_deflection`` gains). For Dask it must be picklable and importable on the workers:
        a module-level function or a ``functools.partial`` of one (on a remote cluster the
        workers need the same packages installed).
    out_dir : path-like
        Directory of the cache (created if missing).
    workers : int or None, optional
        ``None`` (default): one worker per core (``os.cpu_count()``) on a loopback LocalCluster
        (:func:`start_local_cluster`); ``1``: serial, in this process, no Dask; ``N > 1``: a
        LocalCluster of N workers. Never more workers than pending points; one pending point or
        one core runs serially.
    scheduler : str or None, optional
        Address of a running Dask scheduler (``"tcp://HOST:PORT"``); excludes ``workers``.
    progress : bool, optional
        Show a progress bar and a summary line on stderr (default True).
    cache_name : str, optional
        File name of the cache in ``out_dir`` (default ``"sweep-cache.jsonl"``).
    retry_failed : bool, optional
        Run again the points whose cached record failed (default True).
    description : str, optional
        Label of the progress bar.
    point_type : type, optional
        The class of the points (default :class:`SweepPoint`; see :func:`read_cache`).
    stop_after_failure : bool, optional
        Serial mode: run no further point once one has failed (the lab rig: a point the
        supervisor stopped must be looked at before the rig moves again). The points not run are
        left out of the results (and of the cache: a rerun runs them).
    abort_on : tuple of exception classes, optional
        Serial mode: errors of a point that end the sweep instead of failing the point (a lab
        rig that did not start); they propagate, the point is not cached, the points cached
        before it stay.

    Returns
    -------
    SweepResults
        One result record per point (see the module docstring), sorted by
        (case, frequency_hz, amplitude_m, cycles, seed) whatever the completion order, with
        ``.summary`` (:class:`SweepSummary`).

    Raises
    ------
    ValueError
        Bad arguments or duplicate points.

    Notes
    -----
    Each finished point is appended (flushed and fsync'ed) to the cache before the next is
    awaited, so an interrupted sweep keeps every finished point. A point whose function raises
    is recorded as failed and the sweep goes on.
    """
    points = list(points)
    for p in points:
        if not isinstance(p, point_type):
            raise ValueError(f"points must be {point_type.__name__} instances, got {type(p).__name__}")
    _check_unique(points)
    if not callable(point_function):
        raise ValueError(f"point_function must be callable, got {point_function!r}")
    if scheduler is not None:
        if workers is not None:
            raise ValueError(f"workers ({workers!r}) and scheduler ({scheduler!r}) are exclusive")
        if not isinstance(scheduler, str) or "://" not in scheduler:
            raise ValueError(f"scheduler must be an address like 'tcp://HOST:PORT', got {scheduler!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"workers must be None or an integer >= 1, got {workers!r}")
    if not isinstance(cache_name, str) or not cache_name or Path(cache_name).name != cache_name:
        raise ValueError(f"cache_name must be a plain file name, got {cache_name!r}")

    out_dir = make_folder(out_dir, "the sweep's output folder")
    cache_path = out_dir / cache_name
    cached = read_cache(cache_path, point_type)
    done: dict[str, dict[str, Any]] = {}
    pending: list[SweepPoint] = []
    for p in sorted(points, key=point_type.sort_key):
        record = cached.get(p.key)
        if record is not None and (record["status"] == "ok" or not retry_failed):
            done[p.key] = record
        else:
            pending.append(p)

    n_cores = workers if workers is not None else _default_workers()
    if not pending:
        mode, n_used = "none", 0
    elif scheduler is not None:
        mode, n_used = "scheduler", 0
    elif n_cores == 1 or len(pending) == 1 or stop_after_failure:
        mode, n_used = "serial", 1
    else:
        mode, n_used = "local-cluster", min(n_cores, len(pending))

    bar = _Progress(progress, len(points), len(done), description)
    writer = _CacheWriter(cache_path)
    computed: dict[str, dict[str, Any]] = {}

    def on_record(record: dict[str, Any]) -> None:
        writer.append(record)
        computed[record["key"]] = record
        bar.advance(record)

    summary = None
    try:
        if mode == "serial":
            for p in pending:
                record = evaluate_point(point_function, p, abort_on)
                on_record(record)
                if stop_after_failure and record["status"] != "ok":
                    break
        elif mode == "local-cluster":
            from distributed import Client  # lazily: dask, only in parallel
            with start_local_cluster(n_used) as cluster, Client(cluster, set_as_default=False) as client:
                _run_on_client(client, point_function, pending, on_record)
        elif mode == "scheduler":
            from distributed import Client  # lazily: dask, only in parallel
            with _scheduler_client(scheduler) as client:
                n_used = len(client.scheduler_info().get("workers", {}))
                _run_on_client(client, point_function, pending, on_record)
        records = sorted([*done.values(), *computed.values()],
                         key=lambda r: point_type.from_record(r).sort_key())
        summary = SweepSummary(total=len(points), computed=len(computed), skipped=len(done),
                               failed=sum(r["status"] != "ok" for r in records), mode=mode,
                               workers=n_used, cache_path=str(cache_path))
    finally:
        writer.close()
        bar.close(summary)
    return SweepResults(records, summary)


# -- outputs --------------------------------------------------------------------------------------

def _sorted_records(results: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    records = []
    for r in results:
        point = SweepPoint(*(r[c] for c in POINT_COLUMNS))
        status = r.get("status", "ok")
        if status not in ("ok", "failed"):
            raise ValueError(f"result {point.key!r}: status must be 'ok' or 'failed', got {status!r}")
        records.append({"key": point.key, **point.to_dict(), "status": status,
                        "values": {k: float(v) for k, v in (r.get("values") or {}).items()},
                        "error": r.get("error")})
    records.sort(key=lambda r: (r["case"], r["frequency_hz"], r["amplitude_m"], r["cycles"], r["seed"]))
    _check_unique([SweepPoint(*(r[c] for c in POINT_COLUMNS)) for r in records])
    return records


def _curves(records: Sequence[Mapping[str, Any]], names: Sequence[str]) -> list[dict[str, Any]]:
    groups: dict[tuple, list[Mapping[str, Any]]] = {}
    for r in records:
        if r["status"] == "ok":
            groups.setdefault((r["case"], r["amplitude_m"], r["cycles"]), []).append(r)
    per_case: dict[str, int] = {}
    for case, _, _ in groups:
        per_case[case] = per_case.get(case, 0) + 1
    curves = []
    for (case, amplitude_m, cycles), members in sorted(groups.items()):
        members = sorted(members, key=lambda r: r["frequency_hz"])
        label = case if per_case[case] == 1 else f"{case} (A={amplitude_m:g} m, N={cycles})"
        curves.append({
            "label": label, "case": case, "amplitude_m": amplitude_m, "cycles": cycles,
            "frequency_hz": [r["frequency_hz"] for r in members],
            "values": {n: [r["values"].get(n) for r in members] for n in names},
        })
    return curves


_SUFFIX_UNITS = (("_mps2", "m/s^2"), ("_mps", "m/s"), ("_m", "m"), ("_n", "N"), ("_a", "A"), ("_s", "s"))


def unit_of(name: str) -> str:
    """Unit string of a value name: ``GAIN_UNITS``, else the unit its suffix names
    (``control_mass_travel_m`` -> ``"m"``), else ``"-"``."""
    if name in GAIN_UNITS:
        return GAIN_UNITS[name]
    for suffix, unit in _SUFFIX_UNITS:
        if name.endswith(suffix):
            return unit
    return "-"


def is_plain_stem(stem) -> bool:
    """Whether ``stem`` names files in the output folder itself (no folder part, not . or ..)."""
    return isinstance(stem, str) and bool(stem) and Path(stem).name == stem and stem not in (".", "..")


def write_sweep_outputs(results: Iterable[Mapping[str, Any]], out_dir: str | os.PathLike, stem: str,
                        *, title: str | None = None, loglog: bool = True) -> dict[str, Path]:
    """Write a sweep's curves as CSV, JSON and a PNG figure.

    Parameters
    ----------
    results : iterable of dict
        Result records (from :func:`run_sweep` or :func:`load_sweep_json`), possibly of several
        cases: each case becomes one line in every subplot.
    out_dir : path-like
        Output directory (created if missing).
    stem : str
        File name stem: writes ``STEM.csv``, ``STEM.json``, ``STEM.png``.
    title : str, optional
        Figure title.
    loglog : bool, optional
        Log gain axis (default True); False: linear gain axis. Frequency is always log.

    Returns
    -------
    dict
        ``{"csv": Path, "json": Path, "png": Path}``.

    Notes
    -----
    Formats are in the module docstring. Output is byte-identical for the same results.
    """
    if not is_plain_stem(stem):
        raise ValueError(f"stem must be a plain file name stem, got {stem!r}")
    records = _sorted_records(results)
    names = value_names(records)
    out_dir = make_folder(out_dir, "the sweep's output folder")
    paths = {"csv": out_dir / f"{stem}.csv", "json": out_dir / f"{stem}.json", "png": out_dir / f"{stem}.png"}

    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow([*POINT_COLUMNS, *names, "status", "error"])
    for r in records:
        values = [repr(r["values"][n]) if n in r["values"] else "" for n in names]
        writer.writerow([r["case"], repr(r["frequency_hz"]), repr(r["amplitude_m"]), r["cycles"],
                         r["seed"], *values, r["status"], r["error"] or ""])
    with atomic_output(paths["csv"], "the sweep table") as f:
        f.write(buffer.getvalue().encode("utf-8"))

    curves = _curves(records, names)
    write_sweep_json(paths["json"], {"format": JSON_FORMAT, "value_names": names,
                                     "units": {n: unit_of(n) for n in names}}, records, curves)
    with atomic_output(paths["png"], "the sweep figure") as f:
        _write_plot(f, curves, names, title=title, loglog=loglog)
    return paths


def write_sweep_json(path, head: Mapping[str, Any], records: Sequence[Mapping[str, Any]],
                     curves: Sequence[Mapping[str, Any]]) -> None:
    """Write a sweep's JSON document atomically: the keys of `head`, then ``summary`` (``total``,
    ``ok``, ``failed`` of `records`), ``points`` (`records`) and ``curves``; indented by one,
    no NaN."""
    document = {**head,
                "summary": {"total": len(records), "ok": sum(r["status"] == "ok" for r in records),
                            "failed": sum(r["status"] != "ok" for r in records)},
                "points": list(records), "curves": list(curves)}
    with atomic_output(path, "the sweep results") as f:
        f.write((json.dumps(document, indent=1, allow_nan=False) + "\n").encode("utf-8"))


def _words(name: str) -> str:
    """A value name in words: its title, else the name without its unit suffix."""
    if name in GAIN_TITLES:
        return GAIN_TITLES[name]
    for suffix, _ in _SUFFIX_UNITS:
        if name.endswith(suffix):
            name = name[: -len(suffix)]
            break
    return name.replace("_", " ")


def sweep_figure(curves: Sequence[Mapping[str, Any]], names: Sequence[str], *, title: str | None = None,
                 loglog: bool = True, xlabel: str = "road excitation frequency [Hz]", logx: bool = True):
    """The sweep's figure: one panel per value that some curve has a number for.

    A value with no number at any point of any curve (a model without a control mass has no
    control-mass travel) gets no panel; a curve that is zero at every point cannot show on a log
    axis, so its legend entry says so; the axes are titled in words with their units; ticks are
    plain numbers (``0.5``, ``2``, ``10``), not powers of ten.

    Parameters
    ----------
    curves : sequence of mapping
        The JSON document's ``curves`` (``label``, ``frequency_hz``, ``values``).
    names : sequence of str
        The value names, in panel order.
    title : str, optional
        The figure's title.
    loglog : bool
        Log gain axes (the frequency axis: `logx`).
    xlabel : str, optional
        The frequency axis's title (the rig's torque sweep: the measured crank frequency).
    logx : bool, optional
        A logarithmic frequency axis (default); False: linear (the rig's torque sweep spans less
        than an octave, where a log axis would carry a single tick).

    Returns
    -------
    matplotlib.figure.Figure
    """
    # lazily: matplotlib costs about a second at start-up and draws only this figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter, NullFormatter

    def numbers(curve, name):
        values = curve["values"].get(name, [])
        return np.array([np.nan if v is None else v for v in values], dtype=float)

    shown = [n for n in names if any(np.isfinite(numbers(c, n)).any() for c in curves)]
    fig = Figure(figsize=(7.0, 2.6 * max(1, len(shown)) + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(max(1, len(shown)), 1, sharex=True, squeeze=False)[:, 0]
    plain = FuncFormatter(lambda value, _: f"{value:g}")
    if not shown:
        axes[0].text(0.5, 0.5, "no computed points", ha="center", va="center", transform=axes[0].transAxes)
    for ax, name in zip(axes, shown):
        unit = unit_of(name)
        for curve in curves:
            f = np.asarray(curve["frequency_hz"], dtype=float)
            g = numbers(curve, name)
            label = curve["label"]
            finite = g[np.isfinite(g)]
            if loglog and finite.size and not (finite > 0).any():
                label += " (zero at every point: not drawn on the log axis)"
            if loglog:
                g[g <= 0] = np.nan
            ax.plot(f, g, marker="o", markersize=3, linewidth=1.2, label=label)
        if logx:
            ax.set_xscale("log")
        if loglog:
            ax.set_yscale("log")
        words = _words(name)
        ax.set_title(words, fontsize=10)
        ax.set_ylabel(f"{words} gain [{unit}]" if name in GAIN_UNITS else f"{words} [{unit}]", fontsize=9)
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_formatter(plain)
            axis.set_minor_formatter(NullFormatter())
        ax.grid(True, which="both", linewidth=0.3)
        if curves:
            ax.legend(fontsize=8)
    axes[-1].set_xlabel(xlabel)
    if title:
        fig.suptitle(title)
    return fig


def _write_plot(path, curves: Sequence[Mapping[str, Any]], names: Sequence[str], *,
                title: str | None, loglog: bool) -> None:
    sweep_figure(curves, names, title=title, loglog=loglog).savefig(
        path, format="png", dpi=110, metadata={"Software": None})


def load_sweep_json(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Read the result records of a sweep JSON written by :func:`write_sweep_outputs`.

    Parameters
    ----------
    path : path-like
        ``STEM.json``.

    Returns
    -------
    list of dict
        Result records, sorted; pass several files' records together to
        :func:`write_sweep_outputs` to compare cases in one figure.
    """
    document = json.loads(Path(path).read_text(encoding="utf-8"))
    if not isinstance(document, dict) or document.get("format") != JSON_FORMAT:
        raise ValueError(f"{path}: not a {JSON_FORMAT} file")
    return _sorted_records(document["points"])


# -- benchmark ------------------------------------------------------------------------------------

def benchmark_sweep_scaling(point_function: PointFunction, n_points: int = 40, *, case: str = "benchmark",
                            frequencies_hz: Sequence[float] | None = None, amplitude_m: float = 0.01,
                            cycles: int = 20, base_seed: int = 0, out_dir: str | os.PathLike | None = None,
                            one_worker_cluster: bool = False, start_repeats: int = 2,
                            progress: bool = False) -> dict[str, Any]:
    """Wall time of one sweep on 1 worker (serial) and on 2 workers (LocalCluster), and the speed-up.

    Each run starts from an empty cache. The 2-worker time includes starting and stopping the
    LocalCluster (what a user waits for); the start-up alone is measured separately.

    Parameters
    ----------
    point_function : callable
        The point function (picklable; see :func:`run_sweep`).
    n_points : int, optional
        Points in the sweep (default 40).
    case : str, optional
        Case name of the points.
    frequencies_hz : sequence of float, optional
        The frequencies (default ``n_points`` log-spaced from 0.5 to 20 Hz).
    amplitude_m : float, optional
        Road amplitude in m.
    cycles : int, optional
        Cycles per point.
    base_seed : int, optional
        Base seed.
    out_dir : path-like, optional
        Where to put the caches (default a temporary directory, removed afterwards).
    one_worker_cluster : bool, optional
        Also time a 1-worker LocalCluster (the Dask overhead at equal parallelism).
    start_repeats : int, optional
        Times the bare cluster start-up is measured (best taken; default 2, >= 1).
    progress : bool, optional
        Show progress bars.

    Returns
    -------
    dict
        ``n_points``, ``serial_s``, ``two_workers_s``, ``speedup`` (serial_s / two_workers_s),
        ``cluster_start_s`` (a 2-worker LocalCluster from nothing to ready, with client; best
        of ``start_repeats``), ``cluster_stop_s`` (likewise), ``speedup_excluding_start``
        (serial_s / (two_workers_s - start - stop)), ``one_worker_cluster_s`` (or None),
        ``serial_cpu_s`` (CPU seconds of the serial run), ``two_workers_cpu_s`` (of the 2-worker
        run: this process, with the scheduler, and the worker processes, start to exit, which
        have ended by then), ``two_workers_parent_cpu_s`` (this process's part),
        ``cpu_speedup_bound`` (``2 serial_cpu_s / two_workers_cpu_s``: the most two cores can
        make of that CPU; it barely moves with other work on the machine, unlike the wall
        times), ``results_match`` (serial and parallel results identical), ``failed`` (failed points
        over all runs), ``cpu_count``,
        ``load_average_before`` / ``load_average_after`` (1-minute load average: other work on
        the machine makes the figures meaningless when it exceeds about 0.5).
    """
    from distributed import Client  # lazily: dask, only for this benchmark

    if isinstance(n_points, bool) or not isinstance(n_points, int) or n_points < 1:
        raise ValueError(f"n_points must be an integer >= 1, got {n_points!r}")
    if isinstance(start_repeats, bool) or not isinstance(start_repeats, int) or start_repeats < 1:
        raise ValueError(f"start_repeats must be an integer >= 1, got {start_repeats!r}")
    if frequencies_hz is None:
        frequencies_hz = parse_frequency_spec(f"0.5:20:{n_points}:log") if n_points > 1 else [1.0]
    frequencies_hz = [float(f) for f in frequencies_hz]
    if len(frequencies_hz) != n_points:
        raise ValueError(f"frequencies_hz holds {len(frequencies_hz)} values, n_points is {n_points}")
    points = make_points([case], frequencies_hz, amplitude_m=amplitude_m, cycles=cycles, base_seed=base_seed)

    with tempfile.TemporaryDirectory(prefix="rig-sweep-bench-") as tmp:
        root = Path(out_dir) if out_dir is not None else Path(tmp)
        root.mkdir(parents=True, exist_ok=True)
        cache = "bench-cache.jsonl"
        for sub in ("serial", "two", "one"):
            (root / sub / cache).unlink(missing_ok=True)

        load_before = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
        starts, stops = [], []
        for _ in range(start_repeats):  # the first start also pays one-off costs (imports, caches)
            t0 = time.perf_counter()
            with start_local_cluster(2) as cluster, Client(cluster, set_as_default=False) as client:
                client.wait_for_workers(2)
                t1 = time.perf_counter()
            starts.append(t1 - t0)
            stops.append(time.perf_counter() - t1)

        c3 = _cpu_times()
        t3 = time.perf_counter()
        serial = run_sweep(points, point_function, out_dir=root / "serial", workers=1,
                           progress=progress, cache_name=cache)
        t4 = time.perf_counter()
        c4 = _cpu_times()
        two = run_sweep(points, point_function, out_dir=root / "two", workers=2,
                        progress=progress, cache_name=cache)
        t5 = time.perf_counter()
        c5 = _cpu_times()
        one_s = None
        if one_worker_cluster:
            with start_local_cluster(1) as cluster1:
                t6 = time.perf_counter()
                run_sweep(points, point_function, out_dir=root / "one", scheduler=cluster1.scheduler_address,
                          progress=progress, cache_name=cache)
                one_s = time.perf_counter() - t6
    serial_s, two_s = t4 - t3, t5 - t4
    serial_cpu_s = (c4[0] - c3[0]) + (c4[1] - c3[1])
    parent_cpu_s, workers_cpu_s = c5[0] - c4[0], c5[1] - c4[1]
    load_after = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    start_s, stop_s = min(starts), min(stops)
    return {
        "n_points": n_points,
        "serial_s": serial_s,
        "two_workers_s": two_s,
        "speedup": serial_s / two_s,
        "cluster_start_s": start_s,
        "cluster_stop_s": stop_s,
        "speedup_excluding_start": serial_s / max(two_s - start_s - stop_s, 1e-9),
        "one_worker_cluster_s": one_s,
        "serial_cpu_s": serial_cpu_s,
        "two_workers_cpu_s": parent_cpu_s + workers_cpu_s,
        "two_workers_parent_cpu_s": parent_cpu_s,
        "cpu_speedup_bound": 2.0 * serial_cpu_s / max(parent_cpu_s + workers_cpu_s, 1e-9),
        "results_match": list(serial) == list(two),
        "failed": serial.summary.failed + two.summary.failed,
        "cpu_count": os.cpu_count(),
        "load_average_before": load_before,
        "load_average_after": load_after,
    }


def _cpu_times() -> tuple[float, float]:
    """CPU seconds (user + system) of this process (``time.process_time``, finer than the
    clock ticks of ``os.times``) and of its ended, waited-for children (``os.times``)."""
    t = os.times()
    return time.process_time(), t.children_user + t.children_system


__all__ = [
    "CACHE_FILENAME", "GAIN_NAMES", "GAIN_UNITS", "JSON_FORMAT", "LOCAL_CLUSTER_CONFIG", "POINT_COLUMNS",
    "SweepPoint", "SweepResults", "SweepSummary",
    "benchmark_sweep_scaling", "derive_seed", "evaluate_point", "run_batch",
    "load_sweep_json", "make_points", "parse_frequency_spec", "read_cache", "run_sweep",
    "start_local_cluster", "unit_of", "value_names", "write_sweep_json", "write_sweep_outputs",
]
