"""Road profiles of the full-scale vehicle plants: a bump, the Gaussian speed hump of section
2.5.1, a sine, an ISO 8608 random road; played at the tire from a start time
(:meth:`sim_backend.vehicle.VehiclePlant.set_road`).

A profile is handed to the plant's kernel as a small array (:meth:`RoadProfile.kernel_array`),
evaluated there by :func:`sim_backend.kernels.road_kinematics`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from sim_backend.kernels import road_kinematics

ROAD_KINDS = ("bump", "hump", "sine", "random")
#: 40 mph, the speed of every full-scale road of the dissertation, m/s.
SPEED_40_MPH_MPS = 40.0 * 0.44704
#: A Gaussian hump's "spread" is read as its +-2 sigma width (see :class:`RoadProfile`).
HUMP_SIGMAS_PER_SPREAD = 4.0
#: The hump's centre reaches the tire this many sigmas after the profile starts.
HUMP_LEAD_SIGMAS = 5.0

#: ISO 8608:2016 road classes: the geometric mean of the class's displacement PSD at
#: ``n0 = 0.1`` cycles/m, Gd(n0), m^3 (class A 16e-6 ... H 262144e-6, each four times the last;
#: the class limits are half and twice these).
ISO8608_GD_N0_M3 = {c: 16e-6 * 4.0 ** i for i, c in enumerate("ABCDEFGH")}
#: ISO 8608's reference spatial frequency n0, cycles/m.
ISO8608_N0_CYCLES_PER_M = 0.1
#: ISO 8608's waviness w of the classification: ``Gd(n) = Gd(n0) (n / n0)^-w``.
ISO8608_WAVINESS = 2.0
#: Sinusoids summed for a random road (log-spaced bins over its band, one each).
RANDOM_ROAD_COMPONENTS = 200


def iso8608_psd_m3(road_class: str, n_cycles_per_m) -> np.ndarray:
    """ISO 8608 displacement PSD of a road class, ``Gd(n) = Gd(n0) (n / n0)^-2``.

    Parameters
    ----------
    road_class : str
        ``"A"`` .. ``"H"``.
    n_cycles_per_m : array_like
        Spatial frequencies, cycles/m (> 0).

    Returns
    -------
    numpy.ndarray
        Gd(n), m^3 (m^2 per cycle/m).
    """
    n = np.asarray(n_cycles_per_m, dtype=float)
    return ISO8608_GD_N0_M3[road_class] * (n / ISO8608_N0_CYCLES_PER_M) ** -ISO8608_WAVINESS


@dataclass(frozen=True)
class RoadProfile:
    """A road profile played at the tire from a start time
    (:meth:`sim_backend.vehicle.VehiclePlant.set_road`).

    Parameters
    ----------
    kind : str
        ``"bump"``, ``"hump"`` or ``"sine"``.
    height_m : float, optional
        Bump or hump height, m (bump: required; hump: default 0.25, section 2.5.1).
    length_m, duration_s : float, optional
        Bump: its length along the road, m, or its duration at ``speed_mps``, s (exactly one).
    spread_m : float, optional
        Hump: its spread, m (default 3.5, section 2.5.1), read as the +-2 sigma width.
    speed_mps : float, optional
        Bump and hump: vehicle speed, m/s (default 40 mph = 17.8816 m/s).
    amplitude_m, frequency_hz : float, optional
        Sine: amplitude, m, and frequency, Hz (both required).
    road_class : str, optional
        Random: the ISO 8608 class, ``"A"`` .. ``"H"`` (:data:`ISO8608_GD_N0_M3`).
    seed : int, optional
        Random: the seed of the sinusoids' frequencies and phases (:meth:`random_components`).
    fade_s : float, optional
        Random: the raised-cosine fade-in from the flat road, s.
    min_frequency_cycles_per_m, max_frequency_cycles_per_m : float, optional
        Random: the spatial frequency band, cycles/m. A random road takes all of these and
        ``speed_mps`` and ``length_m`` (the stretch analysed after the fade-in, m).

    Notes
    -----
    With ``tau = t - t0`` the time since the start (r = 0 before it):

    - bump: the text gives no shape; a one-period (1 - cos) bump
      ``r = h/2 (1 - cos(2 pi v tau / L))`` for ``0 <= tau <= L / v``, 0 after;
    - hump: Gaussian ``r = h exp(-(x - xc)^2 / (2 sigma^2))``, ``x = v tau``, ``sigma = spread /
      4`` (so the hump exceeds 5 % of its height over 4.3 m, the "length of about 4 m" of line
      2125), its centre ``xc = 5 sigma`` after the start (``r(t0) = 3.7e-6 h``);
    - sine: ``r = A sin(2 pi f tau)``;
    - random (ISO 8608): ``r = g(tau) sum_k a_k sin(2 pi n_k x + phi_k)``, ``x = v tau``, with
      ``g`` rising as ``(1 - cos(pi tau / fade_s)) / 2`` to 1 at ``fade_s``
      (:meth:`random_components`).

    r, r' and r'' are evaluated analytically inside the plant's kernel.
    """

    kind: str
    height_m: float | None = None
    length_m: float | None = None
    duration_s: float | None = None
    spread_m: float | None = None
    speed_mps: float | None = None
    amplitude_m: float | None = None
    frequency_hz: float | None = None
    road_class: str | None = None
    seed: int | None = None
    fade_s: float | None = None
    min_frequency_cycles_per_m: float | None = None
    max_frequency_cycles_per_m: float | None = None

    def __post_init__(self):
        if self.kind not in ROAD_KINDS:
            raise ValueError(f"road kind {self.kind!r} unknown; expected one of {ROAD_KINDS}")
        fields = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "kind"}
        for name, value in fields.items():
            if name != "road_class" and value is not None and not math.isfinite(float(value)):
                raise ValueError(f"road {name} must be finite, got {value}")
        allowed = {"bump": {"height_m", "length_m", "duration_s", "speed_mps"},
                   "hump": {"height_m", "spread_m", "speed_mps"},
                   "sine": {"amplitude_m", "frequency_hz"},
                   "random": {"road_class", "seed", "speed_mps", "length_m", "fade_s",
                              "min_frequency_cycles_per_m", "max_frequency_cycles_per_m"}}[self.kind]
        stray = [n for n, v in fields.items() if v is not None and n not in allowed]
        if stray:
            raise ValueError(f"a {self.kind} road takes no {', '.join(stray)}")
        set_ = lambda name, value: object.__setattr__(self, name, float(value))  # noqa: E731
        if self.kind == "random":
            self._check_random()
            return
        if self.kind in ("bump", "hump"):
            speed = SPEED_40_MPH_MPS if self.speed_mps is None else float(self.speed_mps)
            if not speed > 0.0:
                raise ValueError(f"road speed_mps must be > 0, got {self.speed_mps}")
            set_("speed_mps", speed)
        if self.kind == "bump":
            if self.height_m is None:
                raise ValueError("a bump road needs height_m")
            set_("height_m", self.height_m)
            if (self.length_m is None) == (self.duration_s is None):
                raise ValueError("a bump road needs exactly one of length_m and duration_s")
            if self.length_m is not None:
                if not self.length_m > 0.0:
                    raise ValueError(f"bump length_m must be > 0, got {self.length_m}")
                set_("length_m", self.length_m)
                set_("duration_s", self.length_m / self.speed_mps)
            else:
                if not self.duration_s > 0.0:
                    raise ValueError(f"bump duration_s must be > 0, got {self.duration_s}")
                set_("duration_s", self.duration_s)
                set_("length_m", self.duration_s * self.speed_mps)
        elif self.kind == "hump":
            set_("height_m", 0.25 if self.height_m is None else self.height_m)
            spread = 3.5 if self.spread_m is None else float(self.spread_m)
            if not spread > 0.0:
                raise ValueError(f"hump spread_m must be > 0, got {self.spread_m}")
            set_("spread_m", spread)
        else:
            if self.amplitude_m is None or self.frequency_hz is None:
                raise ValueError("a sine road needs amplitude_m and frequency_hz")
            if not self.frequency_hz > 0.0:
                raise ValueError(f"sine frequency_hz must be > 0, got {self.frequency_hz}")
            set_("amplitude_m", self.amplitude_m)
            set_("frequency_hz", self.frequency_hz)

    def _check_random(self) -> None:
        if self.road_class not in ISO8608_GD_N0_M3:
            raise ValueError(f"random road class must be one of A..H, got {self.road_class!r}")
        for name in ("speed_mps", "length_m", "fade_s", "min_frequency_cycles_per_m",
                     "max_frequency_cycles_per_m"):
            value = getattr(self, name)
            if value is None or not float(value) > 0.0:
                raise ValueError(f"random road {name} must be > 0, got {value}")
            object.__setattr__(self, name, float(value))
        if not self.min_frequency_cycles_per_m < self.max_frequency_cycles_per_m:
            raise ValueError("random road band: min_frequency_cycles_per_m must be below "
                             "max_frequency_cycles_per_m")
        if self.seed is None or int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"random road seed must be an integer >= 0, got {self.seed}")
        object.__setattr__(self, "seed", int(self.seed))

    def random_components(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A random road's sinusoids (ISO 8608, the sum-of-sinusoids method).

        The band ``[min, max]_frequency_cycles_per_m`` is cut into
        :data:`RANDOM_ROAD_COMPONENTS` log-spaced bins; bin ``k`` gets one sinusoid at a
        spatial frequency drawn uniformly inside it, with the amplitude that carries the bin's
        share of the class's PSD, ``a_k = sqrt(2 integral_bin Gd(n) dn)``, and a phase drawn
        uniformly in ``[0, 2 pi)``. The draws come from ``numpy.random.default_rng(seed)``.

        Returns
        -------
        tuple of numpy.ndarray
            ``(n_cycles_per_m, amplitude_m, phase_rad)``, each of :data:`RANDOM_ROAD_COMPONENTS`.
        """
        if self.kind != "random":
            raise ValueError(f"a {self.kind} road has no random components")
        edges = np.geomspace(self.min_frequency_cycles_per_m, self.max_frequency_cycles_per_m,
                             RANDOM_ROAD_COMPONENTS + 1)
        rng = np.random.default_rng(self.seed)
        n = rng.uniform(edges[:-1], edges[1:])
        phase = rng.uniform(0.0, 2.0 * math.pi, n.size)
        lo, hi = edges[:-1], edges[1:]
        # integral of Gd(n0) (n / n0)^-2 over [lo, hi] = Gd(n0) n0^2 (1/lo - 1/hi)
        power_m2 = ISO8608_GD_N0_M3[self.road_class] * ISO8608_N0_CYCLES_PER_M ** 2 * (1.0 / lo - 1.0 / hi)
        return n, np.sqrt(2.0 * power_m2), phase

    def height_at_m(self, distance_m) -> np.ndarray:
        """A random road's height at distances along it, without the fade-in, m.

        Parameters
        ----------
        distance_m : array_like
            Distance from the profile's start, m.
        """
        n, a, phase = self.random_components()
        x = np.asarray(distance_m, dtype=float)
        return np.sin(2.0 * math.pi * np.multiply.outer(x, n) + phase) @ a

    @property
    def sigma_m(self) -> float:
        """Hump: the Gaussian's standard deviation ``spread / 4``, m (nan for other kinds)."""
        return self.spread_m / HUMP_SIGMAS_PER_SPREAD if self.kind == "hump" else math.nan

    @property
    def active_duration_s(self) -> float:
        """Time from the start until the road is flat again, s (bump: L / v; hump: 10 sigma / v;
        sine, random: inf)."""
        if self.kind == "bump":
            return self.duration_s
        if self.kind == "hump":
            return 2.0 * HUMP_LEAD_SIGMAS * self.sigma_m / self.speed_mps
        return math.inf

    def kernel_array(self, start_time_s: float) -> np.ndarray:
        """The road as the kernel reads it: ``[code, t0, p1, p2, p3]``
        (:func:`sim_backend.kernels.road_kinematics`).

        Parameters
        ----------
        start_time_s : float
            Plant time at which the profile starts, s.

        Returns
        -------
        numpy.ndarray
            float64, 5 values (random: ``5 + 3 m``, the kernel's code 4).
        """
        t0 = float(start_time_s)
        if self.kind == "random":
            n, a, phase = self.random_components()
            head = [4.0, t0, self.speed_mps, float(n.size), self.fade_s]
            return np.concatenate([head, n, a, phase])
        if self.kind == "bump":
            omega = 2.0 * math.pi * self.speed_mps / self.length_m
            return np.array([1.0, t0, self.height_m, omega, self.duration_s])
        if self.kind == "hump":
            sigma_t = self.sigma_m / self.speed_mps
            return np.array([2.0, t0, self.height_m, HUMP_LEAD_SIGMAS * sigma_t, sigma_t])
        return np.array([3.0, t0, self.amplitude_m, 2.0 * math.pi * self.frequency_hz, 0.0])

    def evaluate(self, time_s: float, start_time_s: float = 0.0) -> tuple[float, float, float]:
        """Road height, velocity and acceleration at ``time_s`` (the kernel's own function).

        Parameters
        ----------
        time_s : float
            Time, s.
        start_time_s : float
            Start time of the profile, s.

        Returns
        -------
        tuple of float
            ``(r_m, r_mps, r_mps2)``.
        """
        r, rd, rdd = road_kinematics(float(time_s), self.kernel_array(start_time_s))
        return float(r), float(rd), float(rdd)


#: The flat road (code 0) as the kernel reads it.
FLAT_ROAD = np.zeros(5)
