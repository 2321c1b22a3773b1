"""The simulated rig behind the wire: the plant, the ECUs on an in-process python-can bus
(:class:`drivers.can_bus.LocalBus`, the virtual bus's semantics without its copies), the
simulated DAQ device, and the virtual clock, advanced in lock-step with the control loop.

Nothing here reads the wall clock: for a given seed a run is bit-for-bit repeatable.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

from drivers.can_bus import LOCAL_INTERFACE, open_bus
from sim_backend.canopen_drive import SimCanopenDrive
from sim_backend.daq import SimSensor, SimulatedDaq
from sim_backend.ecus import SimMotorEcu, SimStrutEcu, SimVehicleStrutEcu
from sim_backend.params import load_rig_params
from sim_backend.plant import RigPlant
from sim_backend.roads import RoadProfile
from sim_backend.vehicle import VehiclePlant
from sim_backend.vehicle_params import load_vehicle_params

STANDARD_GRAVITY_MPS2 = 9.80665

#: The plants the simulated backend can stand in for: the 1:10 rig (``sim_backend/plant.py``),
#: the full-scale three-DOF variable-stiffness car and the linear two-DOF car
#: (``sim_backend/vehicle.py``).
PLANT_KINDS = ("rig", "full_scale", "two_dof")

#: Which plant output each accelerometer channel measures.
ACCEL_SOURCES = {
    "body": "body_accel_mps2",
    "wheel": "wheel_accel_mps2",
    "road": "road_accel_mps2",
}

#: Row of each plant output in the array of :meth:`RigPlant.advance`.
_ADVANCE_ROWS = {"body_accel_mps2": 0, "wheel_accel_mps2": 1, "road_accel_mps2": 2}


@dataclass(frozen=True)
class SimDeviceSettings:
    """Node id and timing of one simulated ECU (``drive_period_s``: the rig strut's StrutDrive
    frame, s; ``None``: the DBC's period); the road motor's protocol (``"canopen"``: a CiA 402
    drive, :class:`~sim_backend.canopen_drive.SimCanopenDrive`, with its EDS, gear ratio and
    encoder counts)."""

    node_id: int
    status_period_s: float
    command_timeout_s: float
    drive_period_s: float | None = None
    protocol: str = "rig-dbc"
    eds_file: str | None = None
    gear_ratio: float = 49.0
    encoder_counts_per_rev: int = 4000


class VirtualClock:
    """Simulated time, counted in whole plant substeps so it never drifts.

    Parameters
    ----------
    step_rate_hz : float
        Plant integration rate, Hz: one tick of this clock.
    """

    def __init__(self, step_rate_hz: float):
        self.step_rate_hz = float(step_rate_hz)
        self.steps = 0

    def now_s(self) -> float:
        """Simulated time since the start, s."""
        return self.steps / self.step_rate_hz


class SimulatedRig:
    """The plant with its simulated ECUs and DAQ device.

    Parameters
    ----------
    can_channel : str
        Channel of the in-process bus (:class:`drivers.can_bus.LocalBus`) the ECUs listen on.
    motor, strut : SimDeviceSettings
        The simulated road-motor and control-strut ECUs.
    daq_channel_names : sequence of str
        DAQ channels in row order; each must be a key of :data:`ACCEL_SOURCES`.
    daq_sample_rate_hz : float
        DAQ sample rate per channel, Hz.
    sensors : sequence of SimSensor
        The simulated accelerometers (sensitivity, bias, noise), one per channel.
    daq_range_v : float
        DAQ input range, +-V.
    seed : int
        Seed of every random source (sensor noise).
    plant_overrides : mapping of str to float, optional
        Parameters overriding ``sim_backend/rig_params.yaml`` (plant ``"rig"``) or
        ``sim_backend/vehicle_params.yaml`` (the vehicle plants).
    plant_kind : str
        One of :data:`PLANT_KINDS`. The vehicle plants have no road motor (their road is a
        profile played by the ``"road"`` fixture) and a strut that also takes setpoints for
        its force elements (:class:`~sim_backend.ecus.SimVehicleStrutEcu`).
    force_elements : str
        The full-scale plant's force elements, one of
        :data:`sim_backend.vehicle.FORCE_ELEMENTS`.
    """

    def __init__(
        self,
        *,
        can_channel: str,
        motor: SimDeviceSettings,
        strut: SimDeviceSettings,
        daq_channel_names: Sequence[str],
        daq_sample_rate_hz: float,
        sensors: Sequence[SimSensor],
        daq_range_v: float,
        seed: int,
        plant_overrides: Mapping[str, float] | None = None,
        plant_kind: str = "rig",
        force_elements: str = "none",
    ):
        unknown = [n for n in daq_channel_names if n not in ACCEL_SOURCES]
        if unknown:
            raise ValueError(f"the simulated rig has no accelerometer for channel(s) {unknown}")
        if plant_kind not in PLANT_KINDS:
            raise ValueError(f"unknown plant {plant_kind!r}; expected one of {PLANT_KINDS}")
        self.plant_kind = plant_kind
        if plant_kind == "rig":
            self.params = load_rig_params(dict(plant_overrides or {}))
            self.plant = RigPlant(self.params)
        else:
            self.params = load_vehicle_params(dict(plant_overrides or {}))
            self.plant = VehiclePlant(self.params, kind=plant_kind, force_elements=force_elements)
        self.plant.reset_to_equilibrium()
        self.clock = VirtualClock(self.plant.integration_rate_hz)
        self._rows = [_ADVANCE_ROWS[ACCEL_SOURCES[n]] for n in daq_channel_names]
        self._row_index = np.array(self._rows, dtype=np.int64)
        # the 1:10 rig's plant and DAQ run a tick in one compiled call (RigPlant.advance_sampled)
        self._sampled = hasattr(self.plant, "advance_sampled")
        self._daq_rate_hz = float(daq_sample_rate_hz)
        self._samples_taken = 0
        # sample k is the plant's state after the substep at which the count reaches k + 1
        # (advance_to), at (k + 1) / rate when the rates divide: its time stamp says so
        self.daq = SimulatedDaq(
            list(daq_channel_names), daq_sample_rate_hz, list(sensors), seed=seed, range_v=daq_range_v,
            start_time_s=1.0 / daq_sample_rate_hz,
        )
        self._buses = []
        if plant_kind == "rig" and motor.protocol == "canopen":
            self.motor_ecu = SimCanopenDrive(
                self._bus(can_channel), self.plant, motor.node_id, eds_path=motor.eds_file,
                gear_ratio=motor.gear_ratio, encoder_counts_per_rev=motor.encoder_counts_per_rev,
                peak_torque_nm=self.params.motor_peak_torque_nm)
            strut_ecu_class = SimStrutEcu
        elif plant_kind == "rig":
            self.motor_ecu = SimMotorEcu(
                self._bus(can_channel), self.plant, node_id=motor.node_id,
                status_period_s=motor.status_period_s, command_timeout_s=motor.command_timeout_s,
                peak_torque_nm=self.params.motor_peak_torque_nm)
            strut_ecu_class = SimStrutEcu
        else:
            self.motor_ecu = None
            strut_ecu_class = SimVehicleStrutEcu
        self.strut_ecu = strut_ecu_class(
            self._bus(can_channel), self.plant, node_id=strut.node_id,
            status_period_s=strut.status_period_s, command_timeout_s=strut.command_timeout_s,
            drive_period_s=strut.drive_period_s)
        self._ecus = tuple(e for e in (self.motor_ecu, self.strut_ecu) if e is not None)
        #: Called with the rig after every :meth:`advance_to` that let time pass, once the ECUs
        #: have sent their statuses: a test or the fault campaign reads the plant's truth and
        #: the ECUs' states from outside (an observer must not change the simulated world).
        self.step_observers: list[Callable[[SimulatedRig], None]] = []

    def _bus(self, channel: str):
        bus = open_bus(LOCAL_INTERFACE, channel, None)
        self._buses.append(bus)
        return bus

    def now_s(self) -> float:
        """Simulated time, s."""
        return self.clock.now_s()

    def advance_to(self, time_s: float) -> None:
        """Run the simulated world up to ``time_s``: the ECUs take the commands on the bus,
        the plant integrates, the DAQ device samples, the ECUs send their statuses; then each
        of :attr:`step_observers` is called with the rig (not when ``time_s`` is not ahead)."""
        target_steps = int(round(time_s * self.clock.step_rate_hz))
        if target_steps <= self.clock.steps:
            return
        now = self.clock.now_s()
        for ecu in self._ecus:
            ecu.process(now)
        first = self.clock.steps + 1
        # the sample count after plant step s is int(s * ratio); each new sample holds the
        # plant's accelerations after the substep at which the count reaches it
        ratio = self._daq_rate_hz / self.clock.step_rate_hz
        if ratio == 1.0 and self._sampled:  # a sample per substep: plant and DAQ in one call
            n = target_steps - self.clock.steps
            self.clock.steps = target_steps  # as below: the clock is ahead when the DAQ samples
            self._samples_taken += n
            self.plant.advance_sampled(n, self.daq, self._row_index, STANDARD_GRAVITY_MPS2)
        else:
            accel = self.plant.advance(target_steps - self.clock.steps)[self._rows]
            self.clock.steps = target_steps
            if ratio == 1.0:
                rows = accel
            else:
                counts = (np.arange(first, target_steps + 1) * ratio).astype(np.int64)
                due = np.diff(counts, prepend=self._samples_taken)
                rows = np.repeat(accel, due, axis=1)
            self._samples_taken += rows.shape[1]
            if rows.shape[1]:
                self.daq.append_accel_g(rows / STANDARD_GRAVITY_MPS2)
        now = self.clock.now_s()
        for ecu in self._ecus:
            ecu.process(now)
        for observer in self.step_observers:
            observer(self)

    # -- the drop-test fixture --------------------------------------------------------------
    def fixture(self, action: str, **params) -> None:
        """Act on the rig as the operator would: ``"lift"`` (``height_m``) or ``"release"``;
        on a vehicle plant ``"road"`` (the fields of a :class:`sim_backend.roads.RoadProfile`)
        starts that road profile now."""
        if action == "road":
            if self.plant_kind == "rig":
                raise ValueError("the 1:10 rig's road is its slider-crank: road profiles need a "
                                 "vehicle model (sim.model: full_scale or two_dof)")
            self.plant.set_road(RoadProfile(**params), self.plant.time_s)
        elif action == "lift":
            self.plant.hold_lifted(float(params["height_m"]))
        elif action == "release":
            self.plant.release()
        else:
            raise ValueError(f"unknown fixture action {action!r}")

    def close(self) -> None:
        """Shut the simulated buses down (idempotent)."""
        for bus in self._buses:
            bus.shutdown()
        self._buses.clear()
