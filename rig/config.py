"""The rig's configuration: a YAML description of the rig, validated.

The complete default for the simulated rig ships in ``rig/default_config.yaml``. A user file
overrides parts of it (mappings merge key by key; scalars and lists replace). Files are read with
a ``yaml.SafeLoader`` (data, never code; :class:`ConfigLoader`) and validated with pydantic in
strict mode: unknown keys, out-of-range values and values of another type (``true`` or ``"1e1"``
for a number) are rejected with the key path, e.g. ``daq.sample_rate_hz: must be > 0``.
"""

from __future__ import annotations

import copy
import datetime
import functools
import importlib.resources
import json
from pathlib import Path
import errno
import os
import re
import stat
from typing import Annotated, Any, Literal

import yaml
from pydantic import (BaseModel, BeforeValidator, ConfigDict, Field, PrivateAttr, ValidationError,
                      ValidationInfo, field_validator, model_validator)

from drivers.protocol import frame_id, low_byte_clashes, message_names
from rig.errors import RigConfigError, UnknownName
from sim_backend.faults import FaultSpec, check_fault_fields
from sim_backend.params import load_rig_params, rig_param_names
from sim_backend.vehicle_params import load_vehicle_params, vehicle_param_names

REQUIRED_CHANNELS = ("body", "wheel", "road")

#: The simulated plants (``sim.model``) and the full-scale model's force elements
#: (``sim.force_elements``): the hydraulic actuators each variant fits, and the setpoint command
#: it takes. The one table the CLI, the backends and the compatibility check read.
MODELS = ("rig", "full_scale", "two_dof")
FORCE_ELEMENTS = {
    "none": ((), None),
    "hydraulic": (("vertical", "horizontal"), "setpoint.valve"),
    "hydraulic_vertical": (("vertical",), "setpoint.valve"),
    "hydraulic_horizontal": (("horizontal",), "setpoint.valve"),
    "mr": ((), "setpoint.damper"),
}


class _Strict(BaseModel):
    """Every config section: unknown keys refused, and each value taken as its own type only
    (pydantic's strict mode: no bool as a number, no string as a number or a bool; an int is
    still a float, since YAML writes ``10`` for ten)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


def _list_as_tuple(value):
    """A YAML list where the model keeps a tuple (strict mode takes only a tuple as one)."""
    return tuple(value) if isinstance(value, list) else value


#: A YAML list stored as a tuple; its items stay strict.
AsTuple = BeforeValidator(_list_as_tuple)


class CanConfig(_Strict):
    interface: str = Field(min_length=1)
    channel: str = Field(min_length=1)
    bitrate: int = Field(gt=0, le=8_000_000)


class DeviceConfig(_Strict):
    node_id: int = Field(ge=1, le=127)
    status_period_s: float = Field(gt=0, le=1.0)
    status_timeout_s: float = Field(gt=0, le=10.0)
    command_timeout_s: float = Field(gt=0, le=10.0)
    #: (timeout, period) field pairs: each status timeout must cover its frame's period.
    _timeouts = (("status_timeout_s", "status_period_s"),)

    @model_validator(mode="after")
    def _timeout_covers_period(self):
        for timeout, period in self._timeouts:
            if getattr(self, timeout) < getattr(self, period):
                raise ValueError(f"{timeout} must be at least {period}")
        return self


#: How the PC talks to the road motor (docs/can-protocol.md): ``rig-dbc``, the rig's own frame
#: contract (a gateway or custom firmware in front of the motor), or ``canopen``, the stock
#: SmartMotor as a CiA 402 drive.
MOTOR_PROTOCOLS = ("rig-dbc", "canopen")
#: The COB-IDs of a CANopen node (function codes: EMCY, TPDO1, TPDO2, RPDO1, RPDO2, SDO, heartbeat).
CANOPEN_FUNCTION_CODES = (0x080, 0x180, 0x280, 0x200, 0x300, 0x580, 0x600, 0x700)


class MotorConfig(DeviceConfig):
    max_torque_nm: float = Field(gt=0, le=10.0)
    protocol: Literal[MOTOR_PROTOCOLS] = "canopen"
    #: ``protocol: canopen``: the drive's EDS (``None``: ``drivers/smartmotor_cia402.eds``), motor
    #: revolutions per crank revolution, position counts per motor revolution.
    eds_file: str | None = Field(default=None, min_length=1)
    gear_ratio: float = Field(default=49.0, gt=0, le=1000.0)
    encoder_counts_per_rev: int = Field(default=4000, gt=0, le=1 << 24)
    #: ``protocol: canopen``: the identity (object 0x1018) ``rig check`` expects of the drive
    #: (``None``: read and shown, not compared).
    vendor_id: int | None = Field(default=None, ge=0, le=0xFFFFFFFF)
    product_code: int | None = Field(default=None, ge=0, le=0xFFFFFFFF)
    #: Set by ``rig run --reset-faults`` only (never from a file): the CANopen drive's fault
    #: reset at start-up (:func:`allow_drive_fault_reset`).
    _reset_faults: bool = PrivateAttr(default=False)


class StrutConfig(DeviceConfig):
    reports_current: bool = True
    drive_status_period_s: float = Field(gt=0, le=1.0)
    drive_status_timeout_s: float = Field(gt=0, le=10.0)
    _timeouts = (("status_timeout_s", "status_period_s"), ("drive_status_timeout_s", "drive_status_period_s"))


class DevicesConfig(_Strict):
    heartbeat_period_s: float = Field(gt=0, le=10.0)
    road_motor: MotorConfig
    control_strut: StrutConfig

    @model_validator(mode="after")
    def _distinct_nodes(self):
        motor, strut = self.road_motor.node_id, self.control_strut.node_id
        if motor == strut:
            raise ValueError("road_motor and control_strut need different node_id values")
        if self.road_motor.protocol == "canopen":
            strut_ids = {frame_id(m, strut): m for m in message_names() if m.startswith("Strut")}
            for code in CANOPEN_FUNCTION_CODES:
                if code + motor in strut_ids:
                    raise ValueError(
                        f"the CANopen road motor at node {motor} uses COB-ID 0x{code + motor:03X}, the "
                        f"control strut's {strut_ids[code + motor]} at node {strut}; choose other node ids")
            return self
        for a, fa, b, fb in low_byte_clashes({1: motor, 2: strut})[:1]:
            raise ValueError(
                f"node ids {motor} (road_motor) and {strut} (control_strut) give {a} 0x{fa:03X} and {b} "
                f"0x{fb:03X} the same low id byte, which the frames' CRC-8 covers; choose other node ids")
        return self


def _iso_date(value):
    """A calendar date: a YAML date (``2026-03-01``) or its ISO text (``"2026-03-01"``, as a run
    log's stored config gives it back); a date with a time of day, or any other text, is refused."""
    if isinstance(value, datetime.datetime):
        raise ValueError(f"must be a date without a time of day (YYYY-MM-DD), got {value.isoformat()}")
    if isinstance(value, str):
        if not re.fullmatch(r"\d{4}-\d{2}-\d{2}", value):
            raise ValueError(f"must be an ISO date YYYY-MM-DD, got {value[:40]!r}")
        try:
            return datetime.date.fromisoformat(value)
        except ValueError:
            raise ValueError(f"must be an ISO date YYYY-MM-DD, got {value!r} (no such day)") from None
    return value


#: A calendar date, ISO ``YYYY-MM-DD`` (strict otherwise: no number, no date with a time).
IsoDate = Annotated[datetime.date, BeforeValidator(_iso_date)]

#: Days past an accelerometer's ``calibration_due`` after which a hardware run is refused unless
#: ``safety.weakened_by`` says who runs it anyway and why (before that: a warning at start).
CALIBRATION_GRACE_DAYS = 30


class DaqChannelConfig(_Strict):
    """One DAQ channel (an accelerometer) and its calibration record (docs/daq.md, "Calibration
    records"): ``serial``, ``calibrated_on`` and ``calibration_due`` are optional; the sensitivity
    in use is ``sensitivity_v_per_g``."""

    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    physical_channel: str = Field(min_length=1)
    sensitivity_v_per_g: float = Field(gt=0, le=100.0)
    bias_v: float = Field(ge=-10.0, le=10.0)
    serial: str | None = Field(default=None, min_length=1, max_length=64)
    calibrated_on: IsoDate | None = None
    calibration_due: IsoDate | None = None

    @model_validator(mode="after")
    def _due_after_calibration(self):
        if self.calibrated_on is not None and self.calibration_due is not None \
                and self.calibration_due < self.calibrated_on:
            raise ValueError(f"calibration_due ({self.calibration_due}) is before calibrated_on "
                             f"({self.calibrated_on})")
        return self


#: The NI USB-6251's analog-input ranges, +-V: any other value would silently select the next
#: larger one on the device, while the simulated DAQ and the saturation check used the value.
USB6251_RANGES_V = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)


