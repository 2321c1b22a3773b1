"""Backends: what the engine runs against, chosen by name from config (``backend: sim``).

A backend opens the CAN bus and the DAQ stream and advances time; everything above the wire
(the CAN network, the device drivers, the accelerometer scaling) is built here the same way for
every backend. Backends are registered by name and imported lazily, like python-can's
interfaces; third-party packages add more through the entry-point group
``quarter_car_rig.backends`` (``name = "package.module:Class"``).

Each backend implements one hook for time, :meth:`Backend._advance_to`: the simulated rig
integrates the plant up to the next tick (optionally paced to the wall clock); the hardware
sleeps until the tick's absolute deadline.
"""

from __future__ import annotations

import sys
import time
import uuid
from abc import ABC, abstractmethod

from drivers.can_bus import open_bus
from drivers.daq.accel import AccelerometerScaling
from drivers.motor import RoadMotorDriver
from drivers.network import CanNetwork
from drivers.strut import ControlStrutDriver, StrutDriveMonitor, StrutTravelMonitor
from rig.config import FORCE_ELEMENTS, RigConfig
from rig.errors import BackendUnavailable
from rig.run.registry import Registry
from sim_backend.vehicle_params import design_control_mass_ratio, design_motion_ratio, load_vehicle_params

ENTRY_POINT_GROUP = "quarter_car_rig.backends"

BACKENDS: dict[str, str] = {
    "sim": "rig.run.backends:SimBackend",
    "hardware": "rig.run.backends:HardwareBackend",
}

#: Measurements every backend provides to controllers (see controllers/base.py).
STANDARD_MEASUREMENTS = (
    "body_accel_g",
    "wheel_accel_g",
    "road_accel_g",
    "strut_position_m",
    "strut_velocity_mps",
    "strut_force_n",
    "crank_angle_rad",
    "crank_speed_rad_s",
)
STANDARD_COMMANDS = ("strut.mode", "strut.position_m")

#: What each simulated model adds to (or takes from) the standard interfaces.
VEHICLE_MEASUREMENTS = ("suspension_travel_m", "vertical_force_n")

#: The estimator each simulated vehicle model offers for the quantities its sensors do not
#: measure (``Backend.estimator``; built by :func:`rig.run.cases.make_controller`).
SIM_ESTIMATORS: dict[str, str] = {
    "two_dof": "controllers.estimation:LinearQuarterCarEstimator",
    "full_scale": "controllers.estimation:BodyStateObserver",
}


