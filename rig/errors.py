"""Errors of the application layer, on top of :mod:`drivers.errors`.

=========================  ==============  ==================================================
class                      builtin         raised when
=========================  ==============  ==================================================
``RigConfigError``         ``ValueError``  a config file or value is invalid (names the key path)
``RunLogError``            ``ValueError``  a run log is missing, truncated, corrupt or foreign
``ControllerMismatch``     ``ValueError``  a controller needs a measurement/command the backend lacks
``UnknownName``            ``LookupError`` a name (case, backend, model) is not registered; lists the known ones
``BackendUnavailable``     ``LookupError`` a registered backend, controller or service cannot be loaded or reached
``RunInterrupted``         ``RuntimeError`` a run was stopped by the operator (Ctrl-C / SIGTERM)
``RunAborted``             ``RuntimeError`` a run failed mid-way (controller, command or I/O error)
``SafetyStop``             ``RuntimeError`` the safety supervisor stopped a run (a limit or check tripped)
``LatchedFaultError``      ``RuntimeError`` a run is refused: a fault is latched until ``--reset-faults``
``StopIncomplete``         ``RuntimeError`` a run's final stop was not confirmed (the rig may not be safe)
=========================  ==============  ==================================================

A stale or faulted device stops a run with :class:`DeviceStaleError` / :class:`DeviceFaultError`
(from :mod:`drivers.errors`), every other supervisor trip with :class:`SafetyStop`; in all three
the rig was brought to a safe state first (docs/safety.md).

The CLI turns any :class:`RigError` into a one-line message and a non-zero exit code.
"""

from __future__ import annotations

from drivers.errors import (  # noqa: F401  (re-exported: one hierarchy)
    CanBusError,
    DaqError,
    DaqOverrunError,
    DaqUnavailable,
    DeviceFaultError,
    DeviceStaleError,
    ProtocolError,
    RigError,
)


class RigConfigError(RigError, ValueError):
    """A config file or value is invalid; the message names the key path."""


class RunLogError(RigError, ValueError):
    """A run log is missing, truncated, corrupt, or not a run log of this project."""


class ControllerMismatch(RigError, ValueError):
    """A controller needs a measurement or command the backend does not provide."""


class UnknownName(RigError, LookupError):
    """A case, backend or model name is not one of the registered ones; the message lists them.

    The one error of every name look-up (the case and backend registries, ``sim.model``), so
    that ``except LookupError`` catches a typo wherever a name is resolved.
    """


class BackendUnavailable(RigError, LookupError):
    """A registered backend or controller cannot be loaded (a broken plug-in), or a backend or
    service cannot do what was asked (a fixture action, an unreachable Dask scheduler)."""


class RunInterrupted(RigError, RuntimeError):
    """The operator stopped the run (Ctrl-C or SIGTERM); the rig was brought to a safe state."""


class RunAborted(RigError, RuntimeError):
    """A run failed mid-way (a controller, command or I/O error); the rig was stopped safely."""


class SafetyStop(RigError, RuntimeError):
    """The safety supervisor stopped the run (a limit or sensor/DAQ/loop check tripped); the
    rig was brought to a safe state and the log finished first."""


class LatchedFaultError(RigError, RuntimeError):
    """A fault latched by an earlier run blocks new runs until an explicit reset."""


class StopIncomplete(RigError, RuntimeError):
    """A run's final stop was not confirmed in time (the crank not at rest, the strut not locked
    and holding): the drives were powered off and the operator must check the rig (the message
    holds the ``INCOMPLETE: ...`` line; docs/safety.md, "Confirmed stops")."""