class CalibrationRecord(_Strict):
    """One accelerometer's entry in the calibration file ``daq.calibration_file`` (every key
    optional; given ones replace the channel's own in ``daq.channels[]``)."""

    serial: str | None = Field(default=None, min_length=1, max_length=64)
    sensitivity_v_per_g: float | None = Field(default=None, gt=0, le=100.0)
    calibrated_on: IsoDate | None = None
    calibration_due: IsoDate | None = None


class DaqConfig(_Strict):
    device: str = Field(min_length=1)
    #: A YAML file of calibration records by channel name (:func:`apply_calibration_file`),
    #: relative to the config file that names it.
    calibration_file: str | None = Field(default=None, min_length=1)
    sample_rate_hz: float = Field(gt=0, le=250_000)
    range_v: float = Field(gt=0, le=10.0)

    @field_validator("range_v")
    @classmethod
    def _a_range_of_the_device(cls, range_v):
        if range_v not in USB6251_RANGES_V:
            raise ValueError(f"must be one of the USB-6251's input ranges {list(USB6251_RANGES_V)} V, "
                             f"got {range_v:g}")
        return range_v
    terminal_config: Literal["differential", "rse", "nrse", "pseudo_differential"]
    channels: Annotated[tuple[DaqChannelConfig, ...], AsTuple]

    @field_validator("channels")
    @classmethod
    def _channels_complete(cls, channels):
        names = [c.name for c in channels]
        if len(set(names)) != len(names):
            raise ValueError(f"channel names must be unique, got {names}")
        missing = [n for n in REQUIRED_CHANNELS if n not in names]
        if missing:
            raise ValueError(f"missing accelerometer channel(s) {missing}; need {list(REQUIRED_CHANNELS)}")
        return channels


class ControlConfig(_Strict):
    rate_hz: float = Field(gt=0, le=20_000)
    #: SCHED_FIFO priority of a wall-clock loop (1..99); None: the default scheduler.
    realtime_priority: int | None = Field(default=None, ge=1, le=99)
    #: mlockall() during a wall-clock loop (no page faults on the loop's memory).
    lock_memory: bool = False


class LogConfig(_Strict):
    """The run log (``log``; docs/config.md)."""

    #: Where the run log is encoded, compressed and written (docs/run-log-format.md, *The
    #: writer process*): ``thread`` (a thread of the loop's process), ``process`` (a child
    #: process fed through a pipe), ``auto`` (``process`` on the wall clock, ``thread`` on the
    #: virtual clock).
    writer: Literal["auto", "thread", "process"] = "auto"

    def writer_for(self, wall_clock: bool) -> str:
        """The writer a run uses: ``"thread"`` or ``"process"`` (``auto`` resolved by the clock)."""
        if self.writer == "auto":
            return "process" if wall_clock else "thread"
        return self.writer


class SimSensorConfig(_Strict):
    noise_g_rms: float = Field(ge=0, le=10.0)
    bias_v: float = Field(ge=-10.0, le=10.0)