class Backend(ABC):
    """The rig as the engine sees it.

    Attributes set by :meth:`open`: ``network`` (:class:`drivers.network.CanNetwork`),
    ``motor``, ``strut`` (device drivers), ``daq`` (an
    :class:`drivers.daq.stream.AnalogInputStream`), ``scalings`` (one
    :class:`AccelerometerScaling` per DAQ channel).
    """

    name = ""
    clock_kind = "wall"
    provided_measurements = STANDARD_MEASUREMENTS
    provided_commands = STANDARD_COMMANDS
    #: The plant behind the wire: ``"rig"`` (the 1:10 rig) or a simulated vehicle model.
    model_name = "rig"
    #: Devices: the road motor and the control mass exist on the rig; the vehicle models have a
    #: travel sensor and force elements instead of a motor (two_dof: no control mass either).
    has_road_motor = True
    has_control_mass = True
    has_strut_travel = False
    #: The control strut reports its actuator current (``StrutDrive``): the 1:10 rig's strut.
    has_strut_drive = True
    #: Hydraulic actuators fitted (``"vertical"``, ``"horizontal"``).
    fitted_valves: tuple[str, ...] = ()
    #: The estimator (``"package.module:Class"``) the backend offers a law that needs
    #: quantities no sensor measures, built with :meth:`estimator_options`; ``None``: none.
    estimator: str | None = None

    def __init__(self, config: RigConfig):
        self.config = config
        self.motor = None
        self.strut_travel = None
        self.strut_drive = None
        self.channel_names = tuple(c.name for c in config.daq.channels)
        self.scalings = tuple(
            AccelerometerScaling(c.sensitivity_v_per_g, c.bias_v) for c in config.daq.channels
        )
        self._opened = False
        self._closed = False

    # -- lifecycle --------------------------------------------------------------------------
    def open(self) -> None:
        """Open bus and DAQ, build the drivers, start the acquisition."""
        dev = self.config.devices
        self.bus = self._open_bus()
        try:
            self.network = CanNetwork(self.bus, self.now_s, heartbeat_period_s=dev.heartbeat_period_s)
            if self.has_road_motor:
                self.motor = RoadMotorDriver(
                    self.network, node_id=dev.road_motor.node_id,
                    status_timeout_s=dev.road_motor.status_timeout_s)
            self.strut = ControlStrutDriver(
                self.network, node_id=dev.control_strut.node_id,
                status_timeout_s=dev.control_strut.status_timeout_s)
            if self.has_strut_travel:
                self.strut_travel = StrutTravelMonitor(
                    self.network, node_id=dev.control_strut.node_id,
                    status_timeout_s=dev.control_strut.status_timeout_s)
            if self.has_strut_drive and dev.control_strut.reports_current:
                self.strut_drive = StrutDriveMonitor(
                    self.network, node_id=dev.control_strut.node_id,
                    status_timeout_s=dev.control_strut.drive_status_timeout_s)
            self.daq = self._open_daq()
            self.daq.start()
        except BaseException:
            self.bus.shutdown()
            self._close_internal()
            raise
        self._opened = True

    def close(self) -> None:
        """Release everything (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._opened:
            try:
                self.daq.close()
            finally:
                self.bus.shutdown()
                self._close_internal()

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc is None:
            self.close()
            return
        try:
            self.close()
        except Exception as err:  # noqa: BLE001 - the run's own error stays the one the caller sees
            exc.add_note(f"closing the backend failed too: {err}")

    # -- time -------------------------------------------------------------------------------
    @abstractmethod
    def now_s(self) -> float:
        """Time since the start of the run on this backend's clock, s."""

    def advance_to(self, time_s: float) -> float:
        """Let time pass up to ``time_s`` (s since the start); return the lateness, s."""
        return self._advance_to(time_s)

    def start_clock(self) -> None:
        """Make now time 0 of the run (the engine calls this right before tick 0, after its
        set-up, so the set-up's duration is not counted as lateness)."""
        self._start_clock_internal()

    def _start_clock_internal(self) -> None:
        """The backend's hook for :meth:`start_clock` (the virtual clock needs nothing)."""

    @abstractmethod
    def _advance_to(self, time_s: float) -> float:
        """The backend's hook for :meth:`advance_to`."""

    # -- the hooks of a backend -------------------------------------------------------------
    @abstractmethod
    def _open_bus(self):
        """Return the rig-PC side python-can bus."""

    @abstractmethod
    def _open_daq(self):
        """Return the (not yet started) accelerometer stream."""

    def _close_internal(self) -> None:
        """Release the backend's own resources."""

    def truth(self) -> dict[str, float] | None:
        """The plant's true state for the run log's ``/sim/truth`` (simulated backends only;
        ``None`` on hardware). Controllers never see it."""
        return None

    def estimator_options(self) -> dict[str, float]:
        """Design constants of the sensors' installation an estimator needs (e.g. the travel
        sensor's motion ratio), as a lab engineer would measure them on the car; ``{}``: the
        estimator's defaults."""
        return {}

    def fixture(self, action: str, **params) -> None:
        """A fixture action of the drop test (``"lift"``, ``"release"``)."""
        raise BackendUnavailable(f"the {self.name} backend cannot perform the fixture action {action!r}")

    def observe_steps(self, observer) -> None:
        """Call ``observer`` after every step of simulated time (simulated backends only: see
        :meth:`SimBackend.observe_steps`)."""
        raise BackendUnavailable(f"the {self.name} backend has no simulated time to observe")


class _WallPacer:
    """Absolute-deadline pacing on the monotonic clock."""

    def __init__(self):
        self._t0 = time.perf_counter()

    def restart(self) -> None:
        """Make now time 0."""
        self._t0 = time.perf_counter()

    def now_s(self) -> float:
        return time.perf_counter() - self._t0

    def wait_until(self, time_s: float) -> float:
        while True:
            remaining = time_s - self.now_s()
            if remaining <= 0:
                return -remaining
            if remaining > 0.0002:
                time.sleep(remaining - 0.0001)


