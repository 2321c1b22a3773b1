"""The one reader of the simulated backend's parameter files (``rig_params.yaml``,
``vehicle_params.yaml``): :class:`ParamFile`.

A parameter file maps each parameter name to ``value`` (SI), ``unit``, ``provenance`` and
``note`` (and ``bounds`` for ``fitted`` parameters). What the two files share is read here: the
layout check, the provenance of a name, the values with overrides and the finiteness check. What
differs stays with each parameter set (:mod:`sim_backend.params`,
:mod:`sim_backend.vehicle_params`): which signs a value may take, the cross-checks, the error
type of an unknown name.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Callable, Mapping

import yaml


def read_param_table(path: Path, field_names: tuple[str, ...],
                     provenances: tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """Read and check a parameter file of the ``rig_params.yaml`` layout.

    Each entry is a mapping with ``value`` (SI), ``unit``, ``provenance`` (one of
    `provenances`), ``note`` and, for ``fitted`` parameters, ``bounds`` holding the value.

    Parameters
    ----------
    path : Path
        The YAML file.
    field_names : tuple of str
        The names the file must define, no more, no fewer.
    provenances : tuple of str
        Allowed provenance labels.

    Returns
    -------
    dict
        ``{name: entry}`` as read.

    Raises
    ------
    ValueError
        Not a mapping, names missing or unknown, a bad provenance, a fitted value outside its
        bounds.
    """
    label = Path(path).name
    with open(path, encoding="utf-8") as f:
        table = yaml.safe_load(f)
    if not isinstance(table, dict):
        raise ValueError(f"{path}: expected a mapping of parameters")
    missing = [n for n in field_names if n not in table]
    extra = [n for n in table if n not in field_names]
    if missing or extra:
        raise ValueError(f"{label}: missing {missing}, unknown {extra}")
    for name, entry in table.items():
        if entry.get("provenance") not in provenances:
            raise ValueError(f"{label}: {name}: provenance must be one of {provenances}")
        if entry["provenance"] == "fitted":
            lo, hi = (float(b) for b in entry["bounds"])
            if not lo <= float(entry["value"]) <= hi:
                raise ValueError(f"{label}: {name}: value outside its bounds [{lo}, {hi}]")
    return table


def describe_entry(entry: Mapping[str, Any]) -> dict[str, Any]:
    """One entry of a parameter table as ``value`` (float), ``unit``, ``provenance``, ``note``
    and, where given, ``bounds`` (lo, hi).

    Parameters
    ----------
    entry : mapping
        One entry of :func:`read_param_table`'s result.

    Returns
    -------
    dict
        ``value`` (float, SI), ``unit``, ``provenance``, ``note`` and maybe ``bounds``.
    """
    out = {"value": float(entry["value"]), "unit": str(entry["unit"]),
           "provenance": entry["provenance"], "note": str(entry.get("note", ""))}
    if "bounds" in entry:
        out["bounds"] = tuple(float(b) for b in entry["bounds"])
    return out


class ParamFile:
    """A parameter file of the ``rig_params.yaml`` layout and the dataclass it fills.

    Parameters
    ----------
    default_path : Path
        The file read when no other path is given.
    params_class : type
        The frozen dataclass of the parameter set; its fields, in order, are the names.
    provenances : tuple of str
        Allowed provenance labels.
    label : str
        What the parameters are called in messages (``"rig"``: "unknown rig parameter ...").
    unknown_error : type of Exception
        Raised for an unknown name (with the valid names listed after `names_word`).
    names_word : str
        The word before the list of names in that message (``"known"``, ``"valid"``).
    """

    def __init__(self, default_path: Path, params_class: type, provenances: tuple[str, ...],
                 label: str, unknown_error: type[Exception], names_word: str):
        self.default_path = Path(default_path)
        self.params_class = params_class
        self.names: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(params_class))
        self.provenances = tuple(provenances)
        self.label = label
        self.unknown_error = unknown_error
        self.names_word = names_word

    def read(self, path: Path | None = None) -> dict[str, dict[str, Any]]:
        """The checked table of `path` (default: the default file), see :func:`read_param_table`."""
        return read_param_table(path or self.default_path, self.names, self.provenances)

    def unknown(self, name: str) -> Exception:
        """The error for a name that is not a parameter (not raised: the caller raises it)."""
        return self.unknown_error(f"unknown {self.label} parameter {name!r}; "
                                  f"{self.names_word}: {', '.join(self.names)}")

    def describe(self, name: str | None = None, path: Path | None = None) -> dict[str, Any]:
        """Provenance of one parameter, or of all of them.

        Parameters
        ----------
        name : str, optional
            A parameter name; None returns a dict of every parameter.
        path : Path, optional
            Another parameter file of the same layout.

        Returns
        -------
        dict
            For one name: :func:`describe_entry` of its entry. For None: ``{name: that dict}``.

        Raises
        ------
        Exception
            ``unknown_error`` if `name` is not a parameter.
        """
        table = self.read(path)
        if name is None:
            return {n: describe_entry(table[n]) for n in self.names}
        if name not in table:
            raise self.unknown(name)
        return describe_entry(table[name])

    def values(self, overrides: Mapping[str, float] | None = None, path: Path | None = None,
               check: Callable[[str, float], None] | None = None) -> dict[str, float]:
        """The file's values with `overrides` applied, each finite and passing `check`.

        Parameters
        ----------
        overrides : mapping of str to float, optional
            ``{parameter name: value in its SI unit}`` replacing the file's values.
        path : Path, optional
            Another parameter file of the same layout.
        check : callable, optional
            ``check(name, value)`` raising ``ValueError`` for a value its parameter cannot take;
            called for each parameter in file order right after its finiteness check.

        Returns
        -------
        dict
            ``{name: value}`` in file order, SI units.

        Raises
        ------
        Exception
            ``unknown_error`` for an override naming no parameter.
        ValueError
            A value that is not finite, or refused by `check`.
        """
        table = self.read(path)
        values = {n: float(table[n]["value"]) for n in self.names}
        for name, value in (overrides or {}).items():
            if name not in values:
                raise self.unknown(name)
            values[name] = float(value)
        for name, value in values.items():
            if not math.isfinite(value):
                raise ValueError(f"{self.label} parameter {name} = {value} is not finite")
            if check is not None:
                check(name, value)
        return values


#: Largest omega * h accepted for the stiffest local modes of a plant (the semi-implicit Euler
#: step is stable below 2; below 0.5 its frequency error stays under 1 %).
MAX_OMEGA_STEP = 0.5


def check_integration_rate(integration_rate_hz: float, modes_rad_s: Mapping[str, float]) -> None:
    """Refuse an integration rate whose fixed step cannot follow the stiffest local modes.

    Parameters
    ----------
    integration_rate_hz : float
        The plant's substep rate, Hz.
    modes_rad_s : mapping of str to float
        ``{description: angular frequency}`` of the stiffest modes, rad/s.

    Raises
    ------
    ValueError
        For the first mode with ``omega h > MAX_OMEGA_STEP`` (``h = 1 / integration_rate_hz``),
        naming the rate it needs.
    """
    h = 1.0 / integration_rate_hz
    for label, omega in modes_rad_s.items():
        omega_h = omega * h
        if omega_h > MAX_OMEGA_STEP:
            raise ValueError(
                f"integration_rate_hz {integration_rate_hz:g} is too low for the {label} "
                f"(omega h = {omega_h:.2f} > {MAX_OMEGA_STEP}); it needs at least "
                f"{omega / MAX_OMEGA_STEP:.0f} Hz")
