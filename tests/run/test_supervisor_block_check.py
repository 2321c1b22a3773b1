"""The supervisor's quick block check gives the events of the full check: randomized blocks of
quantised noise with stuck runs, saturation, NaN and limit excursions, checked tick by tick
against the check as it was before the quick path advanced stuck runs (issue 12)."""

import math

import numpy as np
import pytest

from rig.config import load_config
from rig.run.supervisor import DeviceHealth, LoopHealth, Supervisor

FRESH = {"road_motor": DeviceHealth(0.001, 0.006, 0, "enabled_torque"),
         "control_strut": DeviceHealth(0.0, 0.003, 0, "released")}
QUIET = {"crank_speed_rad_s": 10.0, "motor_current_a": 6.0, "motor_torque_nm": 1.0,
         "strut_position_m": 0.34, "strut_velocity_mps": 0.0, "strut_force_n": 100.0,
         "strut_lock_command_m": math.nan}
LSB_G = 10.0 / 2**16 / 0.1  # one DAQ count at +-10 V, 100 mV/g


class _ReferenceSupervisor(Supervisor):
    """The block check before issue 12: the quick path only when no channel repeats its last
    sample, the full check otherwise."""

    def _check_block(self, out, time_s, block, rows=None):
        n_ch, n = block.shape
        sensors = self.safety.sensors
        if not self._block_busy and n >= 2 and sensors.stuck_samples > n:
            if (((block >= self._fast_lo) & (block <= self._fast_hi)).all()
                    and not (block[:, -1] == block[:, -2]).any()):
                self._stuck_run[:] = 0
                self._last_sample = block[:, -1].copy()
                return
        self._block_busy = True
        self._check_block_full(out, time_s, block)
        self._block_busy = bool(
            any(self._sensor_active.values()) or any(self._sat_run) or self._stuck_run.any()
            or any(lv.run or lv.active for levels in self._accel_levels for lv in levels))


EPISODES = ["stuck", "stuck_short", "saturated", "nan", "soft", "hard", "spike"]


def _blocks(seed, n_ticks, n, episodes=EPISODES):
    """Quantised noise (coarse enough that samples often repeat) with episodes: a channel stuck
    for a while, saturated, NaN, beyond its soft or hard limit."""
    rng = np.random.default_rng(seed)
    episode, left, channel, value = None, 0, 0, 0.0
    for _ in range(n_ticks):
        block = np.round(rng.normal(0.0, rng.choice([0.5, 2.0, 8.0]) * LSB_G, (3, n)) / LSB_G) * LSB_G
        if left == 0 and rng.random() < 0.03:
            episode = rng.choice(episodes)
            left = int(rng.integers(1, 80)) if episode != "stuck" else int(rng.integers(40, 70))
            channel, value = int(rng.integers(3)), float(block[0, 0])
        if left:
            left -= 1
            if episode in ("stuck", "stuck_short"):
                block[channel] = value
            elif episode == "saturated":
                block[channel, int(rng.integers(n)):] = 99.0
            elif episode == "nan":
                block[channel, int(rng.integers(n))] = math.nan
            elif episode == "soft":
                block[channel] += 6.0 * (1 + channel)
            elif episode == "hard":
                block[channel] += 25.0
            elif episode == "spike":
                block[channel, int(rng.integers(n))] = 30.0
            elif episode == "inf":  # one infinity, or two of opposite sign (their sum is NaN)
                block[channel, int(rng.integers(n))] = math.inf
                if rng.random() < 0.5:
                    block[channel, int(rng.integers(n))] = -math.inf
        yield block


@pytest.mark.parametrize("seed,n,stuck_samples,episodes", [
    (0, 5, 250, EPISODES), (1, 5, 12, EPISODES), (2, 1, 7, EPISODES), (3, 5, 0, EPISODES),
    (4, 7, 3, EPISODES), (5, 20, 12, EPISODES),
    (6, 5, 250, EPISODES + ["inf"]),  # infinities in the scalar quick path
    (7, 70, 250, EPISODES),  # blocks longer than QUICK_BLOCK_SAMPLES: the full check
])
def test_quick_path_gives_the_events_of_the_full_check(seed, n, stuck_samples, episodes):
    config = load_config(overrides={"safety": {"sensors": {"stuck_samples": stuck_samples}}})
    new, old = Supervisor(config), _ReferenceSupervisor(config)
    n_events = 0
    for i, block in enumerate(_blocks(seed, 3000 if n < 50 else 600, n, episodes)):
        t = i * 0.001
        got = new.check(t, QUIET, block, FRESH, LoopHealth())
        want = old.check(t, QUIET, block.copy(), FRESH, LoopHealth())
        assert got == want, (i, got, want)
        assert (new.exceeding, new.action) == (old.exceeding, old.action), i
        assert new._stuck_run.tolist() == old._stuck_run.tolist(), i
        n_events += len(got)
    assert n_events > 10  # the episodes raised events (and cleared them)
    assert new.events == old.events and new.counts == old.counts


def test_repeated_last_samples_take_the_quick_path():
    """Quantised noise repeats the last sample often; the quick path now holds there."""
    sup = Supervisor(load_config())
    full_checks = []
    original = sup._check_block_full
    sup._check_block_full = lambda *a: (full_checks.append(1), original(*a))
    rng = np.random.default_rng(7)
    repeats = 0
    at_rest = {**QUIET, "crank_speed_rad_s": 0.0}  # 1 LSB of noise with a turning crank is a disconnected input
    for i in range(2000):
        block = np.round(rng.normal(0.0, 1.0 * LSB_G, (3, 5)) / LSB_G) * LSB_G
        repeats += bool((block[:, -1] == block[:, -2]).any())
        assert sup.check(i * 0.001, at_rest, block, FRESH, LoopHealth()) == []
    assert repeats > 500 and not full_checks
