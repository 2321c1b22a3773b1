"""Ride comfort per ISO 2631-1:1997 for vehicle-model runs: the Wk frequency weighting of vertical
whole-body acceleration, the weighted rms, the vibration dose value and the crest factor.

The Wk weighting is the product of four analog filters (ISO 2631-1:1997, Annex A, with the
parameters of its Table 3 for Wk), ``p = j 2 pi f`` and ``w_i = 2 pi f_i``:

- band limiting, high-pass ``Hh = 1 / (1 + sqrt(2) w1/p + (w1/p)^2)``, ``f1 = 0.4 Hz``;
- band limiting, low-pass ``Hl = 1 / (1 + sqrt(2) p/w2 + (p/w2)^2)``, ``f2 = 100 Hz``;
- acceleration-velocity transition ``Ht = (1 + p/w3) / (1 + p/(Q4 w4) + (p/w4)^2)``,
  ``f3 = f4 = 12.5 Hz``, ``Q4 = 0.63``;
- upward step ``Hs = (1 + p/(Q5 w5) + (p/w5)^2) / (1 + p/(Q6 w6) + (p/w6)^2) (w5/w6)^2``,
  ``f5 = 2.37 Hz``, ``Q5 = 0.91``, ``f6 = 3.35 Hz``, ``Q6 = 0.91``.

In the time domain the weighting is that analog filter discretised by the bilinear transform at
the record's sample rate (the arithmetic of :func:`scipy.signal.bilinear_zpk` and
:func:`scipy.signal.zpk2sos` in numpy, :func:`scipy.signal.sosfilt`'s loop compiled by numba:
the same numbers without importing ``scipy.signal``), run causally from the start of the record
(the car at rest), so the filter's start-up does not fall into the window. Then, over
the window, with ``aw`` the weighted acceleration (m/s^2):

- ``iso2631_wk_rms_m_s2 = sqrt(mean(aw^2))``, m/s^2 (ISO 2631-1 eq. 1);
- ``vdv_m_s1_75 = (integral aw^4 dt)^(1/4)``, m/s^1.75 (eq. 7);
- ``crest_factor = max|aw| / rms(aw)``, dimensionless (section 6.2.1: above 9 the rms method
  alone under-rates the shocks, and the VDV is the figure to read).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["WK_PARAMETERS", "comfort_figures", "wk_response", "wk_sos", "wk_weighted"]

#: ISO 2631-1:1997 Table 3, weighting Wk: frequencies in Hz, quality factors dimensionless.
WK_PARAMETERS = {"f1_hz": 0.4, "f2_hz": 100.0, "f3_hz": 12.5, "f4_hz": 12.5, "q4": 0.63,
                 "f5_hz": 2.37, "q5": 0.91, "f6_hz": 3.35, "q6": 0.91}


def _polynomials() -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of Wk(p) as polynomials in p (highest power first)."""
    w = {k: 2 * math.pi * v for k, v in WK_PARAMETERS.items() if k.endswith("_hz")}
    q4, q5, q6 = WK_PARAMETERS["q4"], WK_PARAMETERS["q5"], WK_PARAMETERS["q6"]
    w1, w2, w3, w4, w5, w6 = (w[f"f{i}_hz"] for i in range(1, 7))
    # Hh = p^2 / (p^2 + sqrt2 w1 p + w1^2); Hl = w2^2 / (p^2 + sqrt2 w2 p + w2^2)
    num = np.polymul([1.0, 0.0, 0.0], [w2 * w2])
    den = np.polymul([1.0, math.sqrt(2) * w1, w1 * w1], [1.0, math.sqrt(2) * w2, w2 * w2])
    # Ht = (w4^2 / w3) (p + w3) / (p^2 + (w4/Q4) p + w4^2)
    num = np.polymul(num, [w4 * w4 / w3, w4 * w4])
    den = np.polymul(den, [1.0, w4 / q4, w4 * w4])
    # Hs = (w6^2 / w5^2) (p^2 + (w5/Q5) p + w5^2) / (p^2 + (w6/Q6) p + w6^2) (w5/w6)^2
    num = np.polymul(num, [1.0, w5 / q5, w5 * w5])
    den = np.polymul(den, [1.0, w6 / q6, w6 * w6])
    return num, den


