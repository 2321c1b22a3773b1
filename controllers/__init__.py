"""Control laws: pure functions of time, period, measurements and their own state.

Imports numpy, scipy, filterpy and its own modules only (see docs/architecture.md).
"""
