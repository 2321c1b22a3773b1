"""Chapter 5's open choices as studies: the NES gains, the MR-NES gains and the bump length.

``rig reproduce nes-gains``: the hydraulic NES law (:class:`controllers.nes.NesController`)
over a grid of its gains ``k1``, ``k2``, ``bd`` (5-10) on Table 5-3's bump, beside the skyhook
column it is compared with. The criterion (section 5.2.4 names the three figures the NES is
judged by: ride comfort, the control mass's space, the actuator's force): the least car body
acceleration (variance gain, CBA) among the gains whose control mass travel is at most 7 cm
("about 7cm") and whose actuator force rms is at most the skyhook actuator's. The gains it
picks are the law's defaults (docs/vehicle-models.md section 12 has the grid's results); the
published "NES force about 60 % of skyhook's" is then a claim of ``rig reproduce table-5-3``,
checked, not built in.

``rig reproduce mr-nes-gains``: the MR-NES law (:class:`controllers.mr.MrNesController`, Table 5-5's
variable-stiffness case) over a grid of the two constants section 5.3.2 says tune it, ``k1`` and
``alpha1`` of (5-48), on Table 5-5's bump, beside the constant-stiffness MR skyhook column it is
compared with. The criterion (section 5.3.4 judges the law by ride comfort, the control mass's
space "less than 15cm", the comfort/travel trade-off: "the 12% degradation in suspension
deflection is not as much as the 30% improvement gained in the ride comfort, resulting in an
overall better performance", and the tire: "no significant reduction in the tire deflection ...
approximately equally road friendly"): the least CBA among the gains whose control mass travel
is below 15 cm, whose suspension deflection change (%) is at most the CBA improvement (%) and
whose tire deflection is within 5 % of the constant column's (the changes against that column). The vertical damper's ``bsky`` is the constant column's (the two
columns then differ by the stiffness only) and ``l0d`` the control mass's design position.

``rig reproduce bump-length``: the text gives the bump's height (10 cm), not its length. The
variable-stiffness passive (LES) and NES runs at 2, 4, 8 and 16 m, with the control mass's
largest excursion from its position at the road's start *with its sign* (+: away from the
wishbone pivot, d growing), so one sees where the travel's direction changes.

Both studies are full-scale runs through :func:`rig.studies.reproduce.run_vehicle_target`
(their run lists are in :data:`CHAPTER5_TARGETS`, merged into ``VEHICLE_TARGETS``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import numpy as np

from rig.analysis.road_tests import json_ready
from rig.analysis.tables import aligned_table, csv_table, markdown_table
from rig.log.reader import RunLog
from rig.log.topics import SIM_TRUTH

#: The NES grid: ``k1`` (N/m), ``k2`` (N), ``bd`` (N s/m) of (5-10); ``alpha`` fixed at 20 1/m.
NES_GRID_K1_N_PER_M = (5000.0, 15000.0, 25000.0)
NES_GRID_K2_N = (0.0, 250.0, 1000.0)
NES_GRID_BD_N_S_PER_M = (0.0, 750.0, 1500.0)
NES_GRID_ALPHA_PER_M = 20.0

#: The criterion's bounds: control mass travel ("about 7cm", section 5.2.4), m; the actuator
#: force rms as a fraction of the skyhook actuator's.
MAX_CONTROL_MASS_TRAVEL_M = 0.07
MAX_FORCE_RATIO = 1.0

#: The MR-NES grid: ``k1`` (N) and ``alpha1`` (1/m) of (5-48).
MR_NES_GRID_K1_N = (100.0, 250.0, 1000.0, 4000.0)
MR_NES_GRID_ALPHA1_PER_M = (10.0, 30.0, 60.0)

#: The MR-NES criterion's bound on the control mass travel, m ("less than 15cm", section 5.3.4).
MAX_MR_CONTROL_MASS_TRAVEL_M = 0.15

#: ... and on the tire deflection's change against the constant column, 1 ("approximately equally
#: road friendly", read with the 5 % of ``rig reproduce table-5-5``'s claim).
MAX_MR_TIRE_CHANGE = 0.05

#: The constant-stiffness column every MR-NES run is compared with (Table 5-5's ``constant``).
MR_CONSTANT_COLUMN = "constant"

#: That column's override: the control mass locked "at a fixed position corresponding to the
#: equilibrium position of the control mass for the variable stiffness system" (section 5.3.4):
#: ``mr-skyhook`` measures the released car's rest position while it settles, then locks there
#: (0.457703 m: the MR dampers' rest force moves it 2.1 mm off 0.4556 m). Table 5-5 uses it too.
MR_CONSTANT_LOCK_AT_REST = (("controllers", {"mr-skyhook": {"lock_at_rest": 1.0}}),)

#: The bump lengths of the sensitivity study, m (the text gives none; the default is 4 m).
BUMP_LENGTHS_M = (2.0, 4.0, 8.0, 16.0)

#: The skyhook column every NES run is compared with (Table 5-3's constant-stiffness active case).
SKYHOOK_COLUMN = "skyhook"


@dataclass(frozen=True)
class NesGains:
    """One point of the NES grid: ``k1`` (N/m), ``k2`` (N), ``bd`` (N s/m), ``alpha`` (1/m)."""

    linear_stiffness_n_per_m: float
    nonlinear_force_n: float
    damping_n_s_per_m: float
    nonlinear_rate_per_m: float = NES_GRID_ALPHA_PER_M

    @property
    def column(self) -> str:
        """A file-name-safe column name, e.g. ``nes-k1_15000-k2_250-bd_750``."""
        return (f"nes-k1_{self.linear_stiffness_n_per_m:g}-k2_{self.nonlinear_force_n:g}"
                f"-bd_{self.damping_n_s_per_m:g}")

    def parameters(self) -> dict[str, float]:
        """The law's parameters (``controllers.nes``)."""
        return {"linear_stiffness_n_per_m": self.linear_stiffness_n_per_m,
                "nonlinear_force_n": self.nonlinear_force_n,
                "damping_n_s_per_m": self.damping_n_s_per_m,
                "nonlinear_rate_per_m": self.nonlinear_rate_per_m}


