"""The project's error hierarchy.

Every error the project raises on purpose derives from :class:`RigError` and from the builtin
that matches its meaning, so callers can catch either. It lives in ``drivers`` because that is
the lowest package that ``drivers``, ``sim_backend`` and ``rig`` all may import; ``rig.errors``
re-exports it and adds the errors of the upper layer.

=============================  =====================  ===========================================
class                          builtin                raised when
=============================  =====================  ===========================================
``RigError``                   ``Exception``          base of everything below
``CanBusError``                ``OSError``            the CAN bus cannot be opened, or a send fails
``ProtocolError``              ``ValueError``         a frame cannot be encoded/decoded with the DBC
``DeviceStaleError``           ``TimeoutError``       a device's status is older than its timeout
``DeviceFaultError``           ``RuntimeError``       a device reports a fault code
``DaqError``                   ``OSError``            the DAQ fails while streaming
``DaqConfigError``             ``ValueError``         a DAQ or scaling parameter is invalid
``DaqUnavailable``             ``ImportError``        NI-DAQmx (driver or Python package) missing
``DaqOverrunError``            ``DaqError``           samples were lost (buffer overrun / gap)
=============================  =====================  ===========================================
"""

from __future__ import annotations


class RigError(Exception):
    """Base class of every error the project raises on purpose."""


class CanBusError(RigError, OSError):
    """The CAN bus cannot be opened, or sending on it failed."""


class ProtocolError(RigError, ValueError):
    """A frame could not be encoded or decoded with the rig's DBC."""


class DeviceStaleError(RigError, TimeoutError):
    """A device's latest status is older than its freshness timeout."""


class DeviceFaultError(RigError, RuntimeError):
    """A device reports a fault code."""


class DaqError(RigError, OSError):
    """The data acquisition failed while streaming."""


class DaqUnavailable(RigError, ImportError):
    """The NI-DAQmx driver or the ``nidaqmx`` Python package is not installed."""


class DaqOverrunError(DaqError):
    """Samples were lost: the acquisition buffer overran or a block gap was detected."""


class DaqConfigError(RigError, ValueError):
    """A DAQ stream or accelerometer-scaling parameter is invalid."""
