"""Table 4-1 from run results, and its comparison with the published values.

Layout of Table 4-1: one row per test and signal (Drop CBA, Drop TDA, Sinusoidal CBA,
Sinusoidal TDA; only the tests present), one column per case (``fixed``, ``passive``, then any
other case in order of appearance). Several runs of the same test and case (e.g. seeds) give
the mean of their gains in the cell; ``n_runs`` says how many.

Formats (every renderer returns a str):

- ``text``: aligned columns, gains with 4 decimals, ``-`` for an empty cell;
- ``markdown``: a GitHub table;
- ``csv``: Table 4-1's layout (wide), header ``test,signal,<case 1>,<case 2>,...`` with one row
  per test and signal in the order above (test ``drop``/``sine``, signal ``CBA``/``TDA``), the
  mean gain of each case in its column, full float precision, an empty field for an empty cell.
  The long form, header ``test,signal,case,gain,n_runs`` (one row per cell, with the run count),
  is ``render_table(results, "csv-long")``. The comparison's csv is long:
  ``test,signal,case,measured,published,rel_diff,n_runs``;
- ``json``: ``{"runs": [RunResult as dict, ...], "table": [{"test", "signal", "case", "gain",
  "n_runs"}, ...]}`` (comparison: ``"comparison"`` rows with ``measured``, ``published``,
  ``rel_diff``, ``n_runs``, plus ``"runs"``).

``rel_diff = (measured - published) / published``.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Iterable, Mapping, Sequence

from rig.analysis.rig_tests import RunResult

FORMATS = ("text", "markdown", "csv", "json")
TABLE_FORMATS = FORMATS + ("csv-long",)
"""Formats of :func:`render_table`: :data:`FORMATS` plus the long csv (one row per cell)."""
TEST_ORDER = ("drop", "sine")
TEST_LABELS = {"drop": "Drop", "sine": "Sinusoidal"}
SIGNALS = ("CBA", "TDA")
CASE_ORDER = ("fixed", "passive")

_TEST_ALIASES = {"drop": "drop", "sine": "sine", "sinusoidal": "sine", "sinus": "sine"}


def normalize_test(test: str) -> str:
    """``"sine"`` for sine/sinusoidal/Sinusoidal, ``"drop"`` for drop (other names lower-cased)."""
    return _TEST_ALIASES.get(test.strip().lower(), test.strip().lower())


def _gain(result: RunResult, signal: str) -> float:
    return result.cba_gain if signal == "CBA" else result.tda_gain


def _cases(results: Sequence[RunResult], extra: Iterable[str] = ()) -> list[str]:
    seen = [c for c in CASE_ORDER if any(r.case == c for r in results) or c in extra]
    for c in [r.case for r in results] + list(extra):
        if c not in seen:
            seen.append(c)
    return seen


def _tests(results: Sequence[RunResult], extra: Iterable[str] = ()) -> list[str]:
    present = {normalize_test(r.test) for r in results} | set(extra)
    return [t for t in TEST_ORDER if t in present] + sorted(present - set(TEST_ORDER))


def table_cells(results: Sequence[RunResult]) -> dict[tuple[str, str, str], tuple[float, int]]:
    """Mean gain and run count of every (test, signal, case) present.

    Parameters
    ----------
    results : sequence of RunResult
        The analysed runs.

    Returns
    -------
    dict
        ``{(test, signal, case): (mean gain, n_runs)}`` with test ``"sine"``/``"drop"`` and
        signal ``"CBA"``/``"TDA"``.
    """
    cells: dict[tuple[str, str, str], list[float]] = {}
    for r in results:
        for s in SIGNALS:
            cells.setdefault((normalize_test(r.test), s, r.case), []).append(_gain(r, s))
    return {k: (sum(v) / len(v), len(v)) for k, v in cells.items()}


def _fmt(value: float | None, digits: int = 4) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}"


def _fmt_pct(value: float | None) -> str:
    if value is None or math.isnan(value):
        return "-"
    return f"{value * 100:+.1f} %"


def aligned_table(header: list[str], rows: list[list[str]]) -> str:
    """Plain-text table: the first column left-aligned, the others right-aligned, a rule under
    the header (every text table of the CLI)."""
    widths = [max(len(x) for x in col) for col in zip(header, *rows)]
    def line(cells):
        return "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths))).rstrip()
    return "\n".join([line(header), line(["-" * w for w in widths]), *[line(r) for r in rows]]) + "\n"


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """Markdown table: the first column left-aligned, the others right-aligned."""
    out = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out) + "\n"


def csv_table(header: list[str], rows: list[list]) -> str:
    """CSV with a header row; None and NaN as empty cells, floats with ``repr``."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow(["" if v is None or (isinstance(v, float) and math.isnan(v)) else (repr(v) if isinstance(v, float) else v) for v in r])
    return buf.getvalue()


_aligned, _markdown, _csv = aligned_table, markdown_table, csv_table


def _json_num(v: float | None) -> float | None:
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v


def _runs_json(results: Sequence[RunResult]) -> list[dict]:
    return [{k: (_json_num(v) if isinstance(v, float) else v) for k, v in r.to_dict().items()} for r in results]


def _check_fmt(fmt: str, formats: Sequence[str] = FORMATS) -> None:
    if fmt not in formats:
        raise ValueError(f"unknown table format {fmt!r} (expected one of {', '.join(formats)})")


