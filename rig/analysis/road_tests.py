"""Analysis of road tests on the simulated vehicle models (``bump``, ``hump``, ``road_sine``).

The full-scale tables of the dissertation (5-3, 5-5; section 2.5) report the response of the
car body, the suspension and the tire to a road profile. Suspension and tire deflection are not
measured on a car, so these figures come from the simulated plant's true state, which the
simulated backend records on ``/sim/truth`` (controllers never see it). The window is the
``record`` phase (bump, hump) or the ``excite`` phase (road_sine: whole cycles).

Variance gain, equations (4-84) and (5-3): ``G = sqrt( integral z^2 dt / integral r^2 dt )``
over the window, with ``r`` the road height and the deflections ``z`` taken from their static
value on the flat road just before the road profile starts (:data:`ROAD_START_PHASES`); for a sine road ``r = A sin(w t)`` over whole
cycles this is the approximate frequency response of the dissertation. Units: body
acceleration gain in 1/s^2 (m/s^2 per m of road), deflection gains dimensionless.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig.analysis.comfort import comfort_figures
from rig.analysis.logs import analysing, phase_window_s, run_completion
from rig.analysis.tables import aligned_table, csv_table, markdown_table
from rig.errors import RunLogError
from rig.log.topics import SAFETY_EVENT, SIM_TRUTH, STRUT_TRAVEL

#: The responses of a road test: key, ``/sim/truth`` field, unit of the signal.
RESPONSES = (
    ("body_accel", "body_accel_mps2", "m/s^2"),
    ("suspension_deflection", "suspension_deflection_m", "m"),
    ("tire_deflection", "tire_deflection_m", "m"),
)
TRUTH_FIELDS = ("body_accel_mps2", "suspension_deflection_m", "tire_deflection_m", "road_height_m",
                "strut_position_m")
ROAD_WINDOWS = {"bump": "record", "hump": "record", "road_sine": "excite", "random_road": "record"}
#: The phase at whose start the road profile starts: the deflections are taken from their value
#: there (the car at rest on the flat road, whatever the lock position or the MR dampers' force
#: at rest made its static state).
ROAD_START_PHASES = {"bump": "record", "hump": "record", "road_sine": "runup", "random_road": "runup"}


def json_ready(value):
    """``value`` with every non-finite float replaced by ``None`` (standard JSON has no NaN)."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    return value


def _integral(time_s: np.ndarray, y: np.ndarray) -> float:
    return float(np.trapezoid(y, time_s))


def variance_gain(time_s, response, road_m) -> float:
    """Variance gain of a response to the road over a window, equations (4-84) and (5-3).

    Parameters
    ----------
    time_s : array_like
        Sample times, s (increasing).
    response : array_like
        The response ``z`` at those times (m/s^2 for body acceleration, m for deflections).
    road_m : array_like
        The road height ``r`` at those times, m.

    Returns
    -------
    float
        ``sqrt( integral z^2 dt / integral r^2 dt )`` (trapezoid rule), in the unit of ``z``
        per m.

    Raises
    ------
    ValueError
        Shapes differ, fewer than two samples, non-finite values, or a flat road.
    """
    t = np.asarray(time_s, dtype=float)
    z = np.asarray(response, dtype=float)
    r = np.asarray(road_m, dtype=float)
    if not (t.shape == z.shape == r.shape) or t.ndim != 1 or t.size < 2:
        raise ValueError(f"variance_gain needs equal 1-D arrays of >= 2 samples, got {t.shape}, "
                         f"{z.shape}, {r.shape}")
    if not (np.all(np.isfinite(z)) and np.all(np.isfinite(r))):
        raise ValueError("variance_gain: NaN or infinite samples in the window")
    denominator = _integral(t, r * r)
    if not denominator > 0.0:
        raise ValueError("variance_gain: the road is flat over the window")
    return float(np.sqrt(_integral(t, z * z) / denominator))