def wk_response(frequency_hz) -> np.ndarray:
    """The Wk weighting (complex, dimensionless) of the analog definition at `frequency_hz`, Hz."""
    num, den = _polynomials()
    p = 2j * math.pi * np.asarray(frequency_hz, dtype=float)
    return np.polyval(num, p) / np.polyval(den, p)


def wk_sos(sample_rate_hz: float) -> np.ndarray:
    """The Wk weighting as a digital filter at `sample_rate_hz` (Hz): second-order sections of
    the bilinear transform of the analog filter. Above about a tenth of the sample rate its
    gain departs from the analog one by more than 1 % (frequency warping); the body acceleration
    of the vehicle models lies far below that at the 1 kHz control rate.

    The arithmetic of :func:`scipy.signal.tf2zpk`, :func:`scipy.signal.bilinear_zpk` and
    :func:`scipy.signal.zpk2sos` (``pairing="nearest"``) for a filter whose poles are all complex,
    as Wk's are, in numpy alone (the tests hold it to scipy's sections, to the last digit): a
    sweep's worker runs it once per process, and ``scipy.signal`` costs 0.7-1 s of CPU to import.

    Parameters
    ----------
    sample_rate_hz : float
        The record's sample rate, Hz (> 0).

    Returns
    -------
    numpy.ndarray
        Shape ``(n_sections, 6)``: ``b0, b1, b2, a0, a1, a2`` per section, ``a0 = 1``, the gain in
        the first section.
    """
    fs2 = 2.0 * float(sample_rate_hz)
    if not fs2 > 0.0 or not math.isfinite(fs2):
        raise ValueError(f"the sample rate must be a positive number of Hz, got {sample_rate_hz!r}")
    num, den = _polynomials()
    # tf2zpk: normalised by the denominator's leading coefficient, the gain the numerator's
    num, den = num / den[0], den / den[0]
    k = num[0]
    z, p = np.roots(num / num[0]), np.roots(den)
    # bilinear_zpk: the zeros beyond the numerator's degree go to z = -1
    zd = np.concatenate(((fs2 + z) / (fs2 - z), -np.ones(len(p) - len(z))))
    pd = (fs2 + p) / (fs2 - p)
    kd = k * np.real(np.prod(fs2 - z) / np.prod(fs2 - p))
    # zpk2sos, pairing "nearest": from the last section on, the pole nearest the unit circle
    # with its conjugate, and the zeros nearest it
    zd, pd = np.concatenate(_cplxreal(zd)), np.concatenate(_cplxreal(pd))
    if np.isreal(pd).any():
        raise ValueError("wk_sos pairs complex poles only")  # Wk's are (every Q above 0.5)
    sos = np.zeros((len(pd), 6))
    for si in range(len(pd) - 1, -1, -1):
        i = np.argmin(np.abs(1 - np.abs(pd)))
        p1 = pd[i]
        pd = np.delete(pd, i)
        i = np.argsort(np.abs(zd - p1))[0]
        z1 = zd[i]
        zd = np.delete(zd, i)
        if not np.isreal(z1):
            pair = [z1, z1.conj()]
        else:
            order = np.argsort(np.abs(zd - p1))
            i = order[np.nonzero(np.isreal(zd[order]))[0][0]]
            pair = [z1, zd[i]]
            zd = np.delete(zd, i)
        sos[si, :3] = np.real(np.poly(pair))
        sos[si, 3:] = np.real(np.poly([p1, p1.conj()]))
    sos[0, :3] *= kd
    return sos


