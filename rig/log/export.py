"""Export of a run's accelerometer time series to CSV or MATLAB (format: docs/run-log-format.md).

Columns (CSV) / variables (MAT), one row / element per DAQ sample at the full DAQ rate:
``time_s`` (s since the start of the run, the time base of ``window_s`` in the analysis), every
accelerometer channel of the log in log order (``body_accel_g``, ``wheel_accel_g``,
``road_accel_g`` on the rig, g), then ``tda_accel_g = wheel_accel_g - road_accel_g`` (g) when
both exist.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from rig.errors import RunLogError
from rig.files import atomic_output, check_output_path
from rig.log.reader import RunLog

EXPORT_FORMATS = ("csv", "mat")


def export_columns(log: RunLog) -> dict[str, np.ndarray]:
    """The exported columns of a run, in order.

    Parameters
    ----------
    log : RunLog
        An open run log.

    Returns
    -------
    dict of str to numpy.ndarray
        ``time_s`` (s), the accelerometer channels (g), and ``tda_accel_g`` (g) if the log has
        wheel and road channels.
    """
    accel = log.accel()
    columns: dict[str, np.ndarray] = {"time_s": accel.time_s}
    columns.update(accel.channels)
    if "wheel_accel_g" in accel.channels and "road_accel_g" in accel.channels:
        columns["tda_accel_g"] = accel.channels["wheel_accel_g"] - accel.channels["road_accel_g"]
    return columns


def _mat_name(key: str) -> str:
    name = re.sub(r"\W", "_", key)
    if not name or not name[0].isalpha():
        name = "m_" + name
    return name[:63]


def export_run(path: str | os.PathLike, fmt: str, out_path: str | os.PathLike, force: bool = False) -> Path:
    """Write a run's accelerometer time series to a CSV or MAT file.

    Parameters
    ----------
    path : str or os.PathLike
        The run log (MCAP).
    fmt : {"csv", "mat"}
        ``csv``: a header row with the column names, then one row per sample (``time_s`` with 9
        decimals, accelerations with 17 significant digits, so values read back exactly as
        float64). ``mat``: a MATLAB 5 file (``scipy.io.savemat``) with one column vector
        (N x 1, double) per column, a struct ``run`` of the run metadata (all strings) and the
        string ``config_yaml``.
    out_path : str or os.PathLike
        The file to write, exactly this name (no extension is added): a new path, or with
        `force` an existing regular file, replaced only once the export is complete: the data
        go to a temporary file in the same folder, renamed onto `out_path` at the end
        (``os.replace``), so a failed export leaves `out_path` as it was and no partial file.
        A device node (``/dev/stdout``, ``/dev/null``), a FIFO or a socket is refused.
    force : bool
        Replace an existing `out_path` (``rig export --force``); else it is refused.

    Returns
    -------
    pathlib.Path
        `out_path`.

    Raises
    ------
    RunLogError
        If the log cannot be read or is corrupt; if `out_path` is the run log itself (it is
        never overwritten), a directory, not a regular file, an existing file without `force`,
        or in a folder that does not exist; or if the output
        cannot be written (permission, disk full, ...). The message is one line naming the
        file(s).
    ValueError
        If `fmt` is unknown.
    """
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"unknown export format {fmt!r} (expected one of {', '.join(EXPORT_FORMATS)})")
    out_path = Path(out_path)
    _check_out_path(Path(path), out_path, force)
    with RunLog.open(path) as log:
        columns = export_columns(log)
        _write_replacing(fmt, columns, log, out_path, force)
    return out_path


def _cannot_write(out_path: Path, e: BaseException) -> RunLogError:
    reason = e.strerror if isinstance(e, OSError) and e.strerror else f"{type(e).__name__}: {e}"
    return RunLogError(" ".join(f"{out_path}: cannot write the export: {reason}".split()))


def _check_out_path(path: Path, out_path: Path, force: bool) -> None:
    """Refuse an output that is the run log, a directory, not a regular file, an existing file
    without `force`, or in no folder (before the log is read)."""
    try:
        if out_path.exists() and path.exists() and os.path.samefile(out_path, path):
            raise RunLogError(f"{out_path}: the export would overwrite the run log {path}; choose another output file")
        if out_path.is_dir():
            raise RunLogError(f"{out_path}: is a directory; give the export a file name")
        parent = out_path.parent
        if not parent.exists():
            raise RunLogError(f"{out_path}: cannot write the export: the folder {parent} does not exist")
        if not parent.is_dir():
            raise RunLogError(f"{out_path}: cannot write the export: {parent} is not a folder")
        check_output_path(out_path, "the export", overwrite=force)
    except OSError as e:  # e.g. a path component that cannot be searched
        raise _cannot_write(out_path, e) from e


def _write_replacing(fmt: str, columns: dict[str, np.ndarray], log: RunLog, out_path: Path, force: bool) -> None:
    """Write to a temporary file next to `out_path`, then rename it onto `out_path`."""
    try:
        with atomic_output(out_path, "the export", overwrite=force) as f:
            _write(fmt, columns, log, f)
    except (ValueError, TypeError) as e:  # scipy's savemat raises ValueError/TypeError too
        raise _cannot_write(out_path, e) from e


def _write(fmt: str, columns: dict[str, np.ndarray], log: RunLog, f) -> None:
    if fmt == "csv":
        _write_csv(columns, f)
    else:
        _write_mat(columns, log, f)


def _write_csv(columns: dict[str, np.ndarray], f) -> None:
    names = list(columns)
    table = np.column_stack([columns[n] for n in names]) if columns["time_s"].size else np.empty((0, len(names)))
    fmts = ["%.9f"] + ["%.17g"] * (len(names) - 1)
    f.write((",".join(names) + "\n").encode())
    np.savetxt(f, table, fmt=fmts, delimiter=",", encoding="utf-8")


def _write_mat(columns: dict[str, np.ndarray], log: RunLog, f) -> None:
    from scipy.io import savemat  # lazy: scipy is heavy and only the MAT export needs it (keeps `rig --help` fast)

    variables: dict[str, object] = {_mat_name(k): np.asarray(v, dtype=float) for k, v in columns.items()}
    variables["run"] = {_mat_name(k): str(v) for k, v in log.metadata.items()}
    variables["config_yaml"] = log.config_yaml
    savemat(f, variables, oned_as="column", do_compression=True)
