"""Fit of the simulated rig's ``fitted`` parameters to Table 4-1 of the dissertation.

Runs the plant directly (no CAN, no DAQ noise or quantization) through the same experiments as
``rig reproduce table-4-1``: the phases come from :func:`rig.run.experiments.make_experiment` with
the ``tests`` section of :func:`rig.config.load_config` (torque, phase durations, drop height),
the motor command follows each phase's setpoint at the control rate with the configured torque
limit, the fixed case locks the strut at the mean strut position measured over the second half
of the ``settle`` phase (as :class:`controllers.fixed.FixedController` does), and the gains use
the analysis' windows and definitions (:mod:`rig.analysis.rig_tests`): sine = the whole crank revolutions
inside ``excite`` (:func:`rig.analysis.rig_tests.crank_cycle_boundaries`), drop = release to settled
(:func:`drop_window_s`, a mirror of the analysis' drop window), rms with each signal's window
mean removed, CBA = body, TDA = wheel - road. Only the parameters marked ``fitted`` in
``sim_backend/rig_params.yaml`` are varied, inside their bounds.

    python -m rig.fit              # fit from the file's values, print, do not write
    python -m rig.fit --write      # ... and write the fitted values back into the YAML
    python -m rig.fit --evaluate   # only evaluate the current values
"""

from __future__ import annotations

import argparse
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from rig.analysis.rig_tests import (DROP_SETTLED_FRACTION, crank_cycle_boundaries, rms_gain,
                          window_samples)
from rig.config import load_config
from rig.run.experiments import Experiment, make_experiment
from rig.studies.published import TABLE_4_1
from sim_backend.params import RIG_PARAMS_PATH, fitted_bounds, load_rig_params
from sim_backend.plant import RigPlant

CASES = ("fixed", "passive")
TESTS = ("sine", "drop")


@dataclass(frozen=True)
class Record:
    """The samples of one simulated run (one per plant step, like the DAQ's 5 kHz).

    Attributes
    ----------
    time_s : numpy.ndarray
        Sample times, s since the run's start (the time after each plant step).
    body_mps2, wheel_mps2, road_mps2 : numpy.ndarray
        Accelerometer truths (no gravity), m/s^2.
    crank_angle_rad : numpy.ndarray
        Crank angle, rad, wrapped.
    phases : dict
        ``{phase name: (start_s, end_s)}`` of the experiment.
    window_s : tuple of float
        The analysis window ``(start_s, end_s)``.
    sample_rate_hz : float
        Sample rate, Hz.
    lock_position_m : float or None
        The fixed case's lock position, m.
    """

    time_s: np.ndarray
    body_mps2: np.ndarray
    wheel_mps2: np.ndarray
    road_mps2: np.ndarray
    crank_angle_rad: np.ndarray
    phases: dict
    window_s: tuple[float, float]
    sample_rate_hz: float
    lock_position_m: float | None = None

    def mask(self) -> np.ndarray:
        """Samples of the window (:func:`rig.analysis.rig_tests.window_samples`, half-open)."""
        return window_samples(self.time_s, self.window_s[0], self.window_s[1], self.sample_rate_hz)

    def gains(self) -> dict[str, float]:
        """CBA and TDA rms gains over the window (equation 4-83)."""
        m = self.mask()
        road = self.road_mps2[m]
        return {"CBA": rms_gain(self.body_mps2[m], road),
                "TDA": rms_gain(self.wheel_mps2[m] - road, road)}

    def crank_frequency_hz(self) -> float | None:
        """Mean crank frequency over the window (whole revolutions), Hz; None for a drop."""
        if "excite" not in self.phases:
            return None
        b = crank_cycle_boundaries(self.time_s, self.crank_angle_rad, *self.phases["excite"])
        return (b.size - 1) / (b[-1] - b[0])


def _dominant_period_s(t: np.ndarray, x: np.ndarray) -> float:
    # mirror of rig.analysis.rig_tests._dominant_period_s: period of the largest spectral peak (Hann, no DC)
    n = x.size
    if n < 8:
        return float("nan")
    dt = float(np.median(np.diff(t)))
    spectrum = np.abs(np.fft.rfft((x - x.mean()) * np.hanning(n)))
    freqs = np.fft.rfftfreq(n, dt)
    spectrum[0] = 0.0
    k = int(np.argmax(spectrum))
    return 1.0 / freqs[k] if freqs[k] > 0 else float("nan")


