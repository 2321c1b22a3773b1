"""``rig analyze`` and ``rig export``: what is read from run logs (``rig recover`` is
:func:`rig.log.recover.add_recover_parser`)."""

from __future__ import annotations

import json
import sys

from rig.analysis.logs import run_completion
from rig.analysis.report import write_report
from rig.analysis.rig_tests import analyze_run
from rig.analysis.road_tests import analyze_road_run, render_road_table
from rig.analysis.spectra import render_spectra, run_spectra
from rig.analysis.tables import render_runs, render_table
from rig.cli.args import EXIT_OK
from rig.errors import RigConfigError, RunLogError
from rig.files import atomic_output, check_output_path
from rig.log.export import export_run
from rig.log.reader import RunLog
from rig.run.experiments import ROAD_TESTS


def cmd_analyze(args) -> int:
    """``rig analyze RUN.mcap ... [--include-incomplete]``: one table of rig tests, or one of
    road tests. An incomplete run (:func:`rig.analysis.logs.run_completion`) is left out of the
    table, with a note on stderr and, in json, an entry of ``left_out``, unless
    ``--include-incomplete``; when that leaves no run at all it is an error (exit 2)."""
    tests, included, left_out = [], [], []
    for path in args.runs:
        with RunLog.open(path) as log:
            test = log.metadata.get("test", "")
            tests.append(test)
            complete, stop_reason = run_completion(log)
            if complete or args.include_incomplete:
                included.append(path)
            else:
                left_out.append({"file": str(log.path), "test": test, "case": log.metadata.get("case", ""),
                                 "complete": False, "stop_reason": stop_reason})
    road = [t in ROAD_TESTS for t in tests]
    if any(road) and not all(road):
        raise RigConfigError("rig analyze takes rig tests (sine, drop) or road tests (bump, hump, "
                             "road_sine), not both in one table")
    if left_out and not included:
        first = left_out[0]
        more = f" (and {len(left_out) - 1} more incomplete run(s))" if len(left_out) > 1 else ""
        raise RunLogError(f"{first['file']}: the run is incomplete ({first['stop_reason']}){more}: no complete "
                          "run is left for the table; --include-incomplete analyses what it recorded")
    for run in left_out:
        print(f"rig: note: {run['file']} left out of the table: the run is incomplete ({run['stop_reason']}); "
              "--include-incomplete includes it", file=sys.stderr)
    if all(road):
        results = [analyze_road_run(path) for path in included]
        table = render_road_table(results, args.format)
        extra = ""
    else:
        results = [analyze_run(path) for path in included]
        table = render_table(results, args.format)
        extra = render_runs(results, args.format) if args.format in ("text", "markdown") else ""
    if args.format == "json":
        document = json.loads(table)
        document["left_out"] = left_out
        table = json.dumps(document, indent=2, allow_nan=False) + "\n"
    print(table, end="" if table.endswith("\n") else "\n")
    if extra:
        print()
        print(extra, end="")
    return EXIT_OK


def cmd_export(args) -> int:
    """``rig export RUN.mcap --format csv|mat --out FILE [--force]``."""
    out = export_run(args.run, args.format, args.out, force=args.force)
    print(out if out is not None else args.out)
    return EXIT_OK


def add_analyze_parser(sub) -> None:
    """Add ``rig analyze``."""
    analyze = sub.add_parser("analyze", help="rms-gain table of rig runs (Table 4-1 layout), or the "
                             "variance gains of road-test runs (bump, hump, road_sine, random_road)")
    analyze.add_argument("runs", nargs="+", metavar="RUN.mcap")
    analyze.add_argument("--format", choices=("text", "markdown", "csv", "json"), default="text")
    analyze.add_argument("--include-incomplete", action="store_true",
                         help="put runs that did not run to their planned end (stopped by the supervisor, "
                         "interrupted, recovered) into the table too; without it they are left out, "
                         "with a note on stderr")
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


def write_text_output(text: str, out, what: str, force: bool) -> None:
    """Print `text`, or write it to `out` (a new path, or an existing regular file with
    `force`: :func:`rig.files.atomic_output`) and print the path."""
    if out is None:
        print(text, end="")
        return
    with atomic_output(out, what, overwrite=force) as f:
        f.write(text.encode())
    print(out)


def cmd_spectra(args) -> int:
    """``rig spectra RUN.mcap [--format csv|json] [--nperseg N] [--out FILE] [--force]``."""
    if args.out is not None:
        check_output_path(args.out, "the spectra", overwrite=args.force)  # before the analysis
    if args.nperseg is not None and args.nperseg < 16:
        raise RigConfigError(f"--nperseg must be at least 16 samples, got {args.nperseg}")
    text = render_spectra(run_spectra(args.run, args.nperseg), args.format)
    write_text_output(text, args.out, "the spectra", args.force)
    return EXIT_OK


def add_spectra_parser(sub) -> None:
    """Add ``rig spectra``."""
    spectra = sub.add_parser("spectra", help="Welch PSDs of a run's accelerometers and the transmissibility "
                             "body/road and wheel/road (H1) with its coherence, over the analysis window")
    spectra.add_argument("run", metavar="RUN.mcap")
    spectra.add_argument("--format", choices=("csv", "json"), default="csv")
    spectra.add_argument("--nperseg", type=int, default=None, metavar="N",
                         help="samples per Welch segment (default: the largest power of two leaving "
                         "at least 7 half-overlapping segments in the window, at most 32768)")
    spectra.add_argument("--out", default=None, metavar="FILE",
                         help="write to FILE (a new path, or an existing regular file with --force) "
                         "instead of stdout")
    spectra.add_argument("--force", action="store_true", help="replace an existing --out file")
    spectra.set_defaults(func=cmd_spectra)


def cmd_report(args) -> int:
    """``rig report RUN.mcap [RUN.mcap ...] --out report.html [--force] [--nperseg N]``."""
    if args.nperseg is not None and args.nperseg < 16:
        raise RigConfigError(f"--nperseg must be at least 16 samples, got {args.nperseg}")
    print(write_report(args.runs, args.out, force=args.force, nperseg=args.nperseg))
    return EXIT_OK


def add_report_parser(sub) -> None:
    """Add ``rig report``."""
    report = sub.add_parser("report", help="one self-contained HTML page of runs: identity, time series with "
                            "phases and safety events, spectra, the rms-gain table, comfort figures")
    report.add_argument("runs", nargs="+", metavar="RUN.mcap")
    report.add_argument("--out", required=True, metavar="FILE",
                        help="the HTML file to write: a new path, or an existing regular file with --force")
    report.add_argument("--force", action="store_true", help="replace an existing --out file")
    report.add_argument("--nperseg", type=int, default=None, metavar="N",
                        help="samples per Welch segment of the spectra (default as rig spectra)")
    report.set_defaults(func=cmd_report)
