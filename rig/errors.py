"""Errors of the application layer, on top of :mod:`drivers.errors`.

=========================  ==============  ==================================================
class                      builtin         raised when
=========================  ==============  ==================================================
``RigConfigError``         ``ValueError``  a config file or value is invalid (names the key path)
``RunLogError``            ``ValueError``  a run log is missing, truncated, corrupt or foreign
``ControllerMismatch``     ``ValueError``  a controller needs a measurement/command the backend lacks
``BackendUnavailable``     ``LookupError`` no backend or controller is registered under a name
``RunInterrupted``         ``RuntimeError`` a run was stopped by the operator (Ctrl-C / SIGTERM)
``RunAborted``             ``RuntimeError`` a run failed mid-way (controller, command or I/O error)
=========================  ==============  ==================================================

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


class BackendUnavailable(RigError, LookupError):
    """No backend or controller is registered under the requested name."""


class RunInterrupted(RigError, RuntimeError):
    """The operator stopped the run (Ctrl-C or SIGTERM); the rig was brought to a safe state."""


class RunAborted(RigError, RuntimeError):
    """A run failed mid-way (a controller, command or I/O error); the rig was stopped safely."""
