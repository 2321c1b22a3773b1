"""The ``sim`` backend: the simulated rig (``sim_backend``) behind an in-process python-can bus
(:class:`drivers.can_bus.LocalBus`: the same drivers, the same ``can.Message`` frames, no copies),
or, for a wall-clock run (``sim.process``, docs/sim-process.md), in a process of its own behind a
socket bus (:class:`sim_backend.rig_process.RigProcess`).

Registered under the name ``sim`` in :data:`rig.run.backends.BACKENDS` and imported only when a
run asks for it, so the lab PC's hardware runs never load the simulator.
"""

from __future__ import annotations

import os
import time
import uuid

from drivers.can_bus import LOCAL_INTERFACE, open_bus
from rig.config import FORCE_ELEMENTS, RigConfig
from rig.errors import BackendUnavailable
from rig.run.backends import (STANDARD_COMMANDS, STANDARD_MEASUREMENTS, VEHICLE_MEASUREMENTS, Backend,
                              WallPacer)
from sim_backend.daq import SimSensor
from sim_backend.faults import install_faults
from sim_backend.rig_process import RigProcess, RigProcessSettings, max_ahead_for
from sim_backend.simulated_rig import SimDeviceSettings, SimulatedRig
from sim_backend.vehicle_params import design_control_mass_ratio, design_motion_ratio, load_vehicle_params

#: The estimator each simulated vehicle model offers for the quantities its sensors do not
#: measure (``Backend.estimator``; built by :func:`rig.run.cases.make_controller`).
SIM_ESTIMATORS: dict[str, str] = {
    "two_dof": "controllers.estimation:LinearQuarterCarEstimator",
    "full_scale": "controllers.estimation:BodyStateObserver",
}



