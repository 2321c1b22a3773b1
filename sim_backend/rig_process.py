"""The simulated rig in a process of its own, for wall-clock runs (``sim.process``,
docs/sim-process.md).

A paced simulated run (``sim.realtime: true``) would otherwise advance the plant, the ECUs and
the DAQ simulation on the control loop's thread, under its interpreter lock. Here the
:class:`~sim_backend.simulated_rig.SimulatedRig` runs in a child process (``python -m
sim_backend.rig_process FD``) behind one ``AF_UNIX``/``SOCK_SEQPACKET`` socket pair:

- the parent (:class:`RigProcess`) gets a python-can bus over the socket
  (:class:`drivers.can_bus.SocketBus`: the same drivers, real ``can.Message`` frames) and a DAQ
  stream (:class:`ForwardedDaq`) that delivers the same sample blocks with the same time
  stamps as :class:`~sim_backend.daq.SimulatedDaq`;
- during the set-up the child answers each service of the parent (CANopen boot-up, SDOs) as
  the in-process rig does, without advancing time;
- from the run's tick 0 (the parent sends its epoch on ``CLOCK_MONOTONIC``, shared by the two
  processes) the child advances the plant in 1-tick steps paced to that clock, each step
  :data:`DEFAULT_LEAD_S` before the tick's deadline, so the loop finds it when it wakes, and
  never more than :data:`DEFAULT_MAX_AHEAD_S` ahead of the loop's latest tick; each
  step's ECU frames, DAQ block and (vehicle models) plant truth cross in one packet, the
  parent's frames of a tick in one packet the other way;
- a child that falls behind simply delivers late: the drivers see stale statuses and the DAQ
  missing samples, as they would on the lab rig, and the supervisor acts on that;
- the child ends with the parent: on the parent's quit, and when its socket reaches EOF (the
  parent exited or was killed); it runs in its own session, so a Ctrl-C on the terminal
  reaches the parent only (which then ramps the rig down through the child).

Packets (:func:`drivers.can_bus.pack_packet`; a kind byte, frames, a payload):

=====  ==========  =====================================================================
kind   direction   payload
=====  ==========  =====================================================================
``C``  to child    the :class:`RigProcessSettings` as JSON (first packet)
``R``  to parent   ready: JSON (``daq_start_time_s``, ``truth_names``, ``truth``)
``E``  to parent   the error the child ended with: JSON ``type`` (class name), ``message``
``V``  to child    a set-up service: the child lets the road motor's ECU handle its frames
``F``  both        frames only (the child's answer to ``V``, always sent, maybe empty)
``S``  to child    start: ``<dd`` the tick-0 epoch on ``time.monotonic()``, s, and the period, s
``K``  to child    the loop's tick: its frames and ``<d`` the tick's time, s (one per tick)
``T``  to parent   a step: :data:`STEP_HEADER` (simulated time, DAQ block), volts, truth
``X``  to child    a fixture action: JSON ``[action, params]``
``Q``  to child    quit
=====  ==========  =====================================================================

Only ``drivers`` is imported (besides this package): this module is part of ``sim_backend``.
"""

from __future__ import annotations

import builtins
import dataclasses
import gc
import json
import os
import socket
import struct
import subprocess
import sys
import time
import uuid
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import can
import numpy as np

from drivers.can_bus import FRAMES_PACKET, LOCAL_INTERFACE, SocketBus, drain, open_bus, pack_packet
from drivers.daq.stream import AnalogInputStream, DaqBlock
import drivers.errors
from drivers.errors import CanBusError, RigError
from sim_backend.daq import SimSensor
from sim_backend.faults import FaultSpec, install_faults
from sim_backend.simulated_rig import SimDeviceSettings, SimulatedRig

