"""``rig analyze`` and ``rig export``: what is read from run logs (``rig recover`` is
:func:`rig.log.recover.add_recover_parser`)."""

from __future__ import annotations

from rig.analysis.rig_tests import analyze_run
from rig.analysis.road_tests import analyze_road_run, render_road_table
from rig.analysis.tables import render_table
from rig.cli.args import EXIT_OK
from rig.errors import RigConfigError
from rig.log.export import export_run
from rig.log.reader import RunLog
from rig.run.experiments import ROAD_TESTS


def cmd_analyze(args) -> int:
    """``rig analyze RUN.mcap ...``: one table of rig tests, or one of road tests."""
    tests = []
    for path in args.runs:
        with RunLog.open(path) as log:
            tests.append(log.metadata.get("test", ""))
    road = [t in ROAD_TESTS for t in tests]
    if any(road) and not all(road):
        raise RigConfigError("rig analyze takes rig tests (sine, drop) or road tests (bump, hump, "
                             "road_sine), not both in one table")
    if all(road):
        print(render_road_table([analyze_road_run(path) for path in args.runs], args.format), end="")
        return EXIT_OK
    results = [analyze_run(path) for path in args.runs]
    table = render_table(results, args.format)
    print(table, end="" if table.endswith("\n") else "\n")
    return EXIT_OK


def cmd_export(args) -> int:
    """``rig export RUN.mcap --format csv|mat --out FILE [--force]``."""
    out = export_run(args.run, args.format, args.out, force=args.force)
    print(out if out is not None else args.out)
    return EXIT_OK


def add_analyze_parser(sub) -> None:
    """Add ``rig analyze``."""
    analyze = sub.add_parser("analyze", help="rms-gain table of rig runs (Table 4-1 layout), or the "
                             "variance gains of road-test runs (bump, hump, road_sine)")
    analyze.add_argument("runs", nargs="+", metavar="RUN.mcap")
    analyze.add_argument("--format", choices=("text", "markdown", "csv", "json"), default="text")
    analyze.set_defaults(func=cmd_analyze)


def add_export_parser(sub) -> None:
    """Add ``rig export``."""
    export = sub.add_parser("export", help="write a run's time series as CSV or MATLAB .mat")
    export.add_argument("run", metavar="RUN.mcap")
    export.add_argument("--format", choices=("csv", "mat"), required=True)
    export.add_argument("--out", required=True, metavar="FILE",
                        help="the file to write: a new path, or an existing regular file with --force")
    export.add_argument("--force", action="store_true", help="replace an existing --out file")
    export.set_defaults(func=cmd_export)