class SimFaultConfig(_Strict):
    """One injected fault of the simulated rig (``sim.faults[]``; kinds: sim_backend/faults.py)."""

    kind: str
    start_s: float = Field(ge=0, le=1e6)
    device: Literal["road_motor", "control_strut"] | None = None
    channel: str | None = None
    direction: Literal["tx", "rx", "both"] | None = None
    probability: float | None = Field(default=None, gt=0, le=1)
    delay_s: float | None = Field(default=None, gt=0, le=10)
    noise_g_rms: float | None = Field(default=None, gt=0, le=1000)
    fault_code: int | None = Field(default=None, ge=1, le=63)  # 6-bit FaultCode signal (docs/can-protocol.md)
    n_samples_lost: int | None = Field(default=None, ge=0, le=10_000_000)
    error_frames_per_s: float | None = Field(default=None, gt=0, le=100_000)
    level: Literal["high", "low"] | None = None
    force_n: float | None = Field(default=None, gt=0, le=1e6)
    noise_lsb: int | None = Field(default=None, ge=0, le=1000)  # accel_disconnected: DAQ codes of noise

    @model_validator(mode="after")
    def _fields_fit_the_kind(self):
        given = {k for k, v in self.model_dump().items() if v is not None and k not in ("kind", "start_s")}
        check_fault_fields(self.kind, given)
        return self

    def spec(self):
        """The :class:`sim_backend.faults.FaultSpec` this entry describes."""
        return FaultSpec(**self.model_dump(exclude_none=True))


class SimConfig(_Strict):
    seed: int = Field(ge=0, le=2**32 - 1)
    realtime: bool
    #: Where a wall-clock run's simulated rig runs (docs/sim-process.md): ``auto`` (a process
    #: of its own when ``realtime``), ``inline`` (the loop's process), ``separate``.
    process: Literal["auto", "inline", "separate"] = "auto"
    model: Literal[MODELS] = "rig"
    force_elements: Literal[tuple(FORCE_ELEMENTS)] = "none"
    plant: dict[str, float]
    sensors: dict[str, SimSensorConfig]
    faults: Annotated[tuple[SimFaultConfig, ...], AsTuple] = ()

    @field_validator("plant")
    @classmethod
    def _known_plant_parameters(cls, plant, info: ValidationInfo):
        model = info.data.get("model", "rig")
        if model == "rig":
            names, load, table = rig_param_names(), load_rig_params, "sim_backend/rig_params.yaml"
        else:
            names, load, table = vehicle_param_names(), load_vehicle_params, "sim_backend/vehicle_params.yaml"
        unknown = sorted(set(plant) - set(names))
        if unknown:
            raise ValueError(f"unknown plant parameter(s) {unknown} of the {model} model; see {table}")
        try:
            load(dict(plant))
        except (KeyError, ValueError) as err:
            raise ValueError(str(err).strip("'\"")) from None
        return plant

    @model_validator(mode="after")
    def _faults_fit_model(self):
        for i, fault in enumerate(self.faults):
            if fault.device == "road_motor" and self.model != "rig":
                raise ValueError(f"sim.faults.{i}.device: the {self.model} model has no road motor")
            if fault.kind == "strut_drive_overload" and self.model != "rig":
                raise ValueError(f"sim.faults.{i}.kind: the {self.model} model's strut reports no "
                                 "drive current (StrutDrive); strut_drive_overload needs sim.model rig")
        return self

    @model_validator(mode="after")
    def _process_fits_clock(self):
        if self.process == "separate" and not self.realtime:
            raise ValueError("sim.process: separate needs sim.realtime: true (a virtual-clock run steps "
                             "the plant in lock-step with the loop, in its process)")
        return self

    @property
    def separate_process(self) -> bool:
        """Whether the simulated rig runs in a process of its own (``sim.process``)."""
        return self.process == "separate" or (self.process == "auto" and self.realtime)

    @model_validator(mode="after")
    def _elements_fit_model(self):
        if self.force_elements != "none" and self.model != "full_scale":
            raise ValueError(f"sim.force_elements: {self.force_elements!r} needs sim.model full_scale "
                             f"(the {self.model} model has none)")
        return self


class SineTestConfig(_Strict):
    torque_nm: float = Field(gt=0, le=10.0)
    settle_s: float = Field(ge=0.1, le=60)
    lock_s: float = Field(ge=0, le=10)
    runup_s: float = Field(ge=0, le=120)
    duration_s: float = Field(gt=0, le=3600)
    rampdown_s: float = Field(ge=0, le=60)


class DropTestConfig(_Strict):
    height_m: float = Field(gt=0, le=0.2)
    settle_s: float = Field(ge=0.1, le=60)
    lock_s: float = Field(ge=0, le=10)
    lift_s: float = Field(ge=0, le=60)
    record_s: float = Field(gt=0, le=600)


class _ProfileTestConfig(_Strict):
    """A road profile driven over at a speed: what the bump and the hump share."""

    height_m: float = Field(gt=0, le=0.5)
    speed_mps: float = Field(gt=0, le=60)
    settle_s: float = Field(ge=0.1, le=60)
    lock_s: float = Field(ge=0, le=10)
    record_s: float = Field(gt=0, le=600)


class BumpTestConfig(_ProfileTestConfig):
    length_m: float = Field(gt=0, le=50)


class HumpTestConfig(_ProfileTestConfig):
    spread_m: float = Field(gt=0, le=50)


class RoadSineTestConfig(_Strict):
    amplitude_m: float = Field(gt=0, le=0.2)
    frequency_hz: float = Field(gt=0, le=200)
    settle_cycles: int = Field(ge=0, le=10_000)
    cycles: int = Field(ge=1, le=100_000)
    settle_s: float = Field(ge=0.1, le=60)
    lock_s: float = Field(ge=0, le=10)


#: The highest temporal frequency a random road may reach, ``max_frequency_cycles_per_m *
#: speed_mps``, Hz: a fifth of the default 1 kHz control rate (five ticks a period at least),
#: a fiftieth of the 10 kHz plant integration rate.
RANDOM_ROAD_MAX_TEMPORAL_HZ = 200.0


class RandomRoadTestConfig(_Strict):
    """An ISO 8608 random road (``tests.random_road``, docs/vehicle-models.md)."""

    road_class: Literal["A", "B", "C", "D", "E", "F", "G", "H"]
    speed_mps: float = Field(gt=0, le=60)
    length_m: float = Field(gt=0, le=10_000)
    min_frequency_cycles_per_m: float = Field(gt=0, le=100)
    max_frequency_cycles_per_m: float = Field(gt=0, le=100)
    fade_s: float = Field(gt=0, le=60)
    settle_s: float = Field(ge=0.1, le=60)
    lock_s: float = Field(ge=0, le=10)

    @model_validator(mode="after")
    def _band(self):
        if not self.min_frequency_cycles_per_m < self.max_frequency_cycles_per_m:
            raise ValueError("min_frequency_cycles_per_m must be below max_frequency_cycles_per_m")
        top_hz = self.max_frequency_cycles_per_m * self.speed_mps
        if top_hz > RANDOM_ROAD_MAX_TEMPORAL_HZ:
            raise ValueError(f"the road's band reaches {top_hz:g} Hz at {self.speed_mps:g} m/s "
                             f"(max_frequency_cycles_per_m x speed_mps), above {RANDOM_ROAD_MAX_TEMPORAL_HZ:g} Hz")
        return self