#: How long before a tick's deadline the child advances the plant to it, s: the step (130-200
#: us of CPU) is done when the loop wakes, and the loop's commands of the tick before (sent at
#: the end of its tick) are taken in first.
DEFAULT_LEAD_S = 0.0004
#: How far the child's simulated time may run ahead of the loop's latest tick at most, s: a
#: loop that the machine stalls stalls the plant too (within this), so the simulated drives'
#: command timeout (50 ms by default) and heartbeat timeout (0.35 s) see the loop's ticks, not
#: the machine's stall. A config with shorter command timeouts gets a smaller bound
#: (:func:`max_ahead_for`).
DEFAULT_MAX_AHEAD_S = 0.02
#: The bound's share of the shortest device command timeout (:func:`max_ahead_for`).
MAX_AHEAD_TIMEOUT_SHARE = 0.4
#: How long the parent waits for the child to build the rig (imports included), s.
START_TIMEOUT_S = 120.0
#: How long a set-up service waits for the child's answer, s.
SERVICE_TIMEOUT_S = 10.0
#: How long the parent waits for the child to exit after ``Q`` before killing it, s.
EXIT_TIMEOUT_S = 5.0

#: A step's fixed part: simulated time (s), the DAQ block's first sample index, its number of
#: samples, its overrun flag.
STEP_HEADER = struct.Struct("<dqIB")
_START = struct.Struct("<dd")
_TICK = struct.Struct("<d")


class RigProcessError(RigError, RuntimeError):
    """The simulated rig's process failed to start, or ended without being asked to."""


def max_ahead_for(command_timeouts_s: Sequence[float]) -> float:
    """How far the child may run ahead of the loop's latest tick for devices with these command
    timeouts, s: :data:`DEFAULT_MAX_AHEAD_S`, or :data:`MAX_AHEAD_TIMEOUT_SHARE` of the shortest
    timeout when that is less, so a stalled loop's last command never times out in the plant
    before the loop has seen the stall's ticks.

    Parameters
    ----------
    command_timeouts_s : sequence of float
        The simulated devices' command timeouts (``devices.*.command_timeout_s``), s.
    """
    timeouts = [float(x) for x in command_timeouts_s]
    if not timeouts:
        return DEFAULT_MAX_AHEAD_S
    return min(DEFAULT_MAX_AHEAD_S, MAX_AHEAD_TIMEOUT_SHARE * min(timeouts))


@dataclass(frozen=True)
class RigProcessSettings:
    """What the child builds its :class:`~sim_backend.simulated_rig.SimulatedRig` from.

    Parameters
    ----------
    rig_kwargs : dict
        Keyword arguments of :class:`~sim_backend.simulated_rig.SimulatedRig` except
        ``can_channel`` (picklable: :class:`~sim_backend.simulated_rig.SimDeviceSettings`,
        :class:`~sim_backend.daq.SimSensor`, numbers, strings).
    fault_specs : sequence of FaultSpec
        Faults to install (:func:`sim_backend.faults.install_faults`).
    fault_seed : int
        Seed of the faults' random draws.
    lead_s : float
        How long before each tick's deadline the child steps to it, s.
    max_ahead_s : float
        How far the child's simulated time may run ahead of the loop's latest tick, s (the
        ``sim`` backend passes :func:`max_ahead_for` of the devices' command timeouts).
    realtime_priority : int or None
        ``SCHED_FIFO`` priority for the child too (``control.realtime_priority``), when the
        user has the rights (the parent warns when it has not; the child says nothing).
    """

    rig_kwargs: dict[str, Any]
    fault_specs: Sequence[FaultSpec] = ()
    fault_seed: int = 0
    lead_s: float = DEFAULT_LEAD_S
    max_ahead_s: float = DEFAULT_MAX_AHEAD_S
    realtime_priority: int | None = None

    def to_json(self) -> bytes:
        """The settings as JSON (what crosses to the child: data, never code)."""
        kwargs = dict(self.rig_kwargs)
        kwargs["motor"] = dataclasses.asdict(kwargs["motor"])
        kwargs["strut"] = dataclasses.asdict(kwargs["strut"])
        kwargs["sensors"] = [dataclasses.asdict(x) for x in kwargs["sensors"]]
        kwargs["daq_channel_names"] = list(kwargs["daq_channel_names"])
        kwargs["plant_overrides"] = dict(kwargs.get("plant_overrides") or {})
        faults = [{k: v for k, v in dataclasses.asdict(f).items() if v is not None} for f in self.fault_specs]
        return json.dumps({"rig_kwargs": kwargs, "fault_specs": faults, "fault_seed": self.fault_seed,
                           "lead_s": self.lead_s, "max_ahead_s": self.max_ahead_s,
                           "realtime_priority": self.realtime_priority}).encode()

    @classmethod
    def from_json(cls, data) -> "RigProcessSettings":
        """The settings :meth:`to_json` wrote."""
        d = json.loads(bytes(data))
        kwargs = d["rig_kwargs"]
        kwargs["motor"] = SimDeviceSettings(**kwargs["motor"])
        kwargs["strut"] = SimDeviceSettings(**kwargs["strut"])
        kwargs["sensors"] = [SimSensor(**x) for x in kwargs["sensors"]]
        return cls(rig_kwargs=kwargs, fault_specs=tuple(FaultSpec(**f) for f in d["fault_specs"]),
                   fault_seed=d["fault_seed"], lead_s=d["lead_s"], max_ahead_s=d["max_ahead_s"],
                   realtime_priority=d["realtime_priority"])


