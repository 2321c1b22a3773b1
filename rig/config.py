"""The rig's configuration: a YAML description of the rig, validated.

The complete default for the simulated rig ships in ``rig/default_config.yaml``. A user file
overrides parts of it (mappings merge key by key; scalars and lists replace). Files are read with
``yaml.safe_load`` (data, never code) and validated with pydantic: unknown keys and out-of-range
values are rejected with the key path, e.g. ``daq.sample_rate_hz: must be > 0``.
"""

from __future__ import annotations

import copy
import importlib.resources
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from rig.errors import RigConfigError

REQUIRED_CHANNELS = ("body", "wheel", "road")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False, allow_inf_nan=False)


class CanConfig(_Strict):
    interface: str = Field(min_length=1)
    channel: str = Field(min_length=1)
    bitrate: int = Field(gt=0, le=8_000_000)


class DeviceConfig(_Strict):
    node_id: int = Field(ge=1, le=127)
    status_period_s: float = Field(gt=0, le=1.0)
    status_timeout_s: float = Field(gt=0, le=10.0)
    command_timeout_s: float = Field(gt=0, le=10.0)

    @model_validator(mode="after")
    def _timeout_covers_period(self):
        if self.status_timeout_s < self.status_period_s:
            raise ValueError("status_timeout_s must be at least status_period_s")
        return self


class MotorConfig(DeviceConfig):
    max_torque_nm: float = Field(gt=0, le=10.0)


class DevicesConfig(_Strict):
    heartbeat_period_s: float = Field(gt=0, le=10.0)
    road_motor: MotorConfig
    control_strut: DeviceConfig

    @model_validator(mode="after")
    def _distinct_nodes(self):
        if self.road_motor.node_id == self.control_strut.node_id:
            raise ValueError("road_motor and control_strut need different node_id values")
        return self


class DaqChannelConfig(_Strict):
    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    physical_channel: str = Field(min_length=1)
    sensitivity_v_per_g: float = Field(gt=0, le=100.0)
    bias_v: float = Field(ge=-10.0, le=10.0)


class DaqConfig(_Strict):
    device: str = Field(min_length=1)
    sample_rate_hz: float = Field(gt=0, le=250_000)
    range_v: float = Field(gt=0, le=10.0)
    terminal_config: Literal["differential", "rse", "nrse", "pseudo_differential"]
    channels: tuple[DaqChannelConfig, ...]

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


class SimSensorConfig(_Strict):
    noise_g_rms: float = Field(ge=0, le=10.0)
    bias_v: float = Field(ge=-10.0, le=10.0)


class SimConfig(_Strict):
    seed: int = Field(ge=0, le=2**32 - 1)
    realtime: bool
    plant: dict[str, float]
    sensors: dict[str, SimSensorConfig]

    @field_validator("plant")
    @classmethod
    def _known_plant_parameters(cls, plant):
        from sim_backend.params import load_rig_params, rig_param_names

        known = set(rig_param_names())
        unknown = sorted(set(plant) - known)
        if unknown:
            raise ValueError(f"unknown plant parameter(s) {unknown}; see sim_backend/rig_params.yaml")
        try:
            load_rig_params(dict(plant))
        except (KeyError, ValueError) as err:
            raise ValueError(str(err).strip("'\"")) from None
        return plant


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


class TestsConfig(_Strict):
    sine: SineTestConfig
    drop: DropTestConfig


class RigConfig(_Strict):
    """The whole, validated configuration of a run."""

    backend: str = Field(min_length=1)

    @field_validator("backend")
    @classmethod
    def _known_backend(cls, name):
        from rig.backends import backend_names

        names = backend_names()
        if name not in names:
            raise ValueError(f"unknown backend {name!r}; available: {', '.join(names)}")
        return name
    can: CanConfig
    devices: DevicesConfig
    daq: DaqConfig
    control: ControlConfig
    sim: SimConfig
    tests: TestsConfig

    @model_validator(mode="after")
    def _consistent(self):
        names = {c.name for c in self.daq.channels}
        unknown = sorted(set(self.sim.sensors) - names)
        if unknown:
            raise ValueError(f"sim.sensors: names unknown DAQ channel(s) {unknown}")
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
    more = len(err.errors()) - 1
    tail = f" (and {more} more problem{'s' if more > 1 else ''})" if more else ""
    return f"{source}: {path}: {msg}{tail}" if path else f"{source}: {msg}{tail}"


def parse_config(data: Any, source: str = "config") -> RigConfig:
    """Validate a config mapping (already merged with the default)."""
    try:
        return RigConfig.model_validate(data)
    except ValidationError as err:
        raise RigConfigError(_format_validation_error(err, source)) from None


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
    """
    data = yaml.safe_load(default_config_text())
    source = "config"
    if path is not None:
        path = Path(path)
        try:
            text = path.read_text("utf-8")
        except FileNotFoundError:
            raise RigConfigError(f"config file not found: {path}") from None
        except (OSError, UnicodeDecodeError) as err:
            raise RigConfigError(f"cannot read config file {path}: {err}") from None
        try:
            user = yaml.safe_load(text)
        except yaml.YAMLError as err:
            mark = getattr(err, "problem_mark", None)
            where = f" at line {mark.line + 1}" if mark is not None else ""
            raise RigConfigError(f"{path}: not valid YAML{where}") from None
        if user is None:
            user = {}
        if not isinstance(user, dict):
            raise RigConfigError(f"{path}: the top level must be a mapping of keys, got {type(user).__name__}")
        data = merge(data, user)
        source = str(path)
    if overrides:
        data = merge(data, overrides)
    return parse_config(data, source)