class TestsConfig(_Strict):
    sine: SineTestConfig
    drop: DropTestConfig
    bump: BumpTestConfig
    hump: HumpTestConfig
    road_sine: RoadSineTestConfig
    random_road: RandomRoadTestConfig


SAFETY_ACTIONS = ("indicate", "hold", "controlled_stop", "power_off")
"""The supervisor's graded actions, least severe first (docs/safety.md)."""

SafetyAction = Literal["indicate", "hold", "controlled_stop", "power_off"]
#: Actions of the checks that fire once (a DAQ gap or overrun, N consecutive loop overruns):
#: no ``hold``, which lasts only while a condition does.
EventAction = Literal["indicate", "controlled_stop", "power_off"]

#: Signals a limit can be declared on (``safety.limits.<signal>``): per DAQ sample for the
#: accelerometers, per control tick for the others.
LIMIT_SIGNALS = (
    "body_accel_g", "wheel_accel_g", "road_accel_g",
    "crank_speed_rad_s", "motor_current_a", "motor_torque_nm",
    "strut_position_m", "strut_velocity_mps", "strut_force_n", "strut_tracking_error_m",
    "strut_current_a", "suspension_travel_m", "vertical_force_n", "body_travel_m",
    "loop_lateness_s", "can_bad_frames",
)

Threshold = Annotated[float | tuple[float, float] | None, AsTuple]


def _threshold_ok(value, name: str) -> None:
    if value is None:
        return
    if isinstance(value, tuple):
        if not value[0] < value[1]:
            raise ValueError(f"{name}: a [min, max] range needs min < max, got {list(value)}")
    elif not value >= 0:
        raise ValueError(f"{name}: a magnitude limit must be >= 0, got {value}")


class LimitConfig(_Strict):
    """A limit on one signal: ``|value| > x`` (a number) or outside ``[min, max]`` (a pair)."""

    soft: Threshold = None
    hard: Threshold = None
    debounce_samples: int = Field(default=1, ge=1, le=1_000_000)
    soft_action: SafetyAction = "indicate"
    hard_action: SafetyAction = "controlled_stop"

    @model_validator(mode="after")
    def _soft_inside_hard(self):
        _threshold_ok(self.soft, "soft")
        _threshold_ok(self.hard, "hard")
        soft, hard = self.soft, self.hard
        if soft is not None and hard is not None:
            if isinstance(soft, tuple) != isinstance(hard, tuple):
                raise ValueError("soft and hard must both be magnitudes or both be [min, max] ranges")
            inside = (hard[0] <= soft[0] and soft[1] <= hard[1]) if isinstance(soft, tuple) else soft <= hard
            if not inside:
                raise ValueError(f"the soft limit {soft} must lie inside the hard limit {hard}")
        if SAFETY_ACTIONS.index(self.hard_action) < SAFETY_ACTIONS.index(self.soft_action):
            raise ValueError("hard_action must be at least as severe as soft_action")
        return self


class SensorChecksConfig(_Strict):
    nan_action: SafetyAction
    stuck_samples: int = Field(ge=0, le=1_000_000)
    stuck_action: SafetyAction
    saturation_margin_v: float = Field(ge=0, le=10)
    saturation_samples: int = Field(ge=1, le=1_000_000)
    saturation_action: SafetyAction
    # disconnected: a channel flat at its 0 V reading while the road generator moves
    disconnected_floor_g: float = Field(default=0.003, ge=0, le=100)  # 0: off
    disconnected_window_s: float = Field(default=0.2, gt=0, le=60)
    disconnected_min_crank_speed_rad_s: float = Field(default=4.0, gt=0, le=1000)
    disconnected_action: SafetyAction = "controlled_stop"

    @model_validator(mode="after")
    def _stuck_needs_two_samples(self):
        if self.stuck_samples == 1:
            raise ValueError("stuck_samples must be 0 (off) or at least 2 (identical consecutive samples)")
        return self


class DaqChecksConfig(_Strict):
    gap_action: EventAction
    overrun_action: EventAction


class LoopChecksConfig(_Strict):
    max_consecutive_overruns: int = Field(ge=1, le=1_000_000)
    overrun_action: EventAction


class DeviceChecksConfig(_Strict):
    stale_action: SafetyAction
    fault_action: SafetyAction


class CanChecksConfig(_Strict):
    bad_frames_window_s: float = Field(gt=0, le=60)


class PlausibilityConfig(_Strict):
    """Command versus response (``safety.plausibility``, docs/safety.md "Plausibility")."""

    motor_torque_constant_nm_per_a: float = Field(default=0.15, gt=0, le=100)
    motor_current_tolerance_a: float = Field(default=1.0, gt=0, le=1000)
    motor_min_torque_nm: float = Field(default=0.2, gt=0, le=1000)
    motor_min_speed_rad_s: float = Field(default=2.0, gt=0, le=1000)
    motor_response_s: float = Field(default=0.02, gt=0, le=10)
    motor_action: SafetyAction = "controlled_stop"
    strut_lock_s: float = Field(default=0.1, gt=0, le=60)
    strut_action: SafetyAction = "controlled_stop"


