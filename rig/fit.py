"""Fit of the simulated rig's ``fitted`` parameters to Table 4-1 of the dissertation.

Runs the plant directly (no CAN, no DAQ, no noise) through the two tests of section 4.2.4 in
the fixed and the passive case, computes the rms gains with the analysis' definitions
(``rig.analysis.rms_gain``: each signal's mean over the window removed, CBA = body,
TDA = wheel - road) and varies only the parameters marked ``fitted`` in
``sim_backend/rig_params.yaml``, inside their bounds.

    python -m rig.fit              # fit from the file's values, print, do not write
    python -m rig.fit --write      # ... and write the fitted values back into the YAML
    python -m rig.fit --evaluate   # only evaluate the current values

Test definitions (also the defaults of ``rig/default_config.yaml``'s ``tests`` section are
chosen to match):

- sine: start at the passive equilibrium; fixed case: lock the strut at the passive
  equilibrium position; enable the drive at a constant motor shaft torque
  (:data:`SINE_TORQUE_NM`), let the crank speed settle for :data:`SINE_RUNUP_S`, then record
  :data:`SINE_DURATION_S` and analyse the whole crank revolutions inside it.
- drop: crank held; lift the tire :data:`DROP_HEIGHT_M` above the road, hold until settled
  (:data:`DROP_LIFT_S`), release, analyse :data:`DROP_RECORD_S` from the release.
"""

from __future__ import annotations

import argparse
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from sim_backend.params import RIG_PARAMS_PATH, fitted_bounds, load_rig_params
from sim_backend.plant import RigPlant

try:
    from rig.analysis import rms_gain
except ImportError:  # pragma: no cover - the analysis module ships with the package
    def rms_gain(response, road):
        r = np.asarray(response, float) - np.mean(response)
        u = np.asarray(road, float) - np.mean(road)
        return float(np.sqrt(np.mean(r * r)) / np.sqrt(np.mean(u * u)))

G_MPS2 = 9.80665

# Table 4-1 (g; a ratio, the unit in the table is nominal): (test, signal, case) -> gain.
TABLE_4_1: dict[tuple[str, str, str], float] = {
    ("drop", "CBA", "fixed"): 0.6206, ("drop", "CBA", "passive"): 0.5864,
    ("drop", "TDA", "fixed"): 0.9759, ("drop", "TDA", "passive"): 0.9685,
    ("sine", "CBA", "fixed"): 0.6181, ("sine", "CBA", "passive"): 0.5240,
    ("sine", "TDA", "fixed"): 1.3152, ("sine", "TDA", "passive"): 1.0460,
}

SINE_TORQUE_NM = 0.6
SINE_RUNUP_S = 4.0
SINE_DURATION_S = 12.0
DROP_HEIGHT_M = 0.02
DROP_LIFT_S = 1.5
DROP_RECORD_S = 3.0
SETTLE_S = 0.5


@dataclass(frozen=True)
class Record:
    """Accelerations of one test window, m/s^2, sampled after every plant step."""

    body_mps2: np.ndarray
    wheel_mps2: np.ndarray
    road_mps2: np.ndarray
    crank_speed_rad_s: np.ndarray

    def gains(self) -> dict[str, float]:
        """CBA and TDA rms gains of the window (equation 4-83)."""
        return {"CBA": rms_gain(self.body_mps2, self.road_mps2),
                "TDA": rms_gain(self.wheel_mps2 - self.road_mps2, self.road_mps2)}


def _run(plant: RigPlant, duration_s: float, record: bool = False, crank: bool = False):
    dt = 1.0 / plant.integration_rate_hz
    n = int(round(duration_s * plant.integration_rate_hz))
    if not record:
        for _ in range(n):
            plant.step(dt)
        return None
    b = np.empty(n)
    w = np.empty(n)
    r = np.empty(n)
    om = np.empty(n)
    ph = np.empty(n)
    step = plant.step
    for i in range(n):
        step(dt)
        b[i] = plant.body_accel_mps2
        w[i] = plant.wheel_accel_mps2
        r[i] = plant.road_accel_mps2
        om[i] = plant.crank_speed_rad_s
        ph[i] = plant.crank_angle_rad
    return b, w, r, om, ph


def _prepare(plant: RigPlant, case: str) -> None:
    if case not in ("fixed", "passive"):
        raise ValueError(f"case must be 'fixed' or 'passive', got {case!r}")
    plant.reset_to_equilibrium()
    if case == "fixed":
        plant.set_strut_lock(plant.passive_equilibrium()["strut_position_m"])
    _run(plant, SETTLE_S)