@dataclass
class RoadResult:
    """The response of one road-test run.

    Attributes
    ----------
    file, test, case, model, force_elements : str
        The run and its set-up (from the log's metadata).
    seed : int or None
        The run's ``sim.seed``.
    window_s : list of float
        ``[start, end]`` of the analysed window, s.
    gains : dict of str to float
        Variance gain of each response of :data:`RESPONSES` (1/s^2, -, -).
    peak : dict of str to float
        Largest magnitude of each response over the window (m/s^2, m, m).
    rms : dict of str to float
        RMS of each response over the window (no mean removed).
    performance_index : float
        ``J = integral(zs''^2 + rho1^2 (zs - zu)^2 + rho2^2 (zu - zr)^2) dt`` with
        ``rho1 = rho2 = 1 s^-2`` over the window (equation 2-3), m^2/s^3.
    vertical_force_rms_n, vertical_force_peak_n : float
        The vertical force element's force (actuator or MR damper), N (0 without one: the
        strut reports a zero force).
    horizontal_force_rms_n, horizontal_force_peak_n : float
        The horizontal force element's force on the control mass, N.
    control_mass_travel_m : float
        Largest distance of the control mass from its position at the window's start, m.
    frequency_hz, amplitude_m : float or None
        The road sine's (road_sine tests).
    extra : dict
        A law's own figures.
    complete : bool
        Whether the run ran to its planned end (:func:`rig.analysis.logs.run_completion`).
    stop_reason : str or None
        Why it did not; None when complete.
    n_cycles : int or None
        Whole road cycles in the window (road_sine); None for bump and hump.
    iso2631_wk_rms_m_s2, vdv_m_s1_75, crest_factor : float
        ISO 2631-1 comfort figures of the body acceleration over the window
        (:mod:`rig.analysis.comfort`): Wk-weighted rms, m/s^2; vibration dose value, m/s^1.75;
        crest factor, dimensionless.
    """

    file: str
    test: str
    case: str
    model: str
    force_elements: str
    seed: int | None
    window_s: list[float]
    gains: dict[str, float]
    peak: dict[str, float]
    rms: dict[str, float]
    performance_index: float
    vertical_force_rms_n: float = float("nan")
    vertical_force_peak_n: float = float("nan")
    horizontal_force_rms_n: float = float("nan")
    horizontal_force_peak_n: float = float("nan")
    control_mass_travel_m: float = float("nan")
    frequency_hz: float | None = None
    amplitude_m: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    complete: bool = True
    stop_reason: str | None = None
    n_cycles: int | None = None
    iso2631_wk_rms_m_s2: float = float("nan")
    vdv_m_s1_75: float = float("nan")
    crest_factor: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        """The result as a JSON-ready dict (the attributes above)."""
        return asdict(self)


def _window(table: dict, start_s: float, end_s: float) -> np.ndarray:
    t = table["time_s"]
    return (t >= start_s - 1e-9) & (t <= end_s + 1e-9)


def _force_stats(values: np.ndarray) -> tuple[float, float]:
    values = values[np.isfinite(values)]
    if values.size == 0:
        return float("nan"), float("nan")
    return float(np.sqrt(np.mean(values * values))), float(np.max(np.abs(values)))


