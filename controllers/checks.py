"""Validation of the numbers a control law or an estimator is built with: one-line
``ValueError`` messages naming the parameter and the bad value."""

from __future__ import annotations

import math


def finite(name: str, value: float) -> float:
    """``value`` as a float; ValueError unless it is a finite number."""
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def positive(name: str, value: float) -> float:
    """``value`` as a float; ValueError unless it is finite and > 0."""
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


def non_negative(name: str, value: float) -> float:
    """``value`` as a float; ValueError unless it is finite and >= 0."""
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            and value >= 0):
        raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")
    return float(value)


#: Positions d of the top mount a lock can command, m (the control strut's travel; the range of
#: the protocol's LockPosition).
LOCK_RANGE_M = (0.0, 0.65)


def lock_position(name: str, value: float) -> float:
    """``value`` as a float; ValueError unless it is a finite position inside :data:`LOCK_RANGE_M`."""
    low, high = LOCK_RANGE_M
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
            and low <= value <= high):
        raise ValueError(f"{name} must be in [{low:g}, {high:g}] m, got {value!r}")
    return float(value)
