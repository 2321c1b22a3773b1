"""ISO 8608 random roads (:mod:`sim_backend.roads`, kind ``random``): the class levels against
the standard's table, the generated profile's displacement PSD against the class's Gd(n), its
waviness, and its determinism by seed."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.signal as sps

from sim_backend.kernels import road_kinematics
from sim_backend.roads import ISO8608_GD_N0_M3, ISO8608_N0_CYCLES_PER_M, RoadProfile, iso8608_psd_m3

SPEED_MPS = 20.0
STEP_M = 0.05          # 20 samples per metre: Nyquist 10 cycles/m, above the band's 2.83
LENGTH_M = 4000.0
#: Band power in each octave band within this fraction of the class's (8 seeds measured: worst
#: octave 3.5 % .. 10.6 %; one sinusoid a 1/25 octave bin, so a band edge splits a bin).
BAND_TOLERANCE = 0.15


def _road(road_class="C", seed=3, **kw) -> RoadProfile:
    fields = dict(kind="random", road_class=road_class, seed=seed, speed_mps=SPEED_MPS, length_m=LENGTH_M,
                  fade_s=0.01, min_frequency_cycles_per_m=0.011, max_frequency_cycles_per_m=2.83)
    fields.update(kw)
    return RoadProfile(**fields)


def _profile_m(road: RoadProfile) -> np.ndarray:
    """The road's height every STEP_M after its fade-in, through the plant kernel's own function."""
    array = road.kernel_array(0.0)
    times_s = road.fade_s + np.arange(0.0, LENGTH_M, STEP_M) / SPEED_MPS
    return np.array([road_kinematics(t, array)[0] for t in times_s])


def test_class_levels_are_iso_8608_table_geometric_means():
    # ISO 8608:2016, Table 1 (Gd(n0) at n0 = 0.1 cycles/m, geometric mean, 1e-6 m^3)
    table = {"A": 16, "B": 64, "C": 256, "D": 1024, "E": 4096, "F": 16384, "G": 65536, "H": 262144}
    assert ISO8608_N0_CYCLES_PER_M == 0.1
    for road_class, level in table.items():
        assert ISO8608_GD_N0_M3[road_class] == pytest.approx(level * 1e-6, rel=1e-12)
    assert iso8608_psd_m3("C", [0.1, 1.0]) == pytest.approx([256e-6, 2.56e-6])


@pytest.mark.parametrize("road_class, seed", [("A", 1), ("D", 2), ("H", 3)])
def test_displacement_psd_follows_the_class_with_waviness_2(road_class, seed):
    """Welch over distance (409.6 m segments, 0.0024 cycles/m bins) of 4 km of road: the power in
    each octave from 0.05 to 1.6 cycles/m within 15 % of the class's, the fitted slope
    -2 +- 0.05."""
    height_m = _profile_m(_road(road_class, seed))
    n, psd = sps.welch(height_m, fs=1.0 / STEP_M, nperseg=8192)  # over distance: cycles/m, m^3
    dn = n[1] - n[0]
    centres = 0.05 * 2.0 ** np.arange(6)                # octaves, 0.05 .. 1.6 cycles/m
    measured, expected = [], []
    for centre in centres:
        lo, hi = centre * 2 ** -0.5, centre * 2 ** 0.5
        inside = (n >= lo) & (n < hi)
        measured.append(psd[inside].sum() * dn)
        expected.append(ISO8608_GD_N0_M3[road_class] * ISO8608_N0_CYCLES_PER_M ** 2 * (1 / n[inside][0]
                        - 1 / (n[inside][-1] + dn)))
    ratio = np.array(measured) / np.array(expected)
    assert np.all(np.abs(ratio - 1.0) < BAND_TOLERANCE), ratio
    # waviness: slope of log band level against log centre frequency
    level = np.array(measured) / (centres * (2 ** 0.5 - 2 ** -0.5))
    slope = np.polyfit(np.log10(centres), np.log10(level), 1)[0]
    assert slope == pytest.approx(-2.0, abs=0.05)


def test_same_seed_same_profile_another_seed_another():
    first, again, other = (_road(seed=s).kernel_array(1.0) for s in (7, 7, 8))
    np.testing.assert_array_equal(first, again)
    times_s = 1.5 + np.linspace(0.0, 5.0, 500)
    a = [road_kinematics(t, first)[0] for t in times_s]
    b = [road_kinematics(t, other)[0] for t in times_s]
    assert not np.allclose(a, b)
    # both are roads of the same class: rms within a factor of two of each other
    assert 0.5 < np.std(a) / np.std(b) < 2.0


def test_fade_in_is_continuous_from_the_flat_road():
    road = _road(fade_s=1.0)
    array = road.kernel_array(2.0)
    assert road_kinematics(1.999, array) == (0.0, 0.0, 0.0)
    r, rd, _ = road_kinematics(2.0 + 1e-6, array)
    assert abs(r) < 1e-9 and abs(rd) < 1e-3
    # after the fade the kernel plays the undamped sum of sinusoids
    x_m = np.array([30.0, 55.5])
    heights = [road_kinematics(2.0 + x / SPEED_MPS, array)[0] for x in x_m]
    np.testing.assert_allclose(heights, road.height_at_m(x_m), rtol=1e-9, atol=1e-12)


def test_velocity_is_the_height_derivative():
    array = _road().kernel_array(0.0)
    t, h = 3.0, 1e-6
    r_plus, r_minus = road_kinematics(t + h, array)[0], road_kinematics(t - h, array)[0]
    assert road_kinematics(t, array)[1] == pytest.approx((r_plus - r_minus) / (2 * h), rel=1e-4)


@pytest.mark.parametrize("fields, message", [
    ({"road_class": "Z"}, "class"), ({"speed_mps": 0.0}, "speed_mps"), ({"length_m": -1.0}, "length_m"),
    ({"min_frequency_cycles_per_m": 3.0}, "band"), ({"seed": -1}, "seed"), ({"amplitude_m": 0.1}, "takes no"),
])
def test_bad_random_roads_are_refused(fields, message):
    with pytest.raises(ValueError, match=message):
        _road(**fields)


def test_rms_height_matches_the_class_integral():
    road = _road("B")
    _, a, _ = road.random_components()
    expected_m2 = ISO8608_GD_N0_M3["B"] * 0.01 * (1 / 0.011 - 1 / 2.83)
    assert math.sqrt(np.sum(a * a) / 2) == pytest.approx(math.sqrt(expected_m2), rel=1e-9)