def analyze_road_run(path) -> RoadResult:
    """Analyse one road-test run log (:mod:`rig.analysis.road_tests`).

    Parameters
    ----------
    path : str or Path or RunLog
        A run log of a ``bump``, ``hump`` or ``road_sine`` test on a simulated vehicle model.

    Raises
    ------
    RunLogError
        Not a road test, no ``/sim/truth`` (not simulated), or the window is missing or empty.
    """
    with analysing(path) as log:
        meta = log.metadata
        test = meta.get("test", "")
        if test not in ROAD_WINDOWS:
            raise RunLogError(f"{log.path}: a {test or 'unknown'} test, not a road test "
                              f"({', '.join(ROAD_WINDOWS)})")
        log.preload([SAFETY_EVENT], tables={SIM_TRUTH: TRUTH_FIELDS,
                            STRUT_TRAVEL: ("vertical_force_n", "horizontal_force_n")})
        truth = log.topic_table(SIM_TRUTH, TRUTH_FIELDS)
        if truth["time_s"].size == 0:
            raise RunLogError(f"{log.path}: no /sim/truth records (road tests are analysed "
                              "on the simulated backend only)")
        # bump and hump: the record phase must be whole; road_sine: whole cycles of what is there
        start_s, end_s = phase_window_s(log, ROAD_WINDOWS[test], end_fallback_s=float(truth["time_s"][-1]),
                                        whole=test != "road_sine")
        parameters = json.loads(meta.get("experiment", "{}"))
        if test == "road_sine" and log.phase_span("excite")[1] is None:
            frequency_hz = float(parameters.get("frequency_hz", 0.0) or 0.0)
            cycles = math.floor((end_s - start_s) * frequency_hz + 1e-9) if frequency_hz > 0 else 0
            if cycles < 1:
                raise RunLogError(f"{log.path}: the log was cut {end_s - start_s:.3f} s into the "
                                  "excite phase, before one whole road cycle")
            end_s = start_s + cycles / frequency_hz  # a cut log: its whole cycles only
        inside = _window(truth, start_s, end_s)
        if inside.sum() < 2:
            raise RunLogError(f"{log.path}: the {ROAD_WINDOWS[test]} window has no samples")
        t = truth["time_s"][inside]
        road = truth["road_height_m"][inside]
        road_start = log.phase_span(ROAD_START_PHASES[test])
        at_rest = int(np.searchsorted(truth["time_s"], road_start[0] if road_start else start_s))
        at_rest = min(at_rest, truth["time_s"].size - 1)
        static = {name: (0.0 if name == "body_accel_mps2" else float(truth[name][at_rest]))
                  for _key, name, _unit in RESPONSES}
        gains, peak, rms = {}, {}, {}
        responses = {}
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # refused below, not warned about
            for key, name, _unit in RESPONSES:
                z = truth[name][inside] - static[name]
                responses[name] = z
                try:
                    gains[key] = variance_gain(t, z, road)
                except ValueError as err:  # a flat road, non-finite samples: the log's, not ours
                    raise RunLogError(f"{log.path}: {name}: {err}") from None
                peak[key] = float(np.max(np.abs(z)))
                rms[key] = float(np.sqrt(_integral(t, z * z) / (t[-1] - t[0])))
            j = _integral(t, responses["body_accel_mps2"] ** 2
                          + responses["suspension_deflection_m"] ** 2
                          + responses["tire_deflection_m"] ** 2)
        overflowed = [key for key in gains if not (math.isfinite(gains[key]) and math.isfinite(rms[key]))]
        if overflowed or not math.isfinite(j) or not t[-1] > t[0]:
            raise RunLogError(f"{log.path}: the {', '.join(overflowed) or 'window'} of the {ROAD_WINDOWS[test]} "
                              "window cannot be analysed (values beyond any measurement, or no time span)")
        travel = log.topic_table(STRUT_TRAVEL, ("vertical_force_n", "horizontal_force_n"))
        in_travel = _window(travel, start_s, end_s)
        v_rms, v_peak = _force_stats(travel["vertical_force_n"][in_travel])
        h_rms, h_peak = _force_stats(travel["horizontal_force_n"][in_travel])
        d = truth["strut_position_m"][inside]
        d = d[np.isfinite(d)]
        mass_travel = float(np.max(np.abs(d - d[0]))) if d.size else float("nan")
        sine = test == "road_sine"
        n_cycles = None
        if sine and float(parameters.get("frequency_hz", 0.0) or 0.0) > 0:
            n_cycles = int(math.floor((end_s - start_s) * float(parameters["frequency_hz"]) + 1e-6))
        complete, stop_reason = run_completion(log)
        comfort = _comfort(truth, inside)
        return RoadResult(
            file=str(log.path), test=test, case=meta.get("case", ""), model=meta.get("model", ""),
            force_elements=meta.get("force_elements", ""), seed=log.seed,
            window_s=[start_s, end_s], gains=gains, peak=peak, rms=rms, performance_index=j,
            vertical_force_rms_n=v_rms, vertical_force_peak_n=v_peak,
            horizontal_force_rms_n=h_rms, horizontal_force_peak_n=h_peak,
            control_mass_travel_m=mass_travel,
            frequency_hz=parameters.get("frequency_hz") if sine else None,
            amplitude_m=parameters.get("amplitude_m") if sine else None,
            complete=complete, stop_reason=stop_reason, n_cycles=n_cycles, **comfort,
        )