def drop_window_s(time_s: np.ndarray, body: np.ndarray, release_s: float, record_end_s: float,
                  settled_fraction: float = DROP_SETTLED_FRACTION) -> tuple[float, float]:
    """The drop test's window from in-memory arrays, s.

    A mirror of ``rig.analysis.rig_tests._drop_window`` (which reads a run log, not arrays): from the
    release to the last time the envelope ``|body - median(body before release)|`` exceeds
    `settled_fraction` of its peak after the release, plus one period of the largest spectral
    peak of the body between those times, capped at the end of the record.
    ``tests/sim_backend/test_plant.py`` checks it against the analysis' own function.

    Parameters
    ----------
    time_s, body : numpy.ndarray
        Sample times, s, and body acceleration (any unit).
    release_s, record_end_s : float
        Release time and end of the ``record`` phase, s.
    settled_fraction : float
        Envelope threshold, fraction of its peak.

    Returns
    -------
    tuple of float
        ``(start_s, end_s)``.
    """
    t = np.asarray(time_s, dtype=float)
    body = np.asarray(body, dtype=float)
    cap_s = min(float(t[-1]), record_end_s)
    after = (t >= release_s) & (t <= cap_s)
    before = t < release_s
    baseline = float(np.median(body[before])) if np.any(before) else 0.0
    ta, envelope = t[after], np.abs(body[after] - baseline)
    peak = float(envelope.max())
    last_exceed_s = float(ta[np.flatnonzero(envelope > settled_fraction * peak)[-1]])
    response = ta <= last_exceed_s
    period_s = _dominant_period_s(ta[response], body[after][response])
    if not np.isfinite(period_s):
        period_s = 0.0
    return float(release_s), float(min(last_exceed_s + period_s, cap_s))


def run_on_plant(plant: RigPlant, experiment: Experiment, case: str, control_rate_hz: float = 1000.0,
                 max_torque_nm: float = 3.0) -> Record:
    """Run an experiment on the plant alone, as the engine runs it on the simulated rig.

    Parameters
    ----------
    plant : RigPlant
        The plant; it is reset to its start state first.
    experiment : rig.run.experiments.Experiment
        The phases (:func:`rig.run.experiments.make_experiment`).
    case : {'fixed', 'passive'}
        Fixed: the strut released during ``settle``, then locked at the mean strut position
        over the second half of ``settle`` (the measured passive equilibrium). Passive:
        released throughout.
    control_rate_hz : float
        Rate at which commands change (the engine's control loop), Hz.
    max_torque_nm : float
        The engine's software limit on the torque command, N m.

    Returns
    -------
    Record
        Every plant sample of the run and the analysis window.

    Raises
    ------
    ValueError
        For an unknown case.
    RuntimeError
        If a sine run holds no whole crank revolution in ``excite``.
    """
    if case not in CASES:
        raise ValueError(f"case must be one of {CASES}, got {case!r}")
    plant.reset_to_equilibrium()
    rate = plant.integration_rate_hz
    dt = 1.0 / rate
    per_tick = max(1, int(round(rate / control_rate_hz)))
    n_total = sum(int(round(p.duration_s * control_rate_hz)) for p in experiment.phases) * per_tick
    t = np.empty(n_total)
    body = np.empty(n_total)
    wheel = np.empty(n_total)
    road = np.empty(n_total)
    angle = np.empty(n_total)
    settle_s = experiment.phase_start_s("lock")
    lock_sum, lock_n, lock_m = 0.0, 0, None
    phases: dict[str, tuple[float, float]] = {}
    step = plant.step
    i = 0
    tick = 0
    for phase in experiment.phases:
        ticks = int(round(phase.duration_s * control_rate_hz))
        start_s = tick / control_rate_hz
        phases[phase.name] = (start_s, start_s + ticks / control_rate_hz)
        if phase.fixture == "lift":
            plant.hold_lifted(float(phase.fixture_params["height_m"]))
        elif phase.fixture == "release":
            plant.release()
        for k in range(ticks):
            now_s = tick / control_rate_hz
            if case == "fixed":
                if lock_m is None and now_s < settle_s:
                    if now_s >= 0.5 * settle_s:
                        lock_sum += plant.strut_position_m
                        lock_n += 1
                elif lock_m is None:
                    lock_m = lock_sum / lock_n
                    plant.set_strut_lock(lock_m)
            if phase.motor.mode == "torque":
                torque = phase.motor.torque_at(k / control_rate_hz, phase.duration_s)
                plant.set_crank_hold(False)
                plant.set_motor_torque(max(-max_torque_nm, min(max_torque_nm, torque)))
            else:
                plant.set_motor_torque(0.0)
                plant.set_crank_hold(True)
            for _ in range(per_tick):
                step(dt)
                body[i] = plant.body_accel_mps2
                wheel[i] = plant.wheel_accel_mps2
                road[i] = plant.road_accel_mps2
                angle[i] = plant.crank_angle_rad
                i += 1
                t[i - 1] = i * dt
            tick += 1
    if experiment.test == "sine":
        b = crank_cycle_boundaries(t, angle, *phases["excite"])
        if b.size < 2:
            raise RuntimeError(f"the crank made no whole revolution in the excite phase "
                               f"({experiment.parameters.get('torque_nm')} N m)")
        window = (float(b[0]), float(b[-1]))
    else:
        window = drop_window_s(t, body, phases["release"][0], phases["record"][1])
    return Record(t, body, wheel, road, angle, phases, window, rate, lock_m)