@dataclass(frozen=True)
class MrNesGains:
    """One point of the MR-NES grid: ``k1`` (N) and ``alpha1`` (1/m) of (5-48)."""

    nes_force_n: float
    nes_rate_per_m: float

    @property
    def column(self) -> str:
        """A file-name-safe column name, e.g. ``mr-nes-k1_1000-a1_30``."""
        return f"mr-nes-k1_{self.nes_force_n:g}-a1_{self.nes_rate_per_m:g}"

    def parameters(self) -> dict[str, float]:
        """The law's parameters (``controllers.mr``)."""
        return {"nes_force_n": self.nes_force_n, "nes_rate_per_m": self.nes_rate_per_m}


def mr_nes_grid() -> list[MrNesGains]:
    """Every point of the MR-NES grid, ``k1`` slowest."""
    return [MrNesGains(k1, a1) for k1 in MR_NES_GRID_K1_N for a1 in MR_NES_GRID_ALPHA1_PER_M]


def nes_grid() -> list[NesGains]:
    """Every point of the NES grid, ``k1`` slowest."""
    return [NesGains(k1, k2, bd) for k1 in NES_GRID_K1_N_PER_M for k2 in NES_GRID_K2_N
            for bd in NES_GRID_BD_N_S_PER_M]


def nes_gain_runs(vehicle_run) -> tuple:
    """The runs of ``nes-gains``: the skyhook reference, then one NES run per grid point.

    ``vehicle_run`` is :class:`rig.studies.reproduce.VehicleRun` (passed in: that module
    imports this one)."""
    runs = [vehicle_run(SKYHOOK_COLUMN, "skyhook-active", "hydraulic_vertical")]
    for gains in nes_grid():
        runs.append(vehicle_run(gains.column, "nes", "hydraulic_horizontal",
                                (("controllers", {"nes": gains.parameters()}),)))
    return tuple(runs)


def mr_nes_gain_runs(vehicle_run) -> tuple:
    """The runs of ``mr-nes-gains``: Table 5-5's constant column (``mr-skyhook``, locked at the
    variable system's rest position), then one ``mr-nes`` run per grid point."""
    runs = [vehicle_run(MR_CONSTANT_COLUMN, "mr-skyhook", "mr", MR_CONSTANT_LOCK_AT_REST)]
    for gains in mr_nes_grid():
        runs.append(vehicle_run(gains.column, "mr-nes", "mr", (("controllers", {"mr-nes": gains.parameters()}),)))
    return tuple(runs)