class SimBackend(Backend):
    """The simulated rig (``sim_backend``) behind a python-can ``virtual`` bus."""

    name = "sim"
    clock_kind = "virtual"

    def __init__(self, config: RigConfig):
        super().__init__(config)
        self.realtime = config.sim.realtime
        if self.realtime:
            self.clock_kind = "wall"
        self.can_channel = f"{config.can.channel}-{uuid.uuid4().hex[:12]}"
        self._pacer = None
        self.rig = None
        self.faults = None
        self._step_observers = []
        sim = config.sim
        self.model_name = sim.model
        self.estimator = SIM_ESTIMATORS.get(sim.model)
        if sim.model != "rig":
            self.has_road_motor = False
            self.has_control_mass = sim.model != "two_dof"
            self.has_strut_travel = True
            self.has_strut_drive = False
            measurements = STANDARD_MEASUREMENTS + VEHICLE_MEASUREMENTS
            if not self.has_control_mass:
                measurements = tuple(m for m in measurements if not m.startswith("strut_"))
            self.provided_measurements = tuple(m for m in measurements if not m.startswith("crank_"))
            if sim.model == "two_dof":
                self.provided_commands = ("strut.mode", "setpoint.modulation")
            else:
                self.fitted_valves, setpoint = FORCE_ELEMENTS[sim.force_elements]
                self.provided_commands = STANDARD_COMMANDS + ((setpoint,) if setpoint else ())

    def _open_bus(self):
        from sim_backend.daq import SimSensor
        from sim_backend.simulated_rig import SimDeviceSettings, SimulatedRig

        cfg = self.config
        dev = cfg.devices
        sensors = []
        for ch in cfg.daq.channels:
            true = cfg.sim.sensors.get(ch.name)
            sensors.append(SimSensor(
                sensitivity_v_per_g=ch.sensitivity_v_per_g,
                bias_v=true.bias_v if true else 0.0,
                noise_g_rms=true.noise_g_rms if true else 0.0,
            ))
        self.rig = SimulatedRig(
            can_channel=self.can_channel,
            motor=SimDeviceSettings(dev.road_motor.node_id, dev.road_motor.status_period_s,
                                    dev.road_motor.command_timeout_s),
            strut=SimDeviceSettings(dev.control_strut.node_id, dev.control_strut.status_period_s,
                                    dev.control_strut.command_timeout_s,
                                    dev.control_strut.drive_status_period_s),
            daq_channel_names=self.channel_names,
            daq_sample_rate_hz=cfg.daq.sample_rate_hz,
            sensors=sensors,
            daq_range_v=cfg.daq.range_v,
            seed=cfg.sim.seed,
            plant_overrides=cfg.sim.plant,
            plant_kind=cfg.sim.model,
            force_elements=cfg.sim.force_elements,
        )
        self.rig.step_observers.extend(self._step_observers)
        try:
            if cfg.sim.faults:
                from sim_backend.faults import install_faults

                self.faults = install_faults(self.rig, [f.spec() for f in cfg.sim.faults], cfg.sim.seed)
            if self.realtime:
                self._pacer = _WallPacer()
            return open_bus("virtual", self.can_channel, None, preserve_timestamps=True)
        except BaseException:
            self.rig.close()  # its virtual buses
            raise

    def _open_daq(self):
        return self.rig.daq

    def observe_steps(self, observer) -> None:
        """Call ``observer(rig)`` after every step of simulated time, before the engine reads the
        rig: ``rig`` is the :class:`sim_backend.simulated_rig.SimulatedRig` (its plant's truth,
        its ECUs' states, its clock ``rig.now_s()`` in s).

        Parameters
        ----------
        observer : callable(SimulatedRig)
            Called after each advance of simulated time (see
            :attr:`sim_backend.simulated_rig.SimulatedRig.step_observers`); it must not change
            the simulated world. May be added before or after :meth:`open`.
        """
        self._step_observers.append(observer)
        if self.rig is not None:
            self.rig.step_observers.append(observer)

    def now_s(self) -> float:
        return self.rig.now_s()

    def _advance_to(self, time_s: float) -> float:
        self.rig.advance_to(time_s)
        if self._pacer is not None:
            return self._pacer.wait_until(time_s)
        return 0.0

    def _start_clock_internal(self) -> None:
        if self._pacer is not None:
            self._pacer.restart()

    def fixture(self, action: str, **params) -> None:
        self.rig.fixture(action, **params)

    def truth(self) -> dict[str, float] | None:
        if self.model_name == "rig":
            return None
        return self.rig.plant.truth()

    def estimator_options(self) -> dict[str, float]:
        if self.model_name != "full_scale":
            return {}  # the two-DOF car's travel sensor measures the deflection itself
        # the full-scale car's travel sensor measures along its inclined strut:
        # ls' = ratio (zs' - zu') + dls/dd d' at the design point
        params = load_vehicle_params(dict(self.config.sim.plant))
        return {"motion_ratio": design_motion_ratio(params),
                "control_mass_ratio": design_control_mass_ratio(params)}

    def _close_internal(self) -> None:
        if self.rig is not None:
            self.rig.close()


class HardwareBackend(Backend):
    """The lab rig: a real CAN adapter (any python-can interface) and the NI USB-6251."""

    name = "hardware"
    clock_kind = "wall"

    def __init__(self, config: RigConfig):
        super().__init__(config)
        self._pacer = _WallPacer()

    def _open_bus(self):
        can_cfg = self.config.can
        return open_bus(can_cfg.interface, can_cfg.channel, can_cfg.bitrate)

    def _open_daq(self):
        from drivers.daq.nidaq import NidaqmxStream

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


_REGISTRY = Registry("backend", BACKENDS, ENTRY_POINT_GROUP)


def backend_names() -> list[str]:
    """Every registered backend name (built-in and from entry points)."""
    return _REGISTRY.names()


def load_backend_class(name: str):
    """Import the backend class registered under ``name`` (lazily)."""
    return _REGISTRY.load(name)


def make_backend(config: RigConfig) -> Backend:
    """The (unopened) backend the config names."""
    return load_backend_class(config.backend)(config)