class SafetyConfig(_Strict):
    """The safety supervisor's limits and actions (docs/safety.md)."""

    startup_grace_s: float = Field(ge=0, le=10)
    stop_ramp_s: float = Field(ge=0, le=10)
    stop_confirm_s: float = Field(ge=0, le=60)
    latch_faults: bool
    latch_dir: str | None = Field(default=None, min_length=1)
    #: Who weakened the safety settings and why: required on the hardware backend by any setting
    #: weaker than the embedded default's (:func:`weakened_settings`, :func:`check_weakened`).
    weakened_by: str | None = Field(default=None, min_length=1)
    limits: dict[str, LimitConfig]
    sensors: SensorChecksConfig
    daq: DaqChecksConfig
    loop: LoopChecksConfig
    devices: DeviceChecksConfig
    can: CanChecksConfig
    plausibility: PlausibilityConfig = PlausibilityConfig()

    @field_validator("weakened_by")
    @classmethod
    def _says_who(cls, who):
        if who is not None and not who.strip():
            raise ValueError('must name who weakened the safety settings and why, e.g. "A. Lab, bench test of '
                             'the new strut"')
        return who

    @field_validator("limits")
    @classmethod
    def _known_signals(cls, limits):
        unknown = sorted(set(limits) - set(LIMIT_SIGNALS))
        if unknown:
            raise ValueError(f"unknown signal(s) {unknown}; known: {', '.join(LIMIT_SIGNALS)}")
        return limits


class RigConfig(_Strict):
    """The whole, validated configuration of a run.

    The names it refers to (``backend``, the cases under ``controllers``) are registered by
    plug-ins above this module: :func:`rig.run.names.check_names` checks them.
    """

    backend: str = Field(min_length=1)
    can: CanConfig
    devices: DevicesConfig
    daq: DaqConfig
    control: ControlConfig
    log: LogConfig = Field(default_factory=LogConfig)
    sim: SimConfig
    tests: TestsConfig
    safety: SafetyConfig
    controllers: dict[str, dict[str, float]] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _consistent(self):
        names = {c.name for c in self.daq.channels}
        unknown = sorted(set(self.sim.sensors) - names)
        if unknown:
            raise ValueError(f"sim.sensors: names unknown DAQ channel(s) {unknown}")
        for i, fault in enumerate(self.sim.faults):
            if fault.channel is not None and fault.channel not in names:
                raise ValueError(f"sim.faults.{i}.channel: unknown DAQ channel {fault.channel!r}; "
                                 f"channels: {', '.join(sorted(names))}")
        torque, limit = self.tests.sine.torque_nm, self.devices.road_motor.max_torque_nm
        if torque > limit:  # the engine would clamp it: the run would not be the one asked for
            raise ValueError(f"tests.sine.torque_nm: {torque:g} N m is beyond the configured limit "
                             f"devices.road_motor.max_torque_nm ({limit:g} N m), to which every command "
                             "is clamped; ask for less or raise the limit")
        period_s = 1.0 / self.control.rate_hz
        for device in ("road_motor", "control_strut"):
            dev = getattr(self.devices, device)
            if period_s >= dev.command_timeout_s:
                raise ValueError(
                    f"control.rate_hz: the control period {period_s * 1000:g} ms must be shorter than "
                    f"devices.{device}.command_timeout_s ({dev.command_timeout_s * 1000:g} ms)")
            if period_s > dev.status_timeout_s:
                raise ValueError(
                    f"control.rate_hz: the control period {period_s * 1000:g} ms must not exceed "
                    f"devices.{device}.status_timeout_s ({dev.status_timeout_s * 1000:g} ms)")
        return self

    def to_yaml(self) -> str:
        """The resolved config as YAML text (what every run log stores)."""
        return yaml.safe_dump(self.model_dump(mode="json"), sort_keys=False)


class ConfigLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` (data, never code) that also reads ``1e3`` and ``1.0e12`` as numbers.

    PyYAML follows YAML 1.1, whose floats need a dot and a signed exponent (``1.0e+12``); the
    rest load as strings, which the strict config would then refuse. A quoted ``"1e3"`` stays a
    string (and is refused where a number is expected).
    """


ConfigLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+.0123456789"))


def load_yaml(text: str):
    """Parse config YAML text with :class:`ConfigLoader` (what ``yaml.safe_load`` does, with it)."""
    loader = ConfigLoader(text)
    try:
        return loader.get_single_data()
    except ValueError as err:  # a YAML date that does not exist (2026-13-01): the constructor's error
        raise yaml.constructor.ConstructorError(problem=f"a date that does not exist ({err})") from None
    finally:
        loader.dispose()


def default_config_text() -> str:
    """The YAML text of the embedded default config."""
    return importlib.resources.files("rig").joinpath("default_config.yaml").read_text("utf-8")


def merge(base: dict, override: dict) -> dict:
    """Deep-merge ``override`` into a copy of ``base``: mappings merge, anything else replaces."""
    out = copy.deepcopy(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _format_validation_error(err: ValidationError, source: str) -> str:
    first = err.errors()[0]
    path = ".".join(str(p) for p in first["loc"])
    msg = first["msg"]
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    elif msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    elif first["type"].endswith("_type") and "input" in first:  # strict mode: say what was given
        given = repr(first["input"])
        msg = f"{msg}, got {given if len(given) <= 40 else given[:37] + '...'} ({type(first['input']).__name__})"
    more = len(err.errors()) - 1
    tail = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
    return f"{source}: {path}: {msg}{tail}" if path else f"{source}: {msg}{tail}"


def parse_config(data: Any, source: str = "config") -> RigConfig:
    """Validate a config mapping (already merged with the default).

    Parameters
    ----------
    data : mapping
        The merged config.
    source : str
        What the message of an error starts with (the user's file, or ``"config"``).

    Raises
    ------
    UnknownName
        ``sim.model`` names no simulated model (the message lists them).
    RigConfigError
        Any other invalid key or value (the message names its key path).
    """
    try:
        return RigConfig.model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        error = UnknownName if tuple(first["loc"]) == ("sim", "model") and first["type"] == "literal_error" \
            else RigConfigError
        raise error(_format_validation_error(err, source)) from None


def load_config(path: str | Path | None = None, overrides: dict | None = None) -> RigConfig:
    """Load the default config, merge a user file and explicit overrides, validate.

    Parameters
    ----------
    path : str or Path, optional
        A user YAML file overriding parts of the default.
    overrides : dict, optional
        Further overrides (e.g. from CLI flags), merged last.

    Raises
    ------
    RigConfigError
        The file is missing or not YAML, or a key or value is invalid (the message names its path).
    UnknownName
        ``sim.model`` names no simulated model.
    """
    data = load_yaml(default_config_text())
    source = "config"
    user = {}
    if path is not None:
        path = Path(path)
        text = read_config_text(path)
        try:
            user = load_yaml(text)
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            where = f" at line {mark.line + 1}" if mark is not None else f": {err.problem}" if getattr(
                err, "problem", None) else ""
            raise RigConfigError(f"{path}: not valid YAML{where}") from None
        except RecursionError:
            raise RigConfigError(f"{path}: not a config: nested too deeply for the YAML reader") from None
        if user is None:
            user = {}
        if not isinstance(user, dict):
            raise RigConfigError(f"{path}: the top level must be a mapping of keys, got {type(user).__name__}")
        source = str(path)
    layers = [user, overrides or {}]
    model = "rig"
    for layer in layers:
        sim = layer.get("sim")
        if isinstance(sim, dict) and "model" in sim:
            model = sim["model"]
    if isinstance(model, str) and model in MODEL_CONFIGS:
        data = merge(data, load_yaml(model_config_text(model)))
    try:
        for layer in layers:
            data = merge(data, layer)
        data = apply_calibration_file(data, Path(path).parent if path is not None else Path("."))
        return parse_config(data, source)
    except RecursionError:
        raise RigConfigError(f"{source}: not a config: nested too deeply") from None


def read_config_text(path: Path) -> str:
    """The text of a user config file, which must be a regular file.

    A FIFO, a socket or a device node is refused before it is opened: reading one would block
    (a FIFO without a writer) or never end (``/dev/zero``).

    Parameters
    ----------
    path : Path
        The file given with ``--config``.

    Raises
    ------
    RigConfigError
        The file is missing, not a regular file, has a name too long for the file system, or
        cannot be read or decoded as UTF-8 (one line naming the file).
    """
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise RigConfigError(f"config file not found: {path}") from None
    except OSError as err:
        if err.errno == errno.ENAMETOOLONG:
            raise RigConfigError(f"config file name too long for the file system: {str(path)[:60]}...") from None
        raise RigConfigError(f"cannot read config file {path}: {err.strerror}") from None
    if not stat.S_ISREG(mode):
        raise RigConfigError(f"config file {path} is not a regular file (a FIFO, socket, device or "
                             "directory); give a file")
    try:
        return path.read_text("utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise RigConfigError(f"cannot read config file {path}: {err}") from None


#: The vehicle models' shipped config layers (``rig/models/<model>.yaml``), merged between the
#: embedded default and the user's file when ``sim.model`` names one of them.
MODEL_CONFIGS = ("full_scale", "two_dof")


def model_config_text(model: str) -> str:
    """The YAML text of a vehicle model's config layer."""
    return importlib.resources.files("rig").joinpath("models", f"{model}.yaml").read_text("utf-8")


#: The count settings of the sensor and loop checks that work as a debounce: more samples (or
#: overruns) before a check trips is weaker; for ``stuck_samples`` 0 turns the check off.
_CHECK_COUNTS = (("sensors", "stuck_samples"), ("sensors", "saturation_samples"),
                 ("loop", "max_consecutive_overruns"))

#: The single settings that weaken safety in one direction, by key path: ``"larger"`` (a longer
#: timeout lets a silent device or a stale command go on longer; a larger torque limit, start-up
#: grace, stop ramp or stop confirmation deadline allows more), ``"smaller"`` (a narrower
#: saturation margin sees a clipped sensor later; a shorter bad-frame window counts fewer frames),
#: ``"false"`` (a check turned off: without StrutDrive frames no strut current is supervised).
_WEAKER_WHEN = (
    (("devices", "road_motor", "status_timeout_s"), "larger"),
    (("devices", "road_motor", "command_timeout_s"), "larger"),
    (("devices", "control_strut", "status_timeout_s"), "larger"),
    (("devices", "control_strut", "command_timeout_s"), "larger"),
    (("devices", "control_strut", "drive_status_timeout_s"), "larger"),
    (("devices", "road_motor", "max_torque_nm"), "larger"),
    (("devices", "control_strut", "reports_current"), "false"),
    (("safety", "startup_grace_s"), "larger"),
    (("safety", "stop_ramp_s"), "larger"),
    (("safety", "stop_confirm_s"), "larger"),
    (("safety", "sensors", "saturation_margin_v"), "smaller"),
    (("safety", "can", "bad_frames_window_s"), "smaller"),
    # a more lenient plausibility or disconnection check lets a device that does not follow, or
    # a dead input, go on longer
    (("safety", "plausibility", "motor_current_tolerance_a"), "larger"),
    (("safety", "plausibility", "motor_min_torque_nm"), "larger"),
    (("safety", "plausibility", "motor_min_speed_rad_s"), "smaller"),
    (("safety", "plausibility", "motor_response_s"), "larger"),
    (("safety", "plausibility", "strut_lock_s"), "larger"),
    (("safety", "sensors", "disconnected_floor_g"), "smaller"),
    (("safety", "sensors", "disconnected_window_s"), "larger"),
    (("safety", "sensors", "disconnected_min_crank_speed_rad_s"), "larger"),
)


@functools.lru_cache(maxsize=1)
def embedded_default() -> RigConfig:
    """The embedded default config (``rig/default_config.yaml``), validated, as a model."""
    return parse_config(load_yaml(default_config_text()), "rig/default_config.yaml")


def _as_range(threshold) -> tuple[float, float] | None:
    """A threshold as the interval it allows: a magnitude ``x`` is ``[-x, x]``; None: no limit."""
    if threshold is None or isinstance(threshold, tuple):
        return threshold
    return (-threshold, threshold)


def _show(value) -> str:
    if isinstance(value, tuple):
        return f"[{', '.join(f'{v:g}' for v in value)}]"
    return "off" if value is None else f"{value:g}" if isinstance(value, (int, float)) else str(value)


def allow_drive_fault_reset(config: RigConfig) -> RigConfig:
    """Let the run reset a CANopen road motor's CiA 402 fault at start-up (the operator's
    ``rig run --reset-faults``; not a config key, so no file can ask for it). Returns ``config``."""
    config.devices.road_motor._reset_faults = True
    return config


def weakened_settings(config: RigConfig) -> list[str]:
    """Every setting of ``config`` weaker than the embedded default's (``rig/default_config.yaml``).

    The rules, each against the default's value of the same key:

    - an action (``safety.limits.<signal>.soft_action``/``hard_action``, ``safety.sensors.*_action``,
      ``safety.daq.*``, ``safety.loop.overrun_action``, ``safety.devices.*``) earlier in
      :data:`SAFETY_ACTIONS` (least severe first, the supervisor's order);
    - a limit's ``soft`` or ``hard`` threshold that allows more: ``null`` (off) where the default
      has one, or an interval beyond the default's on either side (a magnitude ``x`` is the
      interval ``[-x, x]``); a larger ``debounce_samples``; limits on signals without a default
      limit only add checks and are not compared;
    - a larger ``safety.sensors.stuck_samples`` (0: off), ``saturation_samples`` or
      ``safety.loop.max_consecutive_overruns``;
    - ``safety.latch_faults`` false, ``safety.latch_dir`` set (a new folder does not see the latch
      of the old one);
    - a longer ``status_timeout_s``, ``command_timeout_s`` or ``drive_status_timeout_s`` of a device;
    - a larger ``devices.road_motor.max_torque_nm``, ``safety.startup_grace_s``,
      ``safety.stop_ramp_s`` or ``safety.stop_confirm_s``; a smaller
      ``safety.sensors.saturation_margin_v`` or ``safety.can.bad_frames_window_s``;
      ``devices.control_strut.reports_current`` false; a more lenient plausibility or
      disconnection check (``safety.plausibility.*`` and ``safety.sensors.disconnected_*``: a
      larger tolerance, waiting time or window, a smaller floor or excusing speed)
      (:data:`_WEAKER_WHEN`).

    Parameters
    ----------
    config : RigConfig
        The resolved config.

    Returns
    -------
    list of str
        One ``"key: default -> value"`` entry per weaker setting, in the order above; empty when
        nothing is weaker.
    """
    default = embedded_default()
    safety, base = config.safety, default.safety
    found: list[str] = []

    def weaker_action(key: str, value: str, was: str) -> None:
        if SAFETY_ACTIONS.index(value) < SAFETY_ACTIONS.index(was):
            found.append(f"{key}: {was} -> {value}")

    for signal, was in base.limits.items():
        limit = safety.limits.get(signal)
        if limit is None:
            continue
        key = f"safety.limits.{signal}"
        for level in ("soft", "hard"):
            old, new = _as_range(getattr(was, level)), _as_range(getattr(limit, level))
            if old is not None and (new is None or new[0] < old[0] or new[1] > old[1]):
                found.append(f"{key}.{level}: {_show(getattr(was, level))} -> {_show(getattr(limit, level))}")
        if limit.debounce_samples > was.debounce_samples:
            found.append(f"{key}.debounce_samples: {was.debounce_samples} -> {limit.debounce_samples}")
        for level in ("soft_action", "hard_action"):
            weaker_action(f"{key}.{level}", getattr(limit, level), getattr(was, level))
    for section in ("sensors", "daq", "loop", "devices", "plausibility"):
        ours, theirs = getattr(safety, section), getattr(base, section)
        for name in type(theirs).model_fields:
            if name.endswith("_action"):
                weaker_action(f"safety.{section}.{name}", getattr(ours, name), getattr(theirs, name))
    for section, name in _CHECK_COUNTS:
        new, old = getattr(getattr(safety, section), name), getattr(getattr(base, section), name)
        if old != 0 and (new == 0 or new > old):
            found.append(f"safety.{section}.{name}: {old} -> {_show(new if new else None)}")
    if base.latch_faults and not safety.latch_faults:
        found.append("safety.latch_faults: true -> false")
    if safety.latch_dir is not None and safety.latch_dir != base.latch_dir:
        found.append(f"safety.latch_dir: null -> {safety.latch_dir}")
    for path, weaker_when in _WEAKER_WHEN:
        new, old = _at(config, path), _at(default, path)
        if weaker_when == "false":
            if old and not new:
                found.append(f"{'.'.join(path)}: true -> false")
        elif new > old if weaker_when == "larger" else new < old:
            found.append(f"{'.'.join(path)}: {old:g} -> {new:g}")
    return found


def _at(config: RigConfig, path: tuple[str, ...]):
    """The value at a key path of a config (``("safety", "stop_ramp_s")``)."""
    value = config
    for name in path:
        value = getattr(value, name)
    return value


def check_weakened(config: RigConfig) -> list[str]:
    """Refuse a hardware config that weakens safety without saying who did it and why.

    Parameters
    ----------
    config : RigConfig
        The resolved config.

    Returns
    -------
    list of str
        :func:`weakened_settings` of the config (on the simulated backend, whatever they are).

    Raises
    ------
    RigConfigError
        ``backend: hardware``, a setting weaker than the default's, and no ``safety.weakened_by``
        (one line listing every weaker setting).
    """
    weaker = weakened_settings(config)
    if weaker and config.backend == "hardware" and config.safety.weakened_by is None:
        raise RigConfigError(
            f"safety.weakened_by: the hardware config weakens safety ({'; '.join(weaker)}); set "
            'safety.weakened_by: "<who and why>" to run it, or restore the defaults')
    return weaker


def weakened_line(config: RigConfig) -> str | None:
    """The line ``rig run`` prints on stderr for a hardware config that weakens safety.

    Returns
    -------
    str or None
        ``"rig: safety weakened by <who>: <settings>"``; None on the simulated backend or when
        nothing is weaker.

    Raises
    ------
    RigConfigError
        What :func:`check_weakened` refuses.
    """
    weaker = check_weakened(config)
    if not weaker or config.backend != "hardware":
        return None
    return f"rig: safety weakened by {config.safety.weakened_by}: {'; '.join(weaker)}"


def weakened_metadata(config: RigConfig) -> dict[str, str]:
    """The run log's metadata keys ``safety_weakened_by`` and ``safety_weakened``.

    Returns
    -------
    dict
        ``safety_weakened_by``: ``safety.weakened_by`` (empty when not set); ``safety_weakened``:
        the JSON list of :func:`weakened_settings` (on every backend).

    Raises
    ------
    RigConfigError
        What :func:`check_weakened` refuses.
    """
    return {"safety_weakened_by": config.safety.weakened_by or "",
            "safety_weakened": json.dumps(check_weakened(config))}


def calibration_records(config: RigConfig, today: datetime.date | None = None) -> list[dict]:
    """The calibration in use: one record per DAQ channel (accelerometer), with its state.

    Parameters
    ----------
    config : RigConfig
        The resolved config (``daq.channels[]``).
    today : datetime.date, optional
        The date to judge against (default: today's local date).

    Returns
    -------
    list of dict
        Per channel, in ``daq.channels`` order: ``channel``, ``serial`` (or None),
        ``sensitivity_v_per_g`` (V/g), ``bias_v`` (V), ``calibrated_on`` and ``calibration_due``
        (ISO dates or None), ``days_overdue`` (days past ``calibration_due``, 0 when in date,
        None without a due date) and ``state``: ``"in_date"``, ``"overdue"`` (past due, within
        :data:`CALIBRATION_GRACE_DAYS`), ``"expired"`` (past the grace period) or
        ``"unrecorded"`` (no due date).
    """
    today = today if today is not None else datetime.date.today()
    records = []
    for ch in config.daq.channels:
        due = ch.calibration_due
        if due is None:
            overdue, state = None, "unrecorded"
        else:
            overdue = max(0, (today - due).days)
            state = ("in_date" if overdue == 0 else
                     "overdue" if overdue <= CALIBRATION_GRACE_DAYS else "expired")
        records.append({
            "channel": ch.name, "serial": ch.serial, "sensitivity_v_per_g": ch.sensitivity_v_per_g,
            "bias_v": ch.bias_v,
            "calibrated_on": ch.calibrated_on.isoformat() if ch.calibrated_on else None,
            "calibration_due": due.isoformat() if due else None,
            "days_overdue": overdue, "state": state})
    return records


def _overdue_text(records: list[dict]) -> str:
    return "; ".join(f"{r['channel']} accelerometer{' ' + r['serial'] if r['serial'] else ''} due "
                     f"{r['calibration_due']} ({r['days_overdue']} days ago)" for r in records)


def calibration_line(config: RigConfig, today: datetime.date | None = None) -> str | None:
    """The warning a hardware run prints at its start for an overdue calibration.

    Parameters
    ----------
    config : RigConfig
        The resolved config.
    today : datetime.date, optional
        The date to judge against (default: today).

    Returns
    -------
    str or None
        ``"rig: warning: calibration overdue: ..."`` naming each overdue accelerometer; None on
        the simulated backend or when every recorded calibration is in date.

    Raises
    ------
    RigConfigError
        ``backend: hardware``, a calibration more than :data:`CALIBRATION_GRACE_DAYS` days past
        due, and no ``safety.weakened_by`` (one line naming the accelerometers).
    """
    if config.backend != "hardware":
        return None
    records = calibration_records(config, today)
    expired = [r for r in records if r["state"] == "expired"]
    if expired and config.safety.weakened_by is None:
        raise RigConfigError(
            f"daq.channels: calibration expired more than {CALIBRATION_GRACE_DAYS} days ago: "
            f"{_overdue_text(expired)}; recalibrate and update calibrated_on/calibration_due, or set "
            'safety.weakened_by: "<who and why>" to run anyway')
    late = [r for r in records if r["state"] in ("overdue", "expired")]
    if not late:
        return None
    signed = f" (run anyway: {config.safety.weakened_by})" if expired else ""
    return (f"rig: warning: calibration overdue: {_overdue_text(late)}; runs are refused "
            f"{CALIBRATION_GRACE_DAYS} days after the due date{signed}")


def calibration_metadata(config: RigConfig, today: datetime.date | None = None) -> dict[str, str]:
    """The run log's metadata key ``calibration``: the JSON list of :func:`calibration_records`.

    Raises
    ------
    RigConfigError
        What :func:`calibration_line` refuses.
    """
    calibration_line(config, today)
    return {"calibration": json.dumps(calibration_records(config, today))}


def apply_calibration_file(data: dict, base_dir: Path) -> dict:
    """Merge the calibration file a config names (``daq.calibration_file``) into its channels.

    The file is a YAML mapping from DAQ channel name to a :class:`CalibrationRecord`
    (``serial``, ``sensitivity_v_per_g``, ``calibrated_on``, ``calibration_due``); each given key
    replaces the channel's own in ``daq.channels[]``. A relative path is taken from ``base_dir``
    (the folder of the config file that names it). The merged channels are what the run log
    stores.

    Parameters
    ----------
    data : dict
        The merged config mapping (before validation).
    base_dir : Path
        Folder a relative ``calibration_file`` is relative to.

    Returns
    -------
    dict
        ``data`` with the records merged (unchanged without ``daq.calibration_file``).

    Raises
    ------
    RigConfigError
        The file is missing, not YAML, not a mapping of channel names, names an unknown channel,
        or a record has an unknown key or an invalid value (one line naming the file and key).
    """
    daq = data.get("daq")
    name = daq.get("calibration_file") if isinstance(daq, dict) else None
    if not isinstance(name, str) or not name or not isinstance(daq.get("channels"), list):
        return data  # nothing to merge; the validation reports a wrong type
    path = Path(name).expanduser()
    path = path if path.is_absolute() else base_dir / path
    try:
        records = load_yaml(read_config_text(path))
    except yaml.YAMLError as err:
        why = f": {err.problem}" if getattr(err, "problem", None) and not getattr(err, "problem_mark", None) else ""
        raise RigConfigError(f"daq.calibration_file: {path}: not valid YAML{why}") from None
    except RigConfigError as err:
        raise RigConfigError(f"daq.calibration_file: {str(err).replace('config file', 'calibration file')}") from None
    if not isinstance(records, dict):
        raise RigConfigError(f"{path}: a calibration file maps DAQ channel names to records, got "
                             f"{type(records).__name__}")
    channels = [dict(c) if isinstance(c, dict) else c for c in daq["channels"]]
    by_name = {c.get("name"): c for c in channels if isinstance(c, dict)}
    for channel, record in records.items():
        if channel not in by_name:
            raise RigConfigError(f"{path}: {channel}: unknown DAQ channel; channels: "
                                 f"{', '.join(str(n) for n in by_name)}")
        try:
            given = CalibrationRecord.model_validate(record).model_dump(exclude_unset=True)
        except ValidationError as err:
            raise RigConfigError(_format_validation_error(err, f"{path}: {channel}")) from None
        by_name[channel].update(given)
    out = dict(data)
    out["daq"] = {**daq, "channels": channels}
    return out

