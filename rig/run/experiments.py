"""The tests of the rig as data: an experiment is a list of phases, executed by one engine
(:mod:`rig.run.engine`). ``rig run sine --dry-run`` style listings need nothing but this module.

Sinusoidal test (section 4.2.4): the road generator's motor runs at a constant torque.
    settle   motor disabled (crank held), strut per the controller: the rig comes to rest
    lock     the fixed case locks its strut here; nothing else moves
    runup    the torque ramps from 0 to the test torque, the crank speed settles
    excite   constant torque: the record that is analysed (steady state, whole cycles)
    rampdown the torque ramps to zero, the drive is disabled at the end

Drop test: the suspension is dropped from a fixed height onto the stationary road generator.
    settle   on the road at rest (fixed case: the lock position is found here)
    lock     the fixed case locks its strut
    lift     body and wheel lifted by the drop height and held
    release  zero-length marker: the body is released at its start
    record   the free response after release: what is analysed

Road tests of the vehicle models (``sim.model`` full_scale or two_dof): the car stands on a
flat road, then the road profile starts (the ``road`` fixture action of the simulated backend).
    bump, hump  settle, lock, record (the profile starts at the record's start: 40 mph over a
                bump of ``height_m`` and ``length_m``, or a Gaussian hump of ``height_m`` and
                ``spread_m``)
    road_sine   settle, lock, runup (``settle_cycles`` of the sine road ``A sin(2 pi f t)``, whose
                transient is discarded), excite (``cycles`` whole cycles: what is analysed)
    random_road settle, lock, runup (the ISO 8608 random road of ``road_class`` starts and fades
                in over ``fade_s``), record (``length_m`` of road at ``speed_mps``: what is
                analysed); its sinusoids are drawn from the run's seed (``sim.seed``)
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rig.config import DropTestConfig, SineTestConfig

TESTS = ("sine", "drop", "bump", "hump", "road_sine", "random_road")
#: Tests whose road is a profile played on a vehicle model (not the rig's slider-crank).
ROAD_TESTS = ("bump", "hump", "road_sine", "random_road")


@dataclass(frozen=True)
class MotorSetpoint:
    """What the road motor does during a phase.

    Attributes
    ----------
    mode : str
        ``"disabled"`` (drive off, crank held) or ``"torque"``.
    start_torque_nm, end_torque_nm : float
        Motor shaft torque at the phase's start and end, N m; linear in between.
    ramp_s : float or None
        Duration of the ramp from start to end torque, s (``None``: the whole phase).
    """

    mode: str = "disabled"
    start_torque_nm: float = 0.0
    end_torque_nm: float = 0.0
    ramp_s: float | None = None

    def torque_at(self, elapsed_s: float, duration_s: float) -> float:
        """Torque command ``elapsed_s`` seconds into a phase of ``duration_s``, N m."""
        ramp_s = duration_s if self.ramp_s is None else min(self.ramp_s, duration_s)
        if ramp_s <= 0.0 or elapsed_s >= ramp_s:
            return self.end_torque_nm
        fraction = max(elapsed_s, 0.0) / ramp_s
        return self.start_torque_nm + fraction * (self.end_torque_nm - self.start_torque_nm)


@dataclass(frozen=True)
class Phase:
    """One phase of an experiment.

    Attributes
    ----------
    name : str
        Phase name, written as start/end markers on the log's ``/phase`` topic.
    duration_s : float
        Duration, s (0 for a marker).
    motor : MotorSetpoint
        The road motor's setpoint during the phase.
    fixture : str or None
        A fixture action at the phase's start: ``"lift"`` (hold body and wheel lifted by
        ``fixture_params["height_m"]``) or ``"release"`` (let go).
    """

    name: str
    duration_s: float
    motor: MotorSetpoint = field(default_factory=MotorSetpoint)
    fixture: str | None = None
    fixture_params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Experiment:
    """A test as data: its name, parameters and phases."""

    test: str
    phases: tuple[Phase, ...]
    parameters: dict

    @property
    def duration_s(self) -> float:
        return sum(p.duration_s for p in self.phases)

    def phase_start_s(self, name: str) -> float:
        """Start time of the first phase called ``name``, s from the run's start."""
        t = 0.0
        for phase in self.phases:
            if phase.name == name:
                return t
            t += phase.duration_s
        raise KeyError(name)

    def describe(self) -> str:
        """A listing of the phases (what ``rig run ... --dry-run`` prints)."""
        lines = [f"{self.test} test, {self.duration_s:.3f} s:"]
        t = 0.0
        for p in self.phases:
            if self.test in ROAD_TESTS:
                motor = "vehicle model (no road motor)"
            elif p.motor.mode == "disabled":
                motor = "motor disabled"
            else:
                motor = f"torque {p.motor.start_torque_nm:g} -> {p.motor.end_torque_nm:g} N m"
            extra = f", {p.fixture} {p.fixture_params}" if p.fixture else ""
            lines.append(f"  {t:8.3f} s  {p.name:<9} {p.duration_s:7.3f} s  {motor}{extra}")
            t += p.duration_s
        return "\n".join(lines)