def render_table(results: Sequence[RunResult], fmt: str = "text") -> str:
    """Table 4-1 of measured rms gains.

    Parameters
    ----------
    results : sequence of RunResult
        The analysed runs.
    fmt : {"text", "markdown", "csv", "json", "csv-long"}
        Output format (see the module docstring): ``csv`` is wide like the text table
        (``test,signal,<cases...>``), ``csv-long`` one row per cell
        (``test,signal,case,gain,n_runs``).

    Returns
    -------
    str
        The rendered table.
    """
    _check_fmt(fmt, TABLE_FORMATS)
    cells = table_cells(results)
    tests, cases = _tests(results), _cases(results)
    keys = [(t, s) for t in tests for s in SIGNALS]
    if fmt == "csv":
        wide = [[t, s, *[cells[(t, s, c)][0] if (t, s, c) in cells else None for c in cases]] for t, s in keys]
        return _csv(["test", "signal", *cases], wide)
    if fmt in ("csv-long", "json"):
        long_rows = [(t, s, c, *cells[(t, s, c)]) for t, s in keys for c in cases if (t, s, c) in cells]
        if fmt == "csv-long":
            return _csv(["test", "signal", "case", "gain", "n_runs"], [list(r) for r in long_rows])
        table = [{"test": t, "signal": s, "case": c, "gain": _json_num(g), "n_runs": n} for t, s, c, g, n in long_rows]
        return json.dumps({"runs": _runs_json(results), "table": table}, indent=2) + "\n"
    header = ["Test", *cases]
    rows = []
    for t, s in keys:
        row = [f"{TEST_LABELS.get(t, t.capitalize())} {s}"]
        for c in cases:
            cell = cells.get((t, s, c))
            row.append(_fmt(cell[0]) if cell else "-")
        rows.append(row)
    return _aligned(header, rows) if fmt == "text" else _markdown(header, rows)


RUN_COLUMNS = ("File", "Test", "Case", "Cycles", "Complete", "Stop reason")
"""The columns of :func:`render_runs`."""


def render_runs(results: Sequence[RunResult], fmt: str = "text") -> str:
    """The runs behind a table, one row per run: how each ended and its cycle count.

    Parameters
    ----------
    results : sequence of RunResult
        The analysed runs.
    fmt : {"text", "markdown"}
        Output format.

    Returns
    -------
    str
        Columns :data:`RUN_COLUMNS`: the file's name, test, case, ``n_cycles`` (``-`` for a
        drop test), ``complete`` (``yes``/``no``) and ``stop_reason`` (``-`` when complete).
    """
    _check_fmt(fmt, ("text", "markdown"))
    rows = [[Path(r.file).name, r.test, r.case,
             "-" if r.n_cycles is None else str(r.n_cycles), "yes" if r.complete else "no",
             r.stop_reason or "-"] for r in results]
    return _aligned(list(RUN_COLUMNS), rows) if fmt == "text" else _markdown(list(RUN_COLUMNS), rows)


def comparison_rows(
    results: Sequence[RunResult], published: Mapping[tuple[str, str, str], float]
) -> list[dict]:
    """Measured against published gains, one row per (test, signal, case).

    Parameters
    ----------
    results : sequence of RunResult
        The analysed runs.
    published : mapping
        ``{(test, signal, case): gain}``, e.g. ``{("sine", "CBA", "fixed"): 0.6181}``; test
        may be written ``"sinusoidal"``, signal in any case.

    Returns
    -------
    list of dict
        Rows with ``test, signal, case, measured, published, rel_diff, n_runs`` in table order
        (rows only measured or only published have None in the missing fields).
    """
    pub = {(normalize_test(t), s.upper(), c): float(v) for (t, s, c), v in published.items()}
    cells = table_cells(results)
    tests = _tests(results, extra=[k[0] for k in pub])
    cases = _cases(results, extra=[k[2] for k in pub])
    rows = []
    for t in tests:
        for s in SIGNALS:
            for c in cases:
                m = cells.get((t, s, c))
                p = pub.get((t, s, c))
                if m is None and p is None:
                    continue
                measured = m[0] if m else None
                rel = (measured - p) / p if measured is not None and p not in (None, 0.0) else None
                rows.append({"test": t, "signal": s, "case": c, "measured": measured, "published": p,
                             "rel_diff": rel, "n_runs": m[1] if m else 0})
    return rows


def render_comparison(
    results: Sequence[RunResult], published: Mapping[tuple[str, str, str], float], fmt: str = "text"
) -> str:
    """Measured gains next to published ones with the relative difference of each cell.

    Parameters
    ----------
    results : sequence of RunResult
        The analysed runs.
    published : mapping
        ``{(test, signal, case): gain}`` (see :func:`comparison_rows`).
    fmt : {"text", "markdown", "csv", "json"}
        Output format.

    Returns
    -------
    str
        Columns test/signal, case, measured, published, rel. diff (text and markdown show the
        relative difference in percent; csv and json as a fraction).
    """
    _check_fmt(fmt)
    rows = comparison_rows(results, published)
    if fmt == "csv":
        cols = ["test", "signal", "case", "measured", "published", "rel_diff", "n_runs"]
        return _csv(cols, [[r[k] for k in cols] for r in rows])
    if fmt == "json":
        comp = [{k: (_json_num(v) if isinstance(v, float) else v) for k, v in r.items()} for r in rows]
        return json.dumps({"runs": _runs_json(results), "comparison": comp}, indent=2) + "\n"
    header = ["Test", "Case", "Measured", "Published", "Rel. diff"]
    body = [[f"{TEST_LABELS.get(r['test'], r['test'].capitalize())} {r['signal']}", r["case"], _fmt(r["measured"]),
             _fmt(r["published"]), _fmt_pct(r["rel_diff"])] for r in rows]
    return _aligned(header, body) if fmt == "text" else _markdown(header, body)