def evaluate(overrides: Mapping[str, float] | None = None, tests: Mapping | None = None,
             config_path: str | Path | None = None, detail: bool = False):
    """The eight Table 4-1 cells simulated with the given parameter overrides.

    Parameters
    ----------
    overrides : mapping, optional
        Rig parameter overrides ``{name: SI value}`` on top of the config's ``sim.plant``.
    tests : mapping, optional
        Overrides of the config's ``tests`` section (e.g. ``{"sine": {"duration_s": 5.0}}``).
    config_path : path, optional
        A user config file (as ``rig ... --config``).
    detail : bool
        Also return the records.

    Returns
    -------
    dict
        ``{(test, signal, case): rms gain}`` with test in {'sine', 'drop'}, signal in
        {'CBA', 'TDA'}, case in {'fixed', 'passive'}; with `detail`, ``(cells, records)``
        where records is ``{(test, case): Record}``.
    """
    config = load_config(config_path, {"tests": dict(tests)} if tests else None)
    params = load_rig_params({**config.sim.plant, **(overrides or {})})
    out: dict[tuple[str, str, str], float] = {}
    records = {}
    plant = RigPlant(params)
    for test in TESTS:
        experiment = make_experiment(test, config.tests)
        for case in CASES:
            rec = run_on_plant(plant, experiment, case, config.control.rate_hz,
                               config.devices.road_motor.max_torque_nm)
            records[(test, case)] = rec
            for signal, gain in rec.gains().items():
                out[(test, signal, case)] = gain
    return (out, records) if detail else out


def table_rows(sim: Mapping[tuple[str, str, str], float]) -> list[tuple[str, str, str, float, float, float]]:
    """Rows (test, signal, case, simulated, published, relative difference) in table order."""
    rows = []
    for key, pub in TABLE_4_1.items():
        rows.append((*key, sim[key], pub, sim[key] / pub - 1.0))
    return rows


def _residuals(sim: Mapping[tuple[str, str, str], float]) -> np.ndarray:
    res = [math.log(sim[k] / v) for k, v in TABLE_4_1.items()]
    # the direction of Table 4-1: passive below fixed by at least half the published margin
    # (the published values themselves pay no penalty: drop TDA's margin is only 0.8 %)
    for test in ("sine", "drop"):
        for signal in ("CBA", "TDA"):
            ratio = sim[(test, signal, "passive")] / sim[(test, signal, "fixed")]
            published = TABLE_4_1[(test, signal, "passive")] / TABLE_4_1[(test, signal, "fixed")]
            res.append(5.0 * max(0.0, ratio - (1.0 - 0.5 * (1.0 - published))))
    return np.asarray(res)