class ForwardedDaq(AnalogInputStream):
    """The parent's side of the simulated DAQ device: the blocks the child's
    :class:`~sim_backend.daq.SimulatedDaq` delivered, with the same first indices, time stamps
    and overrun flags; :meth:`read` returns every contiguous sample received since the last
    read (none when the child has not stepped since).

    Parameters
    ----------
    channel_names : sequence of str
    sample_rate_hz : float
        Sample rate, Hz.
    start_time_s : float
        Time of sample 0 on the simulated clock, s (the child's ``SimulatedDaq.start_time_s``).
    """

    def __init__(self, channel_names, sample_rate_hz: float, start_time_s: float):
        super().__init__(channel_names, sample_rate_hz)
        self.start_time_s = float(start_time_s)
        self._pending: deque = deque()  # (first_index, overrun, volts)
        self._idle_index = 0  # first index of the next block when nothing is pending

    def push(self, first_sample_index: int, overrun: bool, volts: np.ndarray) -> None:
        """Queue one block the child read (an empty block only moves the next index)."""
        if volts.shape[1] == 0 and not overrun:
            if not self._pending:
                self._idle_index = first_sample_index
            return
        self._pending.append((first_sample_index, overrun, volts))

    def _read_internal(self, timeout_s: float) -> DaqBlock:
        rate = self.sample_rate_hz
        pending = self._pending
        if not pending:
            first = self._idle_index
            return DaqBlock(first, rate, np.empty((len(self.channel_names), 0)),
                            self.start_time_s + first / rate, False)
        first, overrun, volts = pending.popleft()
        end = first + volts.shape[1]
        parts = [volts]
        while pending and pending[0][0] == end and not pending[0][1]:
            _, _, more = pending.popleft()
            parts.append(more)
            end += more.shape[1]
        self._idle_index = end
        if len(parts) > 1:
            volts = np.concatenate(parts, axis=1)
        return DaqBlock(first, rate, volts, self.start_time_s + first / rate, overrun)