def bump_length_runs(vehicle_run) -> tuple:
    """The runs of ``bump-length``: LES (``passive``) and NES at each of :data:`BUMP_LENGTHS_M`."""
    runs = []
    for length_m in BUMP_LENGTHS_M:
        overrides = (("tests", {"bump": {"length_m": length_m}}),)
        runs.append(vehicle_run(f"les-{length_m:g}m", "passive", "none", overrides))
        runs.append(vehicle_run(f"nes-{length_m:g}m", "nes", "hydraulic_horizontal", overrides))
    return tuple(runs)


def select_nes_gains(rows: list[dict], max_travel_m: float = MAX_CONTROL_MASS_TRAVEL_M,
                     max_force_ratio: float = MAX_FORCE_RATIO) -> dict | None:
    """The criterion: the row of least ``body_accel`` among those with ``travel_m`` at most
    ``max_travel_m`` and ``force_ratio`` at most ``max_force_ratio`` (None if none qualifies).

    Parameters
    ----------
    rows : list of dict
        Each with ``body_accel`` (1/s^2), ``travel_m`` (m) and ``force_ratio`` (NES actuator
        force rms / skyhook actuator force rms, 1); a non-finite value never qualifies.
    max_travel_m : float
        Largest control mass travel, m.
    max_force_ratio : float
        Largest force ratio, 1.
    """
    feasible = [r for r in rows
                if all(math.isfinite(r[k]) for k in ("body_accel", "travel_m", "force_ratio"))
                and r["travel_m"] <= max_travel_m and r["force_ratio"] <= max_force_ratio]
    return min(feasible, key=lambda r: r["body_accel"]) if feasible else None


def nes_gain_rows(results: dict) -> list[dict]:
    """One row per NES grid run: its gains, CBA, travel, actuator force rms and its ratio to the
    skyhook's, and whether it meets the criterion's bounds."""
    sky = results[SKYHOOK_COLUMN].vertical_force_rms_n
    rows = []
    for gains in nes_grid():
        r = results[gains.column]
        ratio = r.horizontal_force_rms_n / sky if sky > 0 else float("nan")
        rows.append({"column": gains.column, **gains.parameters(),
                     "body_accel": r.gains["body_accel"], "travel_m": r.control_mass_travel_m,
                     "force_rms_n": r.horizontal_force_rms_n, "force_ratio": ratio,
                     "feasible": bool(r.control_mass_travel_m <= MAX_CONTROL_MASS_TRAVEL_M
                                      and ratio <= MAX_FORCE_RATIO),
                     "complete": r.complete})
    return rows


def select_mr_nes_gains(rows: list[dict], max_travel_m: float = MAX_MR_CONTROL_MASS_TRAVEL_M,
                        max_tire_change: float = MAX_MR_TIRE_CHANGE) -> dict | None:
    """The MR-NES criterion: the row of least ``body_accel`` among those with ``travel_m`` below
    ``max_travel_m``, ``deflection_change`` at most ``-cba_change`` and ``|tire_change|`` at most
    ``max_tire_change`` (None if none qualifies).

    Parameters
    ----------
    rows : list of dict
        Each with ``body_accel`` (1/s^2), ``travel_m`` (m), ``cba_change``,
        ``deflection_change`` and ``tire_change`` (the variance gains' relative change against
        the constant column, 1: -0.30 is 30 % lower); a non-finite value never qualifies.
    max_travel_m : float
        The control mass travel must stay below this, m.
    max_tire_change : float
        The largest tire deflection change either way, 1.
    """
    keys = ("body_accel", "travel_m", "cba_change", "deflection_change", "tire_change")
    feasible = [r for r in rows if all(math.isfinite(r[k]) for k in keys)
                and r["travel_m"] < max_travel_m and r["deflection_change"] <= -r["cba_change"]
                and abs(r["tire_change"]) <= max_tire_change]
    return min(feasible, key=lambda r: r["body_accel"]) if feasible else None


