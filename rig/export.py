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
from rig.runlog import RunLog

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


def export_run(path: str | os.PathLike, fmt: str, out_path: str | os.PathLike) -> Path:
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
        The file to write (overwritten).

    Returns
    -------
    pathlib.Path
        `out_path`.

    Raises
    ------
    RunLogError
        If the log cannot be read, or the output cannot be written.
    ValueError
        If `fmt` is unknown.
    """
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"unknown export format {fmt!r} (expected one of {', '.join(EXPORT_FORMATS)})")
    out_path = Path(out_path)
    with RunLog.open(path) as log:
        columns = export_columns(log)
        try:
            if fmt == "csv":
                _write_csv(columns, out_path)
            else:
                _write_mat(columns, log, out_path)
        except OSError as e:
            raise RunLogError(f"{out_path}: cannot write the export: {e.strerror or e}") from e
    return out_path


def _write_csv(columns: dict[str, np.ndarray], out_path: Path) -> None:
    names = list(columns)
    table = np.column_stack([columns[n] for n in names]) if columns["time_s"].size else np.empty((0, len(names)))
    fmts = ["%.9f"] + ["%.17g"] * (len(names) - 1)
    with open(out_path, "w", newline="") as f:
        f.write(",".join(names) + "\n")
        np.savetxt(f, table, fmt=fmts, delimiter=",")


def _write_mat(columns: dict[str, np.ndarray], log: RunLog, out_path: Path) -> None:
    from scipy.io import savemat

    variables: dict[str, object] = {_mat_name(k): np.asarray(v, dtype=float) for k, v in columns.items()}
    variables["run"] = {_mat_name(k): str(v) for k, v in log.metadata.items()}
    variables["config_yaml"] = log.config_yaml
    savemat(out_path, variables, oned_as="column", do_compression=True)