def sine_experiment(cfg: SineTestConfig) -> Experiment:
    """The sinusoidal test: constant motor torque, see the module docstring."""
    torque = cfg.torque_nm
    ramp_s = min(1.0, cfg.runup_s)
    phases = (
        Phase("settle", cfg.settle_s),
        Phase("lock", cfg.lock_s),
        Phase("runup", cfg.runup_s, MotorSetpoint("torque", 0.0, torque, ramp_s)),
        Phase("excite", cfg.duration_s, MotorSetpoint("torque", torque, torque)),
        Phase("rampdown", cfg.rampdown_s, MotorSetpoint("torque", torque, 0.0)),
    )
    return Experiment("sine", phases, cfg.model_dump())


def drop_experiment(cfg: DropTestConfig) -> Experiment:
    """The drop test, see the module docstring."""
    phases = (
        Phase("settle", cfg.settle_s),
        Phase("lock", cfg.lock_s),
        Phase("lift", cfg.lift_s, fixture="lift", fixture_params={"height_m": cfg.height_m}),
        Phase("release", 0.0, fixture="release"),
        Phase("record", cfg.record_s),
    )
    return Experiment("drop", phases, cfg.model_dump())


def bump_experiment(cfg) -> Experiment:
    """40 mph over a bump (:class:`rig.config.BumpTestConfig`), see the module docstring."""
    road = {"kind": "bump", "height_m": cfg.height_m, "length_m": cfg.length_m,
            "speed_mps": cfg.speed_mps}
    return _road_experiment("bump", cfg, road)


def hump_experiment(cfg) -> Experiment:
    """40 mph over a Gaussian speed hump (:class:`rig.config.HumpTestConfig`)."""
    road = {"kind": "hump", "height_m": cfg.height_m, "spread_m": cfg.spread_m,
            "speed_mps": cfg.speed_mps}
    return _road_experiment("hump", cfg, road)


def _road_experiment(test: str, cfg, road: dict) -> Experiment:
    phases = (
        Phase("settle", cfg.settle_s),
        Phase("lock", cfg.lock_s),
        Phase("record", cfg.record_s, fixture="road", fixture_params=road),
    )
    return Experiment(test, phases, cfg.model_dump())


def road_sine_experiment(cfg) -> Experiment:
    """One point of a frequency sweep (:class:`rig.config.RoadSineTestConfig`)."""
    period_s = 1.0 / cfg.frequency_hz
    road = {"kind": "sine", "amplitude_m": cfg.amplitude_m, "frequency_hz": cfg.frequency_hz}
    phases = (
        Phase("settle", cfg.settle_s),
        Phase("lock", cfg.lock_s),
        Phase("runup", cfg.settle_cycles * period_s, fixture="road", fixture_params=road),
        Phase("excite", cfg.cycles * period_s),
    )
    return Experiment("road_sine", phases, cfg.model_dump())


def random_road_experiment(cfg, seed: int = 0) -> Experiment:
    """An ISO 8608 random road (:class:`rig.config.RandomRoadTestConfig`) drawn from ``seed``."""
    road = {"kind": "random", "road_class": cfg.road_class, "speed_mps": cfg.speed_mps,
            "length_m": cfg.length_m, "fade_s": cfg.fade_s, "seed": int(seed),
            "min_frequency_cycles_per_m": cfg.min_frequency_cycles_per_m,
            "max_frequency_cycles_per_m": cfg.max_frequency_cycles_per_m}
    phases = (
        Phase("settle", cfg.settle_s),
        Phase("lock", cfg.lock_s),
        Phase("runup", cfg.fade_s, fixture="road", fixture_params=road),
        Phase("record", cfg.length_m / cfg.speed_mps),
    )
    return Experiment("random_road", phases, {**cfg.model_dump(), "seed": int(seed)})


def make_experiment(test: str, tests_config, seed: int = 0) -> Experiment:
    """The experiment of a test by name (one of :data:`TESTS`) from the ``tests`` config;
    ``seed`` (the run's ``sim.seed``) draws the random road."""
    builders = {"sine": sine_experiment, "drop": drop_experiment, "bump": bump_experiment,
                "hump": hump_experiment, "road_sine": road_sine_experiment}
    if test == "random_road":
        return random_road_experiment(tests_config.random_road, seed)
    if test not in builders:
        raise ValueError(f"unknown test {test!r}; expected one of {TESTS}")
    return builders[test](getattr(tests_config, test))