class RigProcess:
    """The parent's handle on a simulated rig running in a child process.

    Starts the child, sends it the settings and waits until its rig is built (an error there
    is raised here, as the in-process rig would raise it). Attributes: ``bus`` (the drivers'
    :class:`~drivers.can_bus.SocketBus`, frames batched until :meth:`flush`), ``daq``
    (:class:`ForwardedDaq`), ``truth`` (the plant's latest truth, vehicle models; else None;
    :meth:`truth_at` for the truth at a tick's time), ``pid``.

    Parameters
    ----------
    settings : RigProcessSettings
    channel_names : sequence of str
        The DAQ channels in row order.
    sample_rate_hz : float
        DAQ sample rate, Hz.
    debug : bool
        Let the child's stderr through (else it is discarded: its errors come back as packets).

    Raises
    ------
    RigProcessError
        The child could not be started or ended before it was ready.
    Exception
        The error the child's rig raised while it was built (e.g. a bad EDS file).
    """

    def __init__(self, settings: RigProcessSettings, channel_names: Sequence[str], sample_rate_hz: float,
                 *, debug: bool = False):
        self.truth: dict[str, float] | None = None
        self._truth_names: tuple[str, ...] = ()
        self._n_channels = len(channel_names)
        self._step_s = 0.0  # the child's simulated time of its latest step, s
        # the recent steps' (step_s, truth), oldest first: enough for a child the full
        # max_ahead_s ahead of the loop at 1 step per 0.1 ms (the config's fastest rate is less)
        self._truths: deque = deque(maxlen=int(settings.max_ahead_s / 1e-4) + 4)
        self._quit_sent = False
        # the child's schedule once started (epoch on time.monotonic(), period, lead, bound
        # ahead; s): which steps it may have sent by now (receive)
        self._schedule: tuple[float, float, float, float] | None = None
        self._lead_s, self._max_ahead_s = settings.lead_s, settings.max_ahead_s
        parent_sock, child_sock = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._sock = parent_sock
        try:
            env = dict(os.environ)
            root = str(Path(__file__).resolve().parent.parent)
            env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
            try:
                self._proc = subprocess.Popen(
                    [sys.executable, "-m", "sim_backend.rig_process", str(child_sock.fileno())],
                    pass_fds=(child_sock.fileno(),), start_new_session=True, env=env,
                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                    stderr=None if debug else subprocess.DEVNULL)
            except OSError as e:
                raise RigProcessError(f"cannot start the simulated rig's process: {e}") from e
            finally:
                child_sock.close()
            self.pid = self._proc.pid
            self._ready: dict | None = None
            self.bus = SocketBus(parent_sock, "simulated rig process", on_packet=self._on_packet, batch=True,
                                 owner_polls=True)
            self._call(lambda: self.bus.send_packet(b"C", payload=settings.to_json()))
            deadline = time.monotonic() + START_TIMEOUT_S
            while self._ready is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise RigProcessError(f"the simulated rig's process was not ready within "
                                          f"{START_TIMEOUT_S:g} s")
                self._call(lambda: self.bus.poll(remaining))
            self.daq = ForwardedDaq(channel_names, sample_rate_hz, self._ready["daq_start_time_s"])
        except BaseException:
            bus = getattr(self, "bus", None)
            if bus is not None:
                bus.shutdown()  # python-can warns of a bus left open
            self.close()
            raise

    # -- packets from the child -------------------------------------------------------------
    def _on_packet(self, kind: bytes, payload: memoryview) -> None:
        if kind == b"T":
            step_s, first, n, overrun = STEP_HEADER.unpack_from(payload)
            offset = STEP_HEADER.size
            end = offset + 8 * self._n_channels * n
            volts = np.frombuffer(payload[offset:end], dtype="<f8").reshape(self._n_channels, n).copy()
            self.daq.push(first, bool(overrun), volts)
            if self._truth_names:
                values = np.frombuffer(payload[end:], dtype="<f8").tolist()
                self.truth = dict(zip(self._truth_names, values))
                self._truths.append((step_s, self.truth))
            self._step_s = step_s
        elif kind == b"R":
            ready = json.loads(bytes(payload))
            self._truth_names = tuple(ready["truth_names"] or ())
            self.truth = ready["truth"]
            if self.truth is not None:
                self._truths.append((0.0, self.truth))  # the rig as built, at time 0
            self._ready = ready
        elif kind == b"E":
            raise _child_error(payload)
        else:
            raise RigProcessError(f"unknown packet {kind!r} from the simulated rig's process")

    def _call(self, action):
        """Run a bus operation; a closed connection becomes the child's exit, as one error."""
        try:
            return action()
        except can.CanError as e:
            raise self._ended(e) from e

    def _ended(self, e: can.CanError) -> BaseException:
        """The error to raise for a failed bus operation: the child's own, when it sent one
        before it exited (raised from here), else a :class:`RigProcessError` naming its exit."""
        try:
            self.bus.poll(0.0)
        except can.CanError:
            pass
        code = self._proc.poll() if getattr(self, "_proc", None) is not None else None
        why = f"exited with code {code}" if code is not None else "closed its connection"
        return RigProcessError(f"the simulated rig's process {why} ({e})")

    # -- the parent's calls -----------------------------------------------------------------
    @property
    def step_s(self) -> float:
        """Simulated time of the child's latest step received, s."""
        return self._step_s

    def truth_at(self, time_s: float) -> dict[str, float] | None:
        """The plant's truth at the child's latest step at or before ``time_s`` (the loop's
        tick), so ``/sim/truth`` at a tick is the plant at that tick as in-process, not a step
        the child took ahead of the loop; the oldest kept when every kept step is later (not
        reached while the child keeps within ``max_ahead_s``); None without a truth (the 1:10
        rig).

        Parameters
        ----------
        time_s : float
            The loop's tick time, s.
        """
        truths = self._truths
        if not truths:
            return None
        limit = time_s + 1e-9  # the two processes' sums of periods may differ in the last bit
        for step_s, truth in reversed(truths):  # newest first: a few steps at most to look at
            if step_s <= limit:
                return truth
        return truths[0][1]

    def service(self) -> None:
        """One set-up service: the child's road-motor ECU handles the frames sent so far (no
        simulated time passes); returns once its answer (maybe no frame) is queued on
        :attr:`bus`."""
        self._call(lambda: self.bus.send_packet(b"V"))
        deadline = time.monotonic() + SERVICE_TIMEOUT_S
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise CanBusError(f"the simulated rig's process did not answer within {SERVICE_TIMEOUT_S:g} s")
            if self._call(lambda: self.bus.poll(remaining)):
                return

    def start(self, epoch_s: float, period_s: float) -> None:
        """Tick 0 is at ``epoch_s`` on ``time.monotonic()``: the child steps every ``period_s``."""
        self._call(lambda: self.bus.send_packet(b"S", payload=_START.pack(epoch_s, period_s)))
        self._schedule = (epoch_s, period_s, self._lead_s, self._max_ahead_s)

    def flush(self, loop_s: float | None = None) -> None:
        """Send the frames the drivers sent since the last flush (one packet); with ``loop_s``
        (the run: the tick the loop waits for next, s) always, so the child may step to it."""
        try:  # _call written out: no closure per tick
            if loop_s is None:
                self.bus.flush_tx_buffer()
            else:
                self.bus.flush_tx_buffer(b"K", _TICK.pack(loop_s))
        except can.CanError as e:
            raise self._ended(e) from e

    def receive(self, time_s: float | None = None) -> None:
        """Take in the steps the child sent (frames to :attr:`bus`, blocks to :attr:`daq`): every
        one waiting. With ``time_s`` (the loop's tick, s) one system call per step, up to the
        step the child's schedule has reached by now (the tick's own when the loop is on
        time, a later one when it is late by more than a period less the lead, never more than
        the bound ahead of the tick), without the empty receive that would find no more;
        a child not there yet costs one call that finds nothing."""
        bus = self.bus
        if time_s is None:
            self._call(lambda: bus.poll(0.0))
            return
        limit = time_s
        schedule = self._schedule
        if schedule is not None:
            epoch_s, period_s, lead_s, max_ahead_s = schedule
            due_s = ((time.monotonic() - epoch_s + lead_s) // period_s) * period_s
            if due_s > limit:
                limit = min(due_s, time_s + max_ahead_s)
        limit -= 1e-9  # the two processes' sums of periods may differ in the last bit
        try:  # _call written out: no closure per tick
            while self._step_s < limit and bus.poll(0.0, 1):
                pass
        except can.CanError as e:
            raise self._ended(e) from e

    def fixture(self, action: str, params: dict) -> None:
        """Send a fixture action; the child applies it before its next step."""
        self._call(lambda: self.bus.send_packet(b"X", payload=json.dumps([action, dict(params)]).encode()))

    def close(self) -> None:
        """Ask the child to quit, close the socket, wait for it (kill it after
        :data:`EXIT_TIMEOUT_S`); idempotent."""
        proc = getattr(self, "_proc", None)
        if not self._quit_sent and proc is not None and proc.poll() is None:
            self._quit_sent = True
            try:
                self._sock.send(pack_packet(b"Q"))
            except OSError:
                pass  # the child is gone already
        self._sock.close()
        if proc is not None:
            try:
                proc.wait(EXIT_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def _error_payload(err: BaseException) -> bytes:
    """What crosses for the child's error: its class's name and its message."""
    return json.dumps({"type": type(err).__name__, "message": str(err)}).encode()


def _child_error(payload) -> BaseException:
    """The child's error as the in-process rig would have raised it: the same class when it is
    one of :mod:`drivers.errors` or a builtin exception, else :class:`RigProcessError`."""
    try:
        d = json.loads(bytes(payload))
        name, message = str(d["type"]), str(d["message"])
    except (ValueError, KeyError, TypeError) as e:
        return RigProcessError(f"the simulated rig's process failed (its error did not cross: {e})")
    cls = getattr(drivers.errors, name, None) or getattr(builtins, name, None)
    if isinstance(cls, type) and issubclass(cls, Exception):
        try:
            return cls(message)
        except Exception:  # noqa: BLE001 - a class that takes other arguments: the text below
            pass
    return RigProcessError(f"the simulated rig's process failed: {name}: {message}")


# -- the child ------------------------------------------------------------------------------
class _Child:
    """The simulated rig's side: builds the rig, answers services, steps on the shared clock."""

    def __init__(self, sock: socket.socket):
        self.sock = sock
        self.link = SocketBus(sock, "rig process (child)", on_packet=self._on_packet)
        self.rig: SimulatedRig | None = None
        self.relay = None
        self.settings: RigProcessSettings | None = None
        self.start: tuple[float, float] | None = None
        self.quit = False
        self.serviced = False
        self.loop_s = 0.0  # the loop's latest tick (K), s

    def _on_packet(self, kind: bytes, payload: memoryview) -> None:
        if kind == b"C":
            self.settings = RigProcessSettings.from_json(payload)
        elif kind == b"K":
            self.loop_s = _TICK.unpack_from(payload)[0]
        elif kind == b"S":
            self.start = _START.unpack_from(payload)
        elif kind == b"X":
            action, params = json.loads(bytes(payload))
            self._forward_in()  # frames sent before the action come first
            self.rig.fixture(action, **params)
        elif kind == b"V":
            self.serviced = True
        elif kind == b"Q":
            self.quit = True
            self._final_frames()
        else:
            raise RigProcessError(f"unknown packet {kind!r} from the control loop")

    def _final_frames(self) -> None:
        """The loop's frames sent before its quit (a final stop's) reach the rig: its ECUs take
        them in at the rig's time, as at the start of a step (no time passes)."""
        if self.rig is None:
            return
        self._forward_in()
        now = self.rig.now_s()
        for ecu in (self.rig.motor_ecu, self.rig.strut_ecu):
            if ecu is not None:
                ecu.process(now)

    def _forward_in(self) -> None:
        """The loop's frames onto the rig's in-process bus."""
        send = self.relay.send
        for msg in self.link.take_received():
            send(msg)

    def _advance(self, done: int, target: int, period_s: float) -> None:
        """Advance the rig from step ``done`` to step ``target``, the loop's frames first. One
        step is one ``advance_to``. A catch-up (a child the machine descheduled, more than one
        step due) goes tick by tick, each frame taken in before the step after the loop's tick
        that sent it (its timestamp, s, the loop's time), as in lock-step: the drives see the
        master's heartbeats and the commands at their own times, not the whole gap after all
        of them (a catch-up of more than the heartbeat timeout, 0.35 s, would report the
        heartbeat lost)."""
        rig = self.rig
        if target <= done + 1:
            self._forward_in()
            rig.advance_to(target * period_s)
            return
        frames = self.link.take_received()
        send = self.relay.send
        i, n = 0, len(frames)
        for k in range(done + 1, target):
            sent_by_s = (k - 1) * period_s + 1e-9  # the frames of the loop's ticks before step k
            while i < n and frames[i].timestamp <= sent_by_s:
                send(frames[i])
                i += 1
            rig.advance_to(k * period_s)
        while i < n:  # the rest (the loop's latest ticks, frames without its time) at the last step
            send(frames[i])
            i += 1
        rig.advance_to(target * period_s)

    def build(self) -> None:
        while self.settings is None and not self.quit:
            self.link.poll(None)
        if self.quit:
            return
        settings = self.settings
        if settings.realtime_priority is not None and hasattr(os, "sched_setscheduler"):
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(settings.realtime_priority)))
            except OSError:
                pass  # not permitted: the parent has said so already for the loop
        channel = f"rig-process-{uuid.uuid4().hex[:12]}"
        self.rig = SimulatedRig(can_channel=channel, **settings.rig_kwargs)
        self.relay = open_bus(LOCAL_INTERFACE, channel, None)
        if settings.fault_specs:
            install_faults(self.rig, list(settings.fault_specs), settings.fault_seed)
        self.rig.daq.start()
        truth = self.rig.plant.truth() if self.rig.plant_kind != "rig" else None
        ready = {"daq_start_time_s": self.rig.daq.start_time_s,
                 "truth_names": list(truth) if truth is not None else None, "truth": truth}
        self.truth_names = ready["truth_names"]
        gc.collect()
        gc.freeze()  # the rig's objects out of the collector's way while it steps
        self.link.send_packet(b"R", payload=json.dumps(ready).encode())

    def set_up(self) -> None:
        """Answer the loop's set-up services until it sends the start."""
        rig = self.rig
        while self.start is None and not self.quit:
            self.link.poll(None)
            self._forward_in()
            if self.serviced:
                self.serviced = False
                if rig.motor_ecu is not None:
                    rig.motor_ecu.process(rig.now_s())
                self.link.send_packet(FRAMES_PACKET, list(drain(self.relay, "simulated rig process")))

    def run(self) -> None:
        """Step the rig on the shared clock until the loop quits or goes away: each step at
        its tick's time less the lead, never beyond the loop's latest tick plus the allowed
        lead in simulated time; a late step catches up with the wall clock."""
        epoch_s, period_s = self.start
        lead_s = self.settings.lead_s
        ahead_steps = int(round(self.settings.max_ahead_s / period_s))
        rig, link, relay = self.rig, self.link, self.relay
        monotonic = time.monotonic
        truth_names = self.truth_names
        done = 0  # steps taken
        while not self.quit:
            link.poll(0.0)
            if self.quit:
                return
            allowed = int(round(self.loop_s / period_s)) + ahead_steps
            due = int((monotonic() - epoch_s + lead_s) / period_s)
            target = min(due, allowed)
            if target <= done:
                if done + 1 > allowed:
                    link.poll(None)  # the loop is behind: wait for its next tick
                else:
                    # a wait on the socket (the loop's packet of each tick wakes it) until the
                    # next step: a sleep instead measured p99 344 against 90 us of the loop's
                    # lateness in one quiet A/B pair (docs/benchmarks.md, session 8): kept as it was
                    link.poll(max(0.0, epoch_s + (done + 1) * period_s - lead_s - monotonic()))
                continue
            self._advance(done, target, period_s)
            done = target
            block = rig.daq.read()
            payload = [STEP_HEADER.pack(rig.now_s(), block.first_sample_index, block.n_samples,
                                        block.overrun),
                       np.ascontiguousarray(block.volts, dtype="<f8").tobytes()]
            if truth_names:
                truth = rig.plant.truth()
                payload.append(np.array([truth[n] for n in truth_names], dtype="<f8").tobytes())
            link.send_packet(b"T", list(drain(relay, "simulated rig process")), b"".join(payload))


def child_main(fd: int) -> int:
    """The child's entry: serve the rig on the socket ``fd`` until quit or EOF; 0 on a quit."""
    sock = socket.socket(fileno=fd)
    child = _Child(sock)
    try:
        child.build()
        if not child.quit:
            child.set_up()
        if not child.quit:
            child.run()
        return 0
    except can.CanError as err:
        # the loop closed its end (exited, was killed): nothing to tell anyone; else (a packet
        # that does not unpack, one too large) the loop gets the cause while the socket works
        try:
            sock.send(pack_packet(b"E", payload=_error_payload(err)))
        except OSError:
            pass
        return 3
    except BaseException as err:  # noqa: BLE001 - every failure goes back to the loop as one packet
        try:
            sock.send(pack_packet(b"E", payload=_error_payload(err)))
        except OSError:
            pass
        return 1
    finally:
        if child.rig is not None:
            child.rig.close()
        sock.close()


if __name__ == "__main__":
    sys.exit(child_main(int(sys.argv[1])))