def run_sine(plant: RigPlant, case: str, torque_nm: float = SINE_TORQUE_NM,
             runup_s: float = SINE_RUNUP_S, duration_s: float = SINE_DURATION_S) -> Record:
    """Sinusoidal test: constant motor torque, the whole crank revolutions of the window.

    Parameters
    ----------
    plant : RigPlant
        The plant (reset to equilibrium first).
    case : {'fixed', 'passive'}
        Strut locked at the passive equilibrium position, or released.
    torque_nm : float
        Constant motor shaft torque, N m.
    runup_s, duration_s : float
        Run-up before, and length of, the recorded window, s.

    Returns
    -------
    Record
        The window cut to whole crank revolutions (from the first to the last passage of the
        crank through its angle at the window's start).

    Raises
    ------
    RuntimeError
        If the crank does not complete a revolution in the window (torque too low).
    """
    _prepare(plant, case)
    plant.set_crank_hold(False)
    plant.set_motor_torque(torque_nm)
    _run(plant, runup_s)
    b, w, r, om, ph = _run(plant, duration_s, record=True)
    unwrapped = np.unwrap(ph)
    revs = np.floor((unwrapped - unwrapped[0]) / (2.0 * math.pi))
    whole = int(revs[-1])
    if whole < 1:
        raise RuntimeError(f"crank made no whole revolution in {duration_s} s at {torque_nm} N m")
    end = int(np.searchsorted(revs, whole))
    plant.set_motor_torque(0.0)
    return Record(b[:end], w[:end], r[:end], om[:end])


def run_drop(plant: RigPlant, case: str, height_m: float = DROP_HEIGHT_M,
             lift_s: float = DROP_LIFT_S, record_s: float = DROP_RECORD_S) -> Record:
    """Drop test: crank held, tire lifted ``height_m`` above the road, released.

    Returns
    -------
    Record
        From the release for ``record_s`` seconds.
    """
    _prepare(plant, case)
    plant.set_crank_hold(True)
    plant.hold_lifted(height_m)
    _run(plant, lift_s)
    plant.release()
    b, w, r, om, _ = _run(plant, record_s, record=True)
    return Record(b, w, r, om)


def evaluate(overrides: Mapping[str, float] | None = None, sine_torque_nm: float = SINE_TORQUE_NM,
             sine_duration_s: float = SINE_DURATION_S, drop_height_m: float = DROP_HEIGHT_M,
             drop_record_s: float = DROP_RECORD_S) -> dict[tuple[str, str, str], float]:
    """The eight Table 4-1 cells simulated with the given parameter overrides.

    Returns
    -------
    dict
        ``{(test, signal, case): rms gain}`` with test in {'sine', 'drop'}, signal in
        {'CBA', 'TDA'}, case in {'fixed', 'passive'}.
    """
    params = load_rig_params(overrides)
    out: dict[tuple[str, str, str], float] = {}
    for case in ("fixed", "passive"):
        plant = RigPlant(params)
        for test, rec in (("sine", run_sine(plant, case, sine_torque_nm, duration_s=sine_duration_s)),
                          ("drop", run_drop(plant, case, drop_height_m, record_s=drop_record_s))):
            for signal, gain in rec.gains().items():
                out[(test, signal, case)] = gain
    return out


def table_rows(sim: Mapping[tuple[str, str, str], float]) -> list[tuple[str, str, str, float, float, float]]:
    """Rows (test, signal, case, simulated, published, relative difference) in table order."""
    rows = []
    for key, pub in TABLE_4_1.items():
        rows.append((*key, sim[key], pub, sim[key] / pub - 1.0))
    return rows


def _residuals(sim: Mapping[tuple[str, str, str], float]) -> np.ndarray:
    res = [math.log(sim[k] / v) for k, v in TABLE_4_1.items()]
    # the direction of Table 4-1: passive below fixed, with a margin of 2 % of the gain
    for test in ("sine", "drop"):
        for signal in ("CBA", "TDA"):
            ratio = sim[(test, signal, "passive")] / sim[(test, signal, "fixed")]
            res.append(5.0 * max(0.0, ratio - 0.98))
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


def print_table(sim: Mapping[tuple[str, str, str], float]) -> None:
    """Print simulated vs published Table 4-1 cells."""
    print(f"{'test':5} {'signal':6} {'case':8} {'sim':>7} {'paper':>7} {'diff':>7}")
    for test, signal, case, s, p, rel in table_rows(sim):
        print(f"{test:5} {signal:6} {case:8} {s:7.4f} {p:7.4f} {100 * rel:+6.1f}%")
    for test in ("sine", "drop"):
        for signal in ("CBA", "TDA"):
            ok = sim[(test, signal, "passive")] < sim[(test, signal, "fixed")]
            print(f"{test} {signal}: passive {'<' if ok else '>='} fixed")


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m rig.fit", description=__doc__.splitlines()[0])
    ap.add_argument("--evaluate", action="store_true", help="only evaluate the current values")
    ap.add_argument("--write", action="store_true", help="write fitted values into the YAML")
    ap.add_argument("--max-evaluations", type=int, default=150)
    ap.add_argument("--only", nargs="*", help="fit only these fitted parameters")
    args = ap.parse_args(argv)
    if args.evaluate:
        print_table(evaluate())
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