def fit_table_4_1(names: Sequence[str] | None = None, max_evaluations: int = 150,
                  start: Mapping[str, float] | None = None, verbose: bool = True):
    """Fit the ``fitted`` parameters to Table 4-1 within their bounds.

    Parameters
    ----------
    names : sequence of str, optional
        Parameters to vary (default: every parameter marked ``fitted``).
    max_evaluations : int
        Budget of plant evaluations (each one: the four experiments).
    start : mapping, optional
        Starting values (default: the file's values).
    verbose : bool
        Print each improvement.

    Returns
    -------
    (dict, dict)
        Best parameter values ``{name: SI value}`` and their simulated cells.

    Notes
    -----
    Minimises the sum of squares of log(sim / published) over the eight cells plus a penalty
    where passive is not at least 2 % below fixed, with scipy's bounded Powell in normalised
    (log-scaled) coordinates. The rms gains are not smooth in the parameters (contact events,
    the crank's revolution count), which is why a derivative-free method is used.
    """
    from scipy.optimize import minimize

    bounds = fitted_bounds()
    names = list(names or bounds)
    base = load_rig_params()
    x0_si = {n: float((start or {}).get(n, getattr(base, n))) for n in names}
    lo = np.array([math.log(bounds[n][0]) for n in names])
    hi = np.array([math.log(bounds[n][1]) for n in names])
    best: dict = {"cost": math.inf, "values": dict(x0_si), "sim": None, "n": 0}

    def to_si(z):
        return {n: float(math.exp(lo[i] + (hi[i] - lo[i]) * min(1.0, max(0.0, z[i]))))
                for i, n in enumerate(names)}

    def cost(z):
        values = to_si(z)
        sim = evaluate(values)
        c = float(np.sum(_residuals(sim) ** 2))
        best["n"] += 1
        if c < best["cost"]:
            best.update(cost=c, values=values, sim=sim)
            if verbose:
                worst = max(abs(r[5]) for r in table_rows(sim))
                cells = " ".join(f"{100 * r[5]:+.0f}" for r in table_rows(sim))
                print(f"[{best['n']}] cost {c:.4f} worst {100 * worst:.1f} % cells {cells}",
                      flush=True)
                print("    " + " ".join(f"{n}={v:.4g}" for n, v in values.items()), flush=True)
        return c

    z0 = np.array([(math.log(x0_si[n]) - lo[i]) / (hi[i] - lo[i]) for i, n in enumerate(names)])
    minimize(cost, z0, method="Powell", bounds=[(0.0, 1.0)] * len(names),
             options={"maxfev": max_evaluations, "xtol": 1e-3, "ftol": 1e-4})
    return best["values"], best["sim"]


def write_values(values: Mapping[str, float], path: Path = RIG_PARAMS_PATH) -> None:
    """Rewrite the ``value:`` lines of the given parameters in the YAML file, keeping the rest."""
    text = path.read_text(encoding="utf-8")
    for name, value in values.items():
        pattern = re.compile(rf"(^{re.escape(name)}:\n  value: )([^\n]*)", re.M)
        text, count = pattern.subn(lambda m: m.group(1) + repr(float(value)), text)
        if count != 1:
            raise KeyError(f"{name}: not found once in {path}")
    path.write_text(text, encoding="utf-8")


def margins(sim: Mapping[tuple[str, str, str], float]) -> dict[tuple[str, str], float]:
    """Direction margins ``1 - passive / fixed`` per (test, signal); > 0 means passive below fixed."""
    return {(t, s): 1.0 - sim[(t, s, "passive")] / sim[(t, s, "fixed")]
            for t in TESTS for s in ("CBA", "TDA")}


def print_table(sim: Mapping[tuple[str, str, str], float], records: Mapping | None = None) -> None:
    """Print simulated vs published Table 4-1 cells and the direction margins."""
    print(f"{'test':5} {'signal':6} {'case':8} {'sim':>7} {'paper':>7} {'diff':>7}")
    for test, signal, case, s, p, rel in table_rows(sim):
        print(f"{test:5} {signal:6} {case:8} {s:7.4f} {p:7.4f} {100 * rel:+6.1f}%")
    for (test, signal), m in margins(sim).items():
        pub = 1.0 - TABLE_4_1[(test, signal, "passive")] / TABLE_4_1[(test, signal, "fixed")]
        print(f"{test} {signal}: passive {'<' if m > 0 else '>='} fixed, margin {100 * m:+.1f} % "
              f"(published {100 * pub:+.1f} %)")
    for (test, case), rec in (records or {}).items():
        f = rec.crank_frequency_hz()
        w0, w1 = rec.window_s
        extra = f", crank {f:.3f} Hz" if f else ""
        print(f"{test} {case}: window {w0:.3f}-{w1:.3f} s{extra}")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rig.fit", description=__doc__.splitlines()[0])
    ap.add_argument("--evaluate", action="store_true", help="only evaluate the current values")
    ap.add_argument("--write", action="store_true", help="write fitted values into the YAML")
    ap.add_argument("--max-evaluations", type=int, default=150)
    ap.add_argument("--only", nargs="*", help="fit only these fitted parameters")
    args = ap.parse_args(argv)
    if args.evaluate:
        sim, records = evaluate(detail=True)
        print_table(sim, records)
        return 0
    values, sim = fit_table_4_1(args.only, args.max_evaluations)
    for n, v in values.items():
        print(f"{n} = {v:.6g}")
    print_table(sim)
    if args.write:
        write_values(values)
        print(f"wrote {len(values)} values to {RIG_PARAMS_PATH}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
