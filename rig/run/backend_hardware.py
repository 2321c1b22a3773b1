"""The ``hardware`` backend: the lab rig, a real CAN adapter (any python-can interface) and the
NI USB-6251 through NI-DAQmx.

Registered under the name ``hardware`` in :data:`rig.run.backends.BACKENDS` and imported only when
a run asks for it. ``nidaqmx`` itself is imported by :mod:`drivers.daq.nidaq` when the stream
starts, so this module loads on a machine without NI-DAQmx.
"""

from __future__ import annotations

import sys

from drivers.can_bus import open_bus
from drivers.daq.nidaq import NidaqmxStream
from rig.config import RigConfig
from rig.errors import BackendUnavailable
from rig.run.backends import Backend, WallPacer

class HardwareBackend(Backend):
    """The lab rig: a real CAN adapter (any python-can interface) and the NI USB-6251."""

    name = "hardware"
    clock_kind = "wall"

    def __init__(self, config: RigConfig):
        super().__init__(config)
        self._pacer = WallPacer()

    def _open_bus(self):
        can_cfg = self.config.can
        return open_bus(can_cfg.interface, can_cfg.channel, can_cfg.bitrate)

    def _open_daq(self):
        daq = self.config.daq
        return NidaqmxStream(
            device=daq.device,
            channel_names=[c.name for c in daq.channels],
            physical_channels=[c.physical_channel for c in daq.channels],
            sample_rate_hz=daq.sample_rate_hz,
            min_v=-daq.range_v,
            max_v=daq.range_v,
            terminal_config=daq.terminal_config,
        )

    def open_can_only(self) -> None:
        """Open the CAN adapter and build the drivers; NI-DAQmx stays closed and a CANopen drive
        is not started (``rig check`` starts it as a check of its own)."""
        self.open(daq=False, start_drives=False)

    def open_daq_only(self) -> None:
        """Open and start the NI-DAQmx stream alone: ``rig daq-check`` runs with the CAN bus down."""
        self.daq = self._open_daq()
        try:
            self.daq.start()
        except BaseException:
            self.daq.close()
            raise
        self._opened = True

    def now_s(self) -> float:
        return self._pacer.now_s()

    def _advance_to(self, time_s: float) -> float:
        return self._pacer.wait_until(time_s)

    def _start_clock_internal(self) -> None:
        # Statuses received during the set-up carry times of the old time base: forget them.
        self._pacer.restart()
        for device in (self.motor, self.strut, self.strut_drive, self.strut_travel):
            if device is not None:
                device.status = None

    def fixture(self, action: str, **params) -> None:
        """The drop test's fixture is the operator: prompts go to stderr, the loop keeps running
        (the drives stay commanded); the lift phase's duration is the operator's time to lift."""
        prompts = {
            "lift": f"lift body and wheel by {params.get('height_m', 0) * 1000:.0f} mm and hold them "
                    "until told to release",
            "release": "release the body NOW",
        }
        if action not in prompts:
            raise BackendUnavailable(f"the hardware backend has no fixture action {action!r}")
        print(f"OPERATOR: {prompts[action]}", file=sys.stderr, flush=True)
