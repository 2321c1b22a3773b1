"""A faithful fake of the few nidaqmx 1.x calls drivers/daq/nidaq.py makes (shared by tests)."""

import enum
import sys
import types

import numpy as np

# ------------------------------------------------------------------------------------------
# a faithful fake of the nidaqmx 1.x calls the backend makes
# ------------------------------------------------------------------------------------------
# Signatures, enum values, error classes and codes copied from nidaqmx 1.7.0. The fake device
# is a circular-buffer model: the test "acquires" samples; an unread buffer that would be
# exceeded stops the acquisition, and the next read raises DaqReadError -200279 as DAQmx does
# with the default DO_NOT_OVERWRITE_UNREAD_SAMPLES mode.
class FakeNidaqmx:
    READ_ALL_AVAILABLE = -1
    TIMEBASE_HZ = 20e6  # the M Series' 20 MHz sample-clock timebase

    def __init__(self, devices=("Dev1",), n_ai=16, driver_installed=True):
        self.devices = {d: [f"{d}/ai{i}" for i in range(n_ai)] for d in devices}
        self.driver_installed = driver_installed
        self.tasks: list = []
        self.fail_next_read_with: int | None = None
        self.overflow_hides_samples = False  # a driver that reports 0 available after overflow
        self.modules = self._build_modules()

    def install(self, monkeypatch):
        for name, module in self.modules.items():
            monkeypatch.setitem(sys.modules, name, module)

    def _build_modules(self):
        fake = self
        nidaqmx = types.ModuleType("nidaqmx")
        constants = types.ModuleType("nidaqmx.constants")
        errors = types.ModuleType("nidaqmx.errors")
        stream_readers = types.ModuleType("nidaqmx.stream_readers")

        class AcquisitionType(enum.Enum):
            FINITE = 10178
            CONTINUOUS = 10123
            HW_TIMED_SINGLE_POINT = 12522

        class TerminalConfiguration(enum.Enum):
            RSE = 10083
            NRSE = 10078
            DIFF = 10106
            PSEUDO_DIFF = 12529
            DEFAULT = -1

        class VoltageUnits(enum.Enum):
            VOLTS = 10348
            FROM_CUSTOM_SCALE = 10065
            FROM_TEDS = 12516

        class Edge(enum.Enum):
            RISING = 10280
            FALLING = 10171

        constants.AcquisitionType = AcquisitionType
        constants.TerminalConfiguration = TerminalConfiguration
        constants.VoltageUnits = VoltageUnits
        constants.Edge = Edge
        constants.READ_ALL_AVAILABLE = self.READ_ALL_AVAILABLE

        class Error(Exception):
            pass

        class DaqNotFoundError(Error):
            pass

        class DaqNotSupportedError(Error):
            pass

        class DaqError(Error):
            def __init__(self, message, error_code, task_name=""):
                self._error_code = int(error_code)
                if str(self._error_code) not in message:
                    message = f"{message}\n\nStatus Code: {self._error_code}"
                super().__init__(message)

            @property
            def error_code(self):
                return self._error_code

        class DaqReadError(DaqError):
            def __init__(self, message, error_code, samps_per_chan_read, task_name=""):
                super().__init__(message, error_code, task_name)
                self._samps_per_chan_read = samps_per_chan_read

            @property
            def samps_per_chan_read(self):
                return self._samps_per_chan_read

        for cls in (Error, DaqNotFoundError, DaqNotSupportedError, DaqError, DaqReadError):
            setattr(errors, cls.__name__, cls)

        class AIChannelCollection:
            def __init__(self, task):
                self._task = task

            def add_ai_voltage_chan(
                self, physical_channel, name_to_assign_to_channel="",
                terminal_config=TerminalConfiguration.DEFAULT, min_val=-5.0,
                max_val=5.0, units=VoltageUnits.VOLTS, custom_scale_name=""):
                device = physical_channel.split("/", 1)[0]
                if physical_channel not in fake.devices.get(device, ()):
                    raise DaqError(f"Physical channel specified does not exist: {physical_channel}", -200170)
                self._task.calls.append(("add_ai_voltage_chan", physical_channel, name_to_assign_to_channel,
                                         terminal_config.value, min_val, max_val, units.value,
                                         custom_scale_name))
                self._task.n_channels += 1

        class Timing:
            def __init__(self, task):
                self._task = task
                self._rate = None

            def cfg_samp_clk_timing(self, rate, source="", active_edge=Edge.RISING,
                                    sample_mode=AcquisitionType.FINITE, samps_per_chan=1000):
                self._task.calls.append(("cfg_samp_clk_timing", rate, source, active_edge.value,
                                         sample_mode.value, samps_per_chan))
                divisor = round(fake.TIMEBASE_HZ / rate)
                self._rate = fake.TIMEBASE_HZ / divisor
                self._task.buffer_size = max(self._task.buffer_size, samps_per_chan)

            @property
            def samp_clk_rate(self):
                return self._rate

        class InStream:
            def __init__(self, task):
                self._task = task

            @property
            def avail_samp_per_chan(self):
                self._task.check_open()
                return self._task.available.shape[1]

            @property
            def num_chans(self):
                return self._task.n_channels

            @property
            def input_buf_size(self):
                return self._task.buffer_size

            @input_buf_size.setter
            def input_buf_size(self, val):
                self._task.calls.append(("input_buf_size", val))
                self._task.buffer_size = val

        class Task:
            def __init__(self, new_task_name="", *, grpc_options=None):
                if not fake.driver_installed:
                    raise DaqNotFoundError("Could not find an installation of NI-DAQmx.")
                self.name = new_task_name
                self.calls = []
                self.n_channels = 0
                self.buffer_size = 0
                self.running = False
                self.closed = False
                self.overflowed = False
                self.hw_index = 0  # samples acquired since the last start
                self.arrive_on_wait = 0  # samples that arrive while a read waits
                self.available = np.empty((0, 0))
                self.ai_channels = AIChannelCollection(self)
                self.timing = Timing(self)
                self.in_stream = InStream(self)
                fake.tasks.append(self)

            def check_open(self):
                if self.closed:
                    raise DaqError("Task specified is invalid or does not exist.", -200088)

            def start(self):
                self.check_open()
                self.calls.append(("start",))
                self.running = True
                self.overflowed = False
                self.hw_index = 0
                self.available = np.empty((self.n_channels, 0))

            def stop(self):
                self.check_open()
                self.calls.append(("stop",))
                self.running = False

            def close(self):
                self.calls.append(("close",))
                self.closed = True

            # -- test side: the hardware acquires n samples per channel
            def acquire(self, n):
                if not self.running:
                    return
                idx = self.hw_index + np.arange(n)
                new = np.array([ch * 1000.0 + idx for ch in range(self.n_channels)]) * 1e-3
                self.hw_index += n
                room = self.buffer_size - self.available.shape[1]
                self.available = np.concatenate((self.available, new[:, :room]), axis=1)
                if n > room:  # DO_NOT_OVERWRITE_UNREAD_SAMPLES: the acquisition stops
                    self.overflowed = True
                    self.running = False
                    if fake.overflow_hides_samples:
                        self.available = self.available[:, :0]

            def is_task_done(self):
                self.check_open()
                if self.overflowed:
                    raise DaqError("The application is not able to keep up with the hardware "
                                   "acquisition.", -200279)
                return not self.running

        class AnalogMultiChannelReader:
            def __init__(self, task_in_stream):
                self._in_stream = task_in_stream
                self._task = task_in_stream._task
                self.verify_array_shape = True

            def read_many_sample(self, data, number_of_samples_per_channel=fake.READ_ALL_AVAILABLE,
                                 timeout=10.0):
                task = self._task
                task.check_open()
                n = number_of_samples_per_channel
                if n == fake.READ_ALL_AVAILABLE:
                    n = task.available.shape[1]
                if self.verify_array_shape and data.shape != (self._in_stream.num_chans, n):
                    raise DaqError("Read cannot be performed because the NumPy array passed into "
                                   "this function is not shaped correctly.", -1)
                # nidaqmx passes data through a ctypes ndpointer(dtype=float64, flags=('C','W'))
                if data.dtype != np.float64 or not data.flags.c_contiguous or not data.flags.writeable:
                    raise TypeError("argument 5: array must be C-contiguous, writeable float64")
                task.calls.append(("read_many_sample", n, timeout))
                if fake.fail_next_read_with is not None:
                    code, fake.fail_next_read_with = fake.fail_next_read_with, None
                    raise DaqReadError("Device has been removed from the system.", code, 0)
                if task.overflowed:
                    raise DaqReadError(
                        "The application is not able to keep up with the hardware acquisition.",
                        -200279, 0)
                if task.available.shape[1] < n and timeout != 0 and task.arrive_on_wait:
                    task.acquire(task.arrive_on_wait)
                if task.available.shape[1] < n:
                    raise DaqReadError("Some or all of the samples requested have not yet been acquired.",
                                       -200284, 0)
                data[:] = task.available[:, :n]
                task.available = task.available[:, n:]
                return n

        stream_readers.AnalogMultiChannelReader = AnalogMultiChannelReader
        nidaqmx.Task = Task
        nidaqmx.DaqError = DaqError
        nidaqmx.constants = constants
        nidaqmx.errors = errors
        nidaqmx.stream_readers = stream_readers
        return {"nidaqmx": nidaqmx, "nidaqmx.constants": constants, "nidaqmx.errors": errors,
                "nidaqmx.stream_readers": stream_readers}


class FakeClock:
    def __init__(self):
        self.now_s = 100.0

    def monotonic(self):
        return self.now_s

    def time(self):
        return 1.7e9 + self.now_s


