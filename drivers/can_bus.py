"""Opening the CAN bus: any python-can interface by configuration alone.

>>> bus = open_bus("local", "rig-test-1", None)            # the simulated backend, in-process
>>> bus = open_bus("virtual", "rig-test-2", None)          # python-can's virtual bus
>>> bus = open_bus("socketcan", "can0", 1_000_000)          # the lab, Linux SocketCAN  # doctest: +SKIP
>>> bus = open_bus("pcan", "PCAN_USBBUS1", 1_000_000)       # the lab, PEAK adapter      # doctest: +SKIP
"""

from __future__ import annotations

import threading
import time
from collections import deque
from typing import Any

import can

from drivers.errors import CanBusError

#: Bit rate of the rig's bus, bit/s.
RIG_BITRATE = 1_000_000

#: Interface name of :class:`LocalBus` for :func:`open_bus`.
LOCAL_INTERFACE = "local"


class LocalBus(can.BusABC):
    """An in-process CAN bus: every bus opened on the same channel receives the frames the
    others send, as python-can's ``virtual`` bus does, without its copies.

    A sent ``can.Message`` is handed to every other bus of the channel as the same object (the
    virtual bus deep-copies it once per receiving bus and passes it through a locked queue):
    senders and receivers must treat frames as immutable, which the rig's drivers and
    simulated ECUs do (they build a new ``can.Message`` per frame). Frames keep the sender's
    timestamp (the virtual bus's ``preserve_timestamps=True``); a bus does not receive its own
    frames; frames arrive in the order they were sent; the queue is unbounded.

    Parameters
    ----------
    channel : str
        Name of the shared channel (unique per simulated rig).
    can_filters : list of dict, optional
        python-can receive filters.
    **kwargs
        Accepted and ignored (``bitrate``, ``preserve_timestamps``, ...), so the bus opens with
        the options of the virtual bus.
    """

    _channels: dict[str, list["LocalBus"]] = {}
    _channels_lock = threading.Lock()

    def __init__(self, channel: str, can_filters=None, **kwargs: Any):
        self.channel_info = f"local channel {channel!r}"
        self.channel_id = str(channel)
        self._queue: deque = deque()
        self._wakeup = threading.Event()
        self._waiting = False
        super().__init__(channel=channel, can_filters=can_filters)
        with self._channels_lock:
            peers = self._channels.setdefault(self.channel_id, [])
            peers.append(self)
            self._peers = peers  # the channel's list, shared: later buses join it

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Deliver ``msg`` to every other bus of the channel (never blocks).

        Raises
        ------
        can.CanOperationError
            This bus is shut down.
        """
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        for peer in self._peers:
            if peer is not self:
                peer._queue.append(msg)
                if peer._waiting:
                    peer._wakeup.set()

    def _recv_internal(self, timeout: float | None):
        if self._is_shutdown:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        queue = self._queue
        if queue:
            return queue.popleft(), False
        if timeout is not None and timeout <= 0:
            return None, False
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            self._wakeup.clear()
            self._waiting = True  # set before the check: a sender after it sets the event
            try:
                if queue:
                    return queue.popleft(), False
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return None, False
                self._wakeup.wait(remaining)
            finally:
                self._waiting = False
            if self._is_shutdown:
                raise can.CanOperationError(f"{self.channel_info} is shut down")

    def shutdown(self) -> None:
        """Leave the channel (idempotent); frames still queued here are dropped."""
        if self._is_shutdown:
            return
        with self._channels_lock:
            peers = self._channels.get(self.channel_id)
            if peers is not None and self in peers:
                peers.remove(self)
                if not peers:
                    del self._channels[self.channel_id]
        super().shutdown()
        self._wakeup.set()


def open_bus(interface: str, channel: str, bitrate: int | None = RIG_BITRATE, **kwargs: Any) -> can.BusABC:
    """Open a python-can bus.

    Parameters
    ----------
    interface : str
        ``"local"`` (:class:`LocalBus`, the simulated backend's in-process bus) or a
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
    if interface == LOCAL_INTERFACE:
        return LocalBus(channel, **options)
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
    if type(bus) is LocalBus and not bus._filters:
        # the local bus without filters: its queue directly (what recv(0.0) returns, without
        # python-can's per-call timing and filter bookkeeping)
        if bus._is_shutdown:
            raise CanBusError(f"{who}: CAN receive failed: {bus.channel_info} is shut down")
        queue = bus._queue
        while queue:
            yield queue.popleft()
        return
    recv = bus.recv
    while True:
        try:
            msg = recv(0.0)
        except can.CanError as e:
            raise CanBusError(f"{who}: CAN receive failed: {e}") from e
        if msg is None:
            return
        yield msg
