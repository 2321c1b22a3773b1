"""``rig reproduce``: published results rerun on the simulated rig, printed beside the source.

``table-4-1``: the four experiments of the dissertation's Table 4-1 (sinusoidal and drop test,
each in the fixed and the passive case), analysed like any run log, printed with the published
rms gains and the relative difference of each cell.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from rig.published import TABLE_4_1

TABLE_4_1_RUNS = (("sine", "fixed"), ("sine", "passive"), ("drop", "fixed"), ("drop", "passive"))


def reproduce(args) -> int:
    """Run the target, print the comparison; the exit code is 0 when every run completed."""
    from rig.analysis import analyze_run
    from rig.cli import Progress, _config_from_args
    from rig.runner import run_experiment
    from rig.tables import render_comparison

    from rig.errors import RigConfigError

    args.test = None
    config = _config_from_args(args)
    if config.backend != "sim":
        raise RigConfigError(f"reproduce runs on the simulated rig (backend: sim), not on {config.backend!r}")
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    out_dir = Path(args.out_dir) if args.out_dir else Path("runs") / f"table-4-1-{stamp}"
    results, simulated_s, wall_s = [], 0.0, 0.0
    for test, case in TABLE_4_1_RUNS:
        progress = Progress(f"table-4-1 {test} {case}")
        try:
            report = run_experiment(config, test, case, out_dir / f"{test}-{case}.mcap", progress=progress)
        finally:
            progress.done()
        simulated_s += report.outcome.simulated_s
        wall_s += report.outcome.wall_s
        print(f"{report.path}: {report.outcome.simulated_s:.1f} s simulated in "
              f"{report.outcome.wall_s:.1f} s", file=sys.stderr)
        results.append(analyze_run(report.path))
    if args.format == "json":
        doc = json.loads(render_comparison(results, TABLE_4_1, "json"))
        doc["directions"] = directions(results)
        doc["simulated_s"], doc["wall_s"] = simulated_s, wall_s
        doc["speed_ratio"] = simulated_s / wall_s if wall_s > 0 else None
        print(json.dumps(doc, indent=2))
        return 0
    print(render_comparison(results, TABLE_4_1, args.format).rstrip("\n"))
    if args.format == "text":
        print()
        for line in direction_lines(results):
            print(line)
        print(f"\n{simulated_s:.1f} s simulated in {wall_s:.1f} s wall: "
              f"{simulated_s / wall_s:.1f}x real time; logs in {out_dir}/")
    return 0


def directions(results) -> list[dict]:
    """Per test and signal: the passive gain's change against fixed, measured and published.

    Keys: ``test``, ``signal``, ``passive_vs_fixed`` and ``published_passive_vs_fixed``
    (relative change, passive / fixed - 1) and ``passive_below_fixed`` (bool).
    """
    gains = {}
    for r in results:
        gains[(r.test, "CBA", r.case)] = r.cba_gain
        gains[(r.test, "TDA", r.case)] = r.tda_gain
    out = []
    for test in ("drop", "sine"):
        for signal in ("CBA", "TDA"):
            fixed, passive = gains.get((test, signal, "fixed")), gains.get((test, signal, "passive"))
            if fixed is None or passive is None:
                continue
            change = passive / fixed - 1.0
            published = TABLE_4_1[(test, signal, "passive")] / TABLE_4_1[(test, signal, "fixed")] - 1.0
            out.append({"test": test, "signal": signal, "passive_vs_fixed": change,
                        "published_passive_vs_fixed": published, "passive_below_fixed": change < 0})
    return out


def direction_lines(results) -> list[str]:
    """:func:`directions` as lines of text."""
    labels = {"drop": "Drop", "sine": "Sinusoidal"}
    return [f"{labels[d['test']]} {d['signal']}: passive below fixed? "
            f"{'yes' if d['passive_below_fixed'] else 'NO'} "
            f"(passive {100 * d['passive_vs_fixed']:+.1f} % vs fixed; "
            f"published {100 * d['published_passive_vs_fixed']:+.1f} %)" for d in directions(results)]