def mr_nes_gain_rows(results: dict) -> list[dict]:
    """One row per MR-NES grid run: its gains, CBA, suspension and tire deflection gains and
    their changes against the constant column, control mass travel, the horizontal damper's
    force rms, and whether it meets the criterion's bounds."""
    constant = results[MR_CONSTANT_COLUMN].gains
    rows = []
    for gains in mr_nes_grid():
        r = results[gains.column]
        change = {key: r.gains[key] / constant[key] - 1 if constant[key] > 0 else float("nan")
                  for key in ("body_accel", "suspension_deflection", "tire_deflection")}
        row = {"column": gains.column, **gains.parameters(), "body_accel": r.gains["body_accel"],
               "suspension_deflection": r.gains["suspension_deflection"],
               "tire_deflection": r.gains["tire_deflection"], "cba_change": change["body_accel"],
               "deflection_change": change["suspension_deflection"],
               "tire_change": change["tire_deflection"], "travel_m": r.control_mass_travel_m,
               "force_rms_n": r.horizontal_force_rms_n, "complete": r.complete}
        row["feasible"] = select_mr_nes_gains([row]) is not None
        rows.append(row)
    return rows


def signed_excursion_m(path, start_s: float, end_s: float) -> float:
    """The control mass's largest excursion from its position at ``start_s``, with its sign
    (+: d grows), over ``[start_s, end_s]`` of the log's ``/sim/truth``, m."""
    with RunLog.open(path) as log:
        table = log.topic_table(SIM_TRUTH, ("strut_position_m",))
    keep = (table["time_s"] >= start_s) & (table["time_s"] <= end_s)
    d = table["strut_position_m"][keep]
    d = d[np.isfinite(d)]
    if d.size == 0:
        return float("nan")
    dev = d - d[0]
    return float(dev[int(np.argmax(np.abs(dev)))])


def bump_duration_s(path) -> float:
    """How long the wheel is on the bump of a bump run, ``length_m / speed_mps`` from the log's
    experiment metadata, s."""
    with RunLog.open(path) as log:
        parameters = json.loads(log.metadata.get("experiment", "{}"))
    return float(parameters["length_m"]) / float(parameters["speed_mps"])


def bump_length_rows(results: dict) -> list[dict]:
    """One row per bump length: LES and NES CBA (1/s^2) and the control mass's signed largest
    excursion (m) over the whole record (``*_excursion_m``) and while the wheel is on the bump
    (``*_on_bump_excursion_m``)."""
    rows = []
    for length_m in BUMP_LENGTHS_M:
        row = {"length_m": length_m}
        for law in ("les", "nes"):
            r = results[f"{law}-{length_m:g}m"]
            start_s, end_s = r.window_s
            row[f"{law}_body_accel"] = r.gains["body_accel"]
            row[f"{law}_excursion_m"] = signed_excursion_m(r.file, start_s, end_s)
            row[f"{law}_on_bump_excursion_m"] = signed_excursion_m(
                r.file, start_s, min(end_s, start_s + bump_duration_s(r.file)))
        rows.append(row)
    return rows


def record_text(results: dict) -> str:
    """The analysis window of the runs as text: ``"3 s"``, or ``"2.5-3 s"`` when the runs' windows
    differ (``window_s`` of each :class:`rig.analysis.road_tests.RoadResult`)."""
    spans_s = sorted({round(r.window_s[1] - r.window_s[0], 6) for r in results.values()})
    return f"{spans_s[0]:g} s" if len(spans_s) == 1 else f"{spans_s[0]:g}-{spans_s[-1]:g} s"


def sign_changes(rows: list[dict], key: str) -> list[tuple[float, float]]:
    """The pairs of neighbouring bump lengths between which ``key`` changes sign."""
    out = []
    for a, b in zip(rows, rows[1:]):
        if a[key] * b[key] < 0:
            out.append((a["length_m"], b["length_m"]))
    return out


def render_table(header, body, fmt: str) -> str:
    """A table as csv, markdown or aligned text (``fmt``: ``"csv"``, ``"markdown"``, anything else:
    text), ending in one newline."""
    if fmt == "csv":
        return csv_table(header, body)
    return (markdown_table if fmt == "markdown" else aligned_table)(header, body).rstrip("\n") + "\n"