def _cplxreal(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.signal``'s split of roots into the complex ones (one of each conjugate pair,
    positive imaginary part, averaged with its conjugate; sorted by real part, then imaginary
    magnitude) and the real ones (sorted), for roots whose pairs do not share a real part."""
    tol = 100 * np.finfo(float).eps
    z = z[np.lexsort((abs(z.imag), z.real))]
    real = abs(z.imag) <= tol * abs(z)
    zr = z[real].real
    z = z[~real]
    zp, zn = z[z.imag > 0], z[z.imag < 0]
    if len(zp) != len(zn) or np.any(abs(zp - zn.conj()) > tol * abs(zn)) or \
            np.any(np.diff(zp.real) <= tol * abs(zp[:-1])):
        raise ValueError("roots that are not distinct conjugate pairs")
    return (zp + zn.conj()) / 2, zr


def _sosfilt_loop(sos: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Second-order sections in transposed direct form II from rest, in the order of operations
    of ``scipy.signal.sosfilt`` (compiled by :func:`_compiled_sosfilt`)."""
    y = x.copy()
    zi = np.zeros((sos.shape[0], 2))
    for n in range(y.shape[0]):
        x_cur = y[n]
        for s in range(sos.shape[0]):
            x_new = sos[s, 0] * x_cur + zi[s, 0]
            zi[s, 0] = sos[s, 1] * x_cur - sos[s, 4] * x_new + zi[s, 1]
            zi[s, 1] = sos[s, 2] * x_cur - sos[s, 5] * x_new
            x_cur = x_new
        y[n] = x_cur
    return y


_SOSFILT = []  # the compiled _sosfilt_loop, once per process


def _compiled_sosfilt():
    """:func:`_sosfilt_loop` compiled by numba, cached on disk where a cache directory is
    writable (as :func:`sim_backend.jit.compiled`)."""
    if not _SOSFILT:
        # lazily: numba costs 0.4 s at start-up and `rig --help` must not import it; a worker
        # of a sweep has it loaded already (the plant's kernels)
        import numba

        try:
            _SOSFILT.append(numba.njit(cache=True)(_sosfilt_loop))
        except RuntimeError:  # no writable cache directory: compiled in memory
            _SOSFILT.append(numba.njit(cache=False)(_sosfilt_loop))
    return _SOSFILT[0]


def wk_weighted(accel_mps2, sample_rate_hz: float) -> np.ndarray:
    """Acceleration weighted by Wk, m/s^2 (the filter starts at rest at the first sample);
    identical to ``scipy.signal.sosfilt(wk_sos(sample_rate_hz), accel_mps2)``."""
    x = np.ascontiguousarray(accel_mps2, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"the Wk weighting takes a 1-D record, got shape {x.shape}")
    return _compiled_sosfilt()(wk_sos(sample_rate_hz), x)


def comfort_figures(accel_mps2, sample_rate_hz: float, window: slice | np.ndarray | None = None) -> dict[str, float]:
    """ISO 2631-1 figures of a vertical body acceleration record.

    Parameters
    ----------
    accel_mps2 : array_like
        Vertical body acceleration without gravity, m/s^2, evenly sampled and finite, from rest.
    sample_rate_hz : float
        Its sample rate, Hz.
    window : slice or boolean array, optional
        The samples the figures are taken over (default all); the weighting runs over the whole
        record.

    Returns
    -------
    dict of str to float
        ``iso2631_wk_rms_m_s2`` (m/s^2), ``vdv_m_s1_75`` (m/s^1.75), ``crest_factor`` (-;
        nan when the weighted rms is zero).

    Raises
    ------
    ValueError
        Fewer than two samples, or non-finite samples.
    """
    a = np.asarray(accel_mps2, dtype=float)
    if a.ndim != 1 or a.size < 2:
        raise ValueError(f"the comfort figures need a 1-D record of at least 2 samples, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("the body acceleration holds non-finite samples")
    aw = wk_weighted(a, sample_rate_hz)
    if window is not None:
        aw = aw[window]
    if aw.size < 2:
        raise ValueError("the comfort window holds fewer than 2 samples")
    rms = float(np.sqrt(np.mean(aw * aw)))
    vdv = float(np.sum(aw ** 4) / float(sample_rate_hz)) ** 0.25
    crest = float(np.max(np.abs(aw)) / rms) if rms > 0 else float("nan")
    return {"iso2631_wk_rms_m_s2": rms, "vdv_m_s1_75": vdv, "crest_factor": crest}
