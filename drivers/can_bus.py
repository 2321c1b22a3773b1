"""Opening the CAN bus: any python-can interface by configuration alone.

>>> bus = open_bus("virtual", "rig-test-1", None)          # tests, the simulated backend
>>> bus = open_bus("socketcan", "can0", 1_000_000)          # the lab, Linux SocketCAN  # doctest: +SKIP
>>> bus = open_bus("pcan", "PCAN_USBBUS1", 1_000_000)       # the lab, PEAK adapter      # doctest: +SKIP
"""

from __future__ import annotations

from typing import Any

import can

from drivers.errors import CanBusError

#: Bit rate of the rig's bus, bit/s.
RIG_BITRATE = 1_000_000


def open_bus(interface: str, channel: str, bitrate: int | None = RIG_BITRATE, **kwargs: Any) -> can.BusABC:
    """Open a python-can bus.

    Parameters
    ----------
    interface : str
        python-can interface name (``"virtual"``, ``"socketcan"``, ``"pcan"``, ``"kvaser"``,
        ``"vector"``, ``"slcan"``, ...).
    channel : str
        Channel of that interface (``"can0"``, ``"PCAN_USBBUS1"``, a unique name for
        ``virtual``).
    bitrate : int or None
        Bit rate, bit/s; ``None`` leaves it to the interface (needed for ``virtual``, and for
        ``socketcan``, whose bit rate is set with ``ip link``).
    **kwargs
        Passed to ``can.Bus``. For ``virtual``, ``preserve_timestamps`` defaults to ``True``
        (frames keep the sender's timestamp, e.g. the virtual clock) and ``rx_queue_size`` must
        stay 0: a full virtual queue blocks the *sender* (python-can 4.6).

    Returns
    -------
    can.BusABC
        The open bus; the caller owns it and must ``shutdown()`` it.

    Raises
    ------
    CanBusError
        The interface is unknown or not installed, or the bus cannot be opened.
    """
    options = dict(kwargs)
    if interface == "virtual":
        options.setdefault("preserve_timestamps", True)
    if bitrate is not None:
        options["bitrate"] = int(bitrate)
    try:
        return can.Bus(interface=interface, channel=channel, **options)
    except (can.CanError, ImportError, OSError, ValueError, TypeError, NotImplementedError) as e:
        raise CanBusError(
            f"cannot open CAN bus interface={interface!r} channel={channel!r} bitrate={bitrate!r}: {e}"
        ) from e


def drain(bus: can.BusABC, who: str):
    """Yield every frame waiting on ``bus`` without blocking.

    Parameters
    ----------
    bus : can.BusABC
    who : str
        Who is reading, for the error message.

    Raises
    ------
    CanBusError
        The bus itself fails (closed, adapter gone).
    """
    recv = bus.recv
    while True:
        try:
            msg = recv(0.0)
        except can.CanError as e:
            raise CanBusError(f"{who}: CAN receive failed: {e}") from e
        if msg is None:
            return
        yield msg