def grid_table(header, rows: list[dict], chosen: dict | None, fmt: str, cells) -> str:
    """A gain study's table (:func:`render_table`): ``cells(row)`` per row, then the columns
    ``within bounds`` (``chosen``, ``yes`` or ``no`` from ``row["feasible"]``) and ``complete``."""
    body = [cells(r) + [("chosen" if r is chosen else "yes") if r["feasible"] else "no",
                        "yes" if r["complete"] else "no"] for r in rows]
    return render_table(list(header) + ["within bounds", "complete"], body, fmt)


def report(target: str, results: dict, fmt: str = "text") -> str:
    """The text (or markdown, csv, json) of a chapter 5 study from its runs' results."""
    if target == "nes-gains":
        rows = nes_gain_rows(results)
        chosen = select_nes_gains(rows)
        sky = results[SKYHOOK_COLUMN]
        if fmt == "json":
            return json.dumps(json_ready({
                "target": target, "criterion": {"max_travel_m": MAX_CONTROL_MASS_TRAVEL_M,
                                                "max_force_ratio": MAX_FORCE_RATIO},
                "skyhook": {"body_accel": sky.gains["body_accel"], "force_rms_n": sky.vertical_force_rms_n},
                "rows": rows, "chosen": chosen}), indent=2, allow_nan=False) + "\n"
        header = ["k1 (N/m)", "k2 (N)", "bd (N s/m)", "CBA (1/s^2)", "travel (cm)", "force rms (N)",
                  "force / skyhook"]
        text = grid_table(header, rows, chosen, fmt, lambda r: [
            f"{r['linear_stiffness_n_per_m']:g}", f"{r['nonlinear_force_n']:g}", f"{r['damping_n_s_per_m']:g}",
            f"{r['body_accel']:.2f}", f"{100 * r['travel_m']:.1f}", f"{r['force_rms_n']:.0f}",
            f"{100 * r['force_ratio']:.0f} %"])
        if fmt == "csv":
            return text
        text += (f"\nskyhook (constant-stiffness active): CBA {sky.gains['body_accel']:.2f}, actuator force rms "
                 f"{sky.vertical_force_rms_n:.0f} N\ncriterion: least CBA with control mass travel <= "
                 f"{100 * MAX_CONTROL_MASS_TRAVEL_M:g} cm and actuator force rms <= the skyhook's; alpha = "
                 f"{NES_GRID_ALPHA_PER_M:g} 1/m\n")
        if chosen is None:
            text += "chosen: none of the grid meets the bounds\n"
        else:
            text += (f"chosen: k1 {chosen['linear_stiffness_n_per_m']:g} N/m, k2 {chosen['nonlinear_force_n']:g} N, "
                     f"bd {chosen['damping_n_s_per_m']:g} N s/m: CBA {chosen['body_accel']:.2f}, travel "
                     f"{100 * chosen['travel_m']:.1f} cm, force {100 * chosen['force_ratio']:.0f} % of the skyhook's\n")
        return text
    if target == "mr-nes-gains":
        return mr_nes_report(results, fmt)
    if target == "bump-length":
        rows = bump_length_rows(results)
        keys = [f"{law}_{span}excursion_m" for law in ("les", "nes") for span in ("", "on_bump_")]
        changes = {key: sign_changes(rows, key) for key in keys}
        if fmt == "json":
            return json.dumps(json_ready({"target": target, "rows": rows, "sign_changes": changes}),
                              indent=2, allow_nan=False) + "\n"
        header = ["bump length (m)", "LES CBA (1/s^2)", "LES excursion (cm)", "LES on bump (cm)",
                  "NES CBA (1/s^2)", "NES excursion (cm)", "NES on bump (cm)"]
        body = [[f"{r['length_m']:g}"] + [
            f"{r[f'{law}_body_accel']:.2f}" if key == "cba" else f"{100 * r[f'{law}_{key}excursion_m']:+.2f}"
            for law in ("les", "nes") for key in ("cba", "", "on_bump_")] for r in rows]
        text = render_table(header, body, fmt)
        if fmt == "csv":
            return text
        text += ("\nexcursion: the control mass's largest move from its position at the bump's start "
                 f"(+ = d grows), over the {record_text(results)} record / while the wheel is on the bump "
                 "(length / speed)\n")
        for key, pairs in changes.items():
            where = ", ".join(f"between {a:g} and {b:g} m" for a, b in pairs) or "nowhere in the range"
            law, span = key[:3].upper(), "on the bump" if "on_bump" in key else "over the record"
            text += f"{law} {span}: the excursion changes sign {where}\n"
        return text
    raise ValueError(f"not a chapter 5 study: {target!r}")