class SimBackend(Backend):
    """The simulated rig (``sim_backend``) behind an in-process python-can bus (``LocalBus``)."""

    name = "sim"
    clock_kind = "virtual"
    #: The wall-clock pacer of a ``--realtime`` run (``rig bench`` counts the loop thread's CPU
    #: with a subclass).
    pacer_class = WallPacer

    def __init__(self, config: RigConfig):
        super().__init__(config)
        self._setup_waited_s = 0.0  # set-up time the bus services stood for, s (_setup_wait_clock)
        self.realtime = config.sim.realtime
        if self.realtime:
            self.clock_kind = "wall"
        #: The simulated rig runs in a process of its own (``sim.process``; wall-clock runs only).
        self.separate = config.sim.separate_process
        self._process: RigProcess | None = None
        self._now_s = 0.0  # the loop's time in split mode: the latest tick advanced to, s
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

    def _rig_kwargs(self) -> dict:
        """The simulated rig's settings from the config (``SimulatedRig``'s keywords but the
        channel; picklable, for the separate process too)."""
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
        return dict(
            motor=SimDeviceSettings(dev.road_motor.node_id, dev.road_motor.status_period_s,
                                    dev.road_motor.command_timeout_s, protocol=dev.road_motor.protocol,
                                    eds_file=dev.road_motor.eds_file, gear_ratio=dev.road_motor.gear_ratio,
                                    encoder_counts_per_rev=dev.road_motor.encoder_counts_per_rev),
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

    def _open_bus(self):
        cfg = self.config
        if self.separate:
            return self._open_process()
        self.rig = SimulatedRig(can_channel=self.can_channel, **self._rig_kwargs())
        self.rig.step_observers.extend(self._step_observers)
        try:
            if cfg.sim.faults:
                self.faults = install_faults(self.rig, [f.spec() for f in cfg.sim.faults], cfg.sim.seed)
            if self.realtime:
                self._pacer = self.pacer_class()
            return open_bus(LOCAL_INTERFACE, self.can_channel, None)
        except BaseException:
            self.rig.close()  # its buses
            raise

    def _open_process(self):
        """Start the simulated rig's process; the drivers get its socket bus."""
        cfg = self.config
        timeouts_s = (cfg.devices.road_motor.command_timeout_s, cfg.devices.control_strut.command_timeout_s)
        settings = RigProcessSettings(rig_kwargs=self._rig_kwargs(),
                                      fault_specs=tuple(f.spec() for f in cfg.sim.faults),
                                      fault_seed=cfg.sim.seed, max_ahead_s=max_ahead_for(timeouts_s),
                                      realtime_priority=cfg.control.realtime_priority)
        self._process = RigProcess(settings, self.channel_names, cfg.daq.sample_rate_hz,
                                   debug=bool(os.environ.get("RIG_DEBUG")))
        self._pacer = self.pacer_class()
        return self._process.bus

    def _open_daq(self):
        if self._process is not None:
            return self._process.daq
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
        if self.separate:
            raise BackendUnavailable(
                "the simulated rig runs in a process of its own (sim.process: "
                f"{self.config.sim.process}, sim.realtime: true): its steps cannot be observed from "
                "the loop's process; use sim.process: inline")
        self._step_observers.append(observer)
        if self.rig is not None:
            self.rig.step_observers.append(observer)

    def now_s(self) -> float:
        if self._process is not None:
            return self._now_s
        return self.rig.now_s()

    #: Set-up time one service of the bus stands for, s: a silent simulated drive's 2 s boot-up
    #: wait is 2000 services, not 2 s of real time (the run's clock does not move during set-up).
    SETUP_SERVICE_S = 0.001

    def _setup_wait_clock(self) -> float:
        return self._setup_waited_s

    def _service_bus(self) -> None:
        # the set-up's exchanges (CANopen SDO, boot-up) take no simulated time
        self._setup_waited_s += self.SETUP_SERVICE_S
        if self._process is not None:
            self._process.flush()
            self._process.service()
            return
        if self.rig.motor_ecu is not None:
            self.rig.motor_ecu.process(self.rig.now_s())

    def _advance_to(self, time_s: float) -> float:
        process = self._process
        if process is not None:
            # the tick's frames go out in one packet with the tick the loop waits for; the child
            # steps on the shared clock, up to a little ahead of that tick
            process.flush(time_s)
            lateness = self._pacer.wait_until(time_s)
            self._now_s = time_s
            process.receive(time_s)
            return lateness
        self.rig.advance_to(time_s)
        if self._pacer is not None:
            return self._pacer.wait_until(time_s)
        return 0.0

    def _start_clock_internal(self) -> None:
        if self._pacer is not None:
            self._pacer.restart()
        if self._process is not None:
            # tick 0 on CLOCK_MONOTONIC (time.monotonic), which the child shares: the pacer's
            # perf_counter is the same clock on Linux, read just before
            self._process.start(time.monotonic(), 1.0 / self.config.control.rate_hz)

    def fixture(self, action: str, **params) -> None:
        if self._process is not None:
            self._process.fixture(action, params)
            return
        self.rig.fixture(action, **params)

    def truth(self) -> dict[str, float] | None:
        if self.model_name == "rig":
            return None
        if self._process is not None:
            # the child's step at the loop's tick, not one it took ahead of the loop
            return self._process.truth_at(self._now_s)
        return self.rig.plant.truth()

    def run_metadata(self) -> dict[str, str]:
        """``sim_process`` (``inline`` or ``separate``) for a wall-clock run (a virtual-clock run
        is always inline, and its log stays as it was)."""
        if not self.realtime:
            return {}
        return {"sim_process": "separate" if self.separate else "inline"}

    def estimator_options(self) -> dict[str, float]:
        if self.model_name != "full_scale":
            return {}  # the two-DOF car's travel sensor measures the deflection itself
        # the full-scale car's travel sensor measures along its inclined strut:
        # ls' = ratio (zs' - zu') + dls/dd d' at the design point
        params = load_vehicle_params(dict(self.config.sim.plant))
        return {"motion_ratio": design_motion_ratio(params),
                "control_mass_ratio": design_control_mass_ratio(params)}

    def _close_internal(self) -> None:
        if self._process is not None:
            self._process.close()
        if self.rig is not None:
            self.rig.close()