def _comfort(truth: dict, inside: np.ndarray) -> dict[str, float]:
    """The ISO 2631-1 figures of the body acceleration over the window (the weighting filter
    runs from the first record, the car at rest); nan when the record is not evenly sampled."""
    t = truth["time_s"]
    a = truth["body_accel_mps2"]
    step_s = np.diff(t)
    if t.size < 2 or not np.all(np.isfinite(a)) or not np.allclose(step_s, step_s[0], rtol=1e-6, atol=1e-9):
        return {"iso2631_wk_rms_m_s2": float("nan"), "vdv_m_s1_75": float("nan"), "crest_factor": float("nan")}
    return comfort_figures(a, 1.0 / float(step_s[0]), inside)


ROAD_COLUMNS = ("file", "test", "case", "model", "force_elements", "body_accel", "suspension_deflection",
                "tire_deflection", "performance_index", "vertical_force_rms_n", "horizontal_force_rms_n",
                "control_mass_travel_m", "frequency_hz", "complete", "stop_reason", "n_cycles",
                "iso2631_wk_rms_m_s2", "vdv_m_s1_75", "crest_factor")


def render_road_table(results, fmt: str = "text") -> str:
    """Road-test results as a table: one row per run, the columns of :data:`ROAD_COLUMNS`
    (variance gains in 1/s^2, m/m, m/m; J in m^2/s^3; forces in N; travel in m; ISO 2631-1
    Wk rms in m/s^2, VDV in m/s^1.75, crest factor).

    Parameters
    ----------
    results : sequence of RoadResult
    fmt : {"text", "markdown", "csv", "json"}
    """
    rows = []
    for r in results:
        d = r.to_dict()
        rows.append({**{k: d.get(k) for k in ROAD_COLUMNS if k in d}, **r.gains})
    if fmt == "json":
        return json.dumps(json_ready({"runs": [r.to_dict() for r in results]}), indent=2,
                          allow_nan=False) + "\n"
    if fmt == "csv":
        return csv_table(list(ROAD_COLUMNS), [[str(v).lower() if isinstance(v, bool) else v
                                               for v in (row.get(k) for k in ROAD_COLUMNS)] for row in rows])
    header = ["File", "Test", "Case", "Model", "CBA (1/s^2)", "SD (m/m)", "TD (m/m)", "J (m^2/s^3)",
              "F vert rms (N)", "F hor rms (N)", "mass travel (m)", "Cycles", "Complete", "Stop reason",
              "Wk rms (m/s^2)", "VDV (m/s^1.75)", "Crest"]

    def num(v, spec):
        return "-" if v is None or v != v else format(v, spec)

    body = [[Path(row["file"]).name, row["test"], row["case"], row["model"], num(row["body_accel"], ".4g"),
             num(row["suspension_deflection"], ".4g"), num(row["tire_deflection"], ".4g"),
             num(row["performance_index"], ".4g"), num(row["vertical_force_rms_n"], ".0f"),
             num(row["horizontal_force_rms_n"], ".0f"), num(row["control_mass_travel_m"], ".3f"),
             "-" if row["n_cycles"] is None else str(row["n_cycles"]), "yes" if row["complete"] else "no",
             row["stop_reason"] or "-", num(row["iso2631_wk_rms_m_s2"], ".4g"), num(row["vdv_m_s1_75"], ".4g"),
             num(row["crest_factor"], ".3g")]
            for row in rows]
    return (markdown_table if fmt == "markdown" else aligned_table)(header, body)