def mr_nes_report(results: dict, fmt: str = "text") -> str:
    """The text (or markdown, csv, json) of ``rig reproduce mr-nes-gains`` from its runs' results."""
    rows = mr_nes_gain_rows(results)
    chosen = select_mr_nes_gains(rows)
    constant = results[MR_CONSTANT_COLUMN]
    reference = {"body_accel": constant.gains["body_accel"],
                 "suspension_deflection": constant.gains["suspension_deflection"],
                 "tire_deflection": constant.gains["tire_deflection"],
                 "force_rms_n": constant.vertical_force_rms_n, "complete": constant.complete}
    if fmt == "json":
        return json.dumps(json_ready({
            "target": "mr-nes-gains",
            "criterion": {"max_travel_m": MAX_MR_CONTROL_MASS_TRAVEL_M,
                          "deflection_change_at_most": "minus cba_change",
                          "max_abs_tire_change": MAX_MR_TIRE_CHANGE},
            "constant": reference, "rows": rows, "chosen": chosen}), indent=2, allow_nan=False) + "\n"
    header = ["k1 (N)", "alpha1 (1/m)", "CBA (1/s^2)", "CBA change", "deflection change", "tire change",
              "travel (cm)", "force rms (N)"]
    text = grid_table(header, rows, chosen, fmt, lambda r: [
        f"{r['nes_force_n']:g}", f"{r['nes_rate_per_m']:g}", f"{r['body_accel']:.2f}",
        f"{100 * r['cba_change']:+.1f} %", f"{100 * r['deflection_change']:+.1f} %",
        f"{100 * r['tire_change']:+.1f} %", f"{100 * r['travel_m']:.1f}", f"{r['force_rms_n']:.0f}"])
    if fmt == "csv":
        return text
    text += (f"\nconstant stiffness (mr-skyhook, locked at the variable system's rest position): CBA "
             f"{reference['body_accel']:.2f}, suspension deflection {reference['suspension_deflection']:.4f}, "
             f"tire deflection {reference['tire_deflection']:.4f}\n"
             f"criterion: least CBA with control mass travel < {100 * MAX_MR_CONTROL_MASS_TRAVEL_M:g} cm, the "
             "suspension deflection's rise at most the CBA's fall and the tire deflection within "
             f"{100 * MAX_MR_TIRE_CHANGE:g} % (changes against the constant column)\n")
    if chosen is None:
        text += "chosen: none of the grid meets the bounds\n"
    else:
        text += (f"chosen: k1 {chosen['nes_force_n']:g} N, alpha1 {chosen['nes_rate_per_m']:g} 1/m: CBA "
                 f"{chosen['body_accel']:.2f} ({100 * chosen['cba_change']:+.1f} %), suspension deflection "
                 f"{100 * chosen['deflection_change']:+.1f} %, tire deflection {100 * chosen['tire_change']:+.1f} %, "
                 f"travel {100 * chosen['travel_m']:.1f} cm\n")
    return text


#: The studies' names and what they need (``VEHICLE_TARGETS`` entries are built from these).
CHAPTER5_TARGETS = {"nes-gains": nes_gain_runs, "mr-nes-gains": mr_nes_gain_runs,
                    "bump-length": bump_length_runs}

#: The gains ``rig reproduce nes-gains`` chose (the criterion above, run once; the grid's
#: results are in docs/vehicle-models.md section 12): the defaults of the ``nes`` law.
NES_CHOSEN_GAINS = NesGains(5000.0, 1000.0, 750.0)

#: The gains ``rig reproduce mr-nes-gains`` chose (the criterion above, run once; the grid's
#: results are in docs/vehicle-models.md section 14): the defaults of the ``mr-nes`` law.
MR_NES_CHOSEN_GAINS = MrNesGains(250.0, 30.0)
