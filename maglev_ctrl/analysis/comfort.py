"""Ride comfort from cabin accelerations: ISO 2631-1 frequency weightings (W_k vertical,
W_d lateral) as the analogue filters of their published definition (ISO 2631-1 Annex A,
ISO 8041), weighted RMS from time histories or from PSDs; and Sperling's ride index W_z
from his published weighting B(f) (checked for its scaling law and its two evaluation
paths; no tabulated curve was at hand to check it against).

Each weighting is the product of a band limitation (2nd-order Butterworth high pass at
f1 = 0.4 Hz and low pass at f2 = 100 Hz), an acceleration-velocity transition
``(1 + s/w3) / (1 + s/(Q4 w4) + s^2/w4^2)`` and, for W_k, an upward step
``(w5/w6)^2 (1 + s/(Q5 w5) + s^2/w5^2) / (1 + s/(Q6 w6) + s^2/w6^2)``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from ..config.params import ParameterError

__all__ = ["Weighting", "WEIGHTINGS", "weighting_gain", "weighted_rms", "weighted_rms_from_psd", "sperling_weighting",
           "sperling_index", "sperling_index_from_psd"]


@dataclass(frozen=True)
class Weighting:
    """Parameters of an ISO 2631-1 / ISO 8041 weighting (Hz); ``inf`` removes a stage."""

    name: str
    f1: float
    f2: float
    f3: float
    f4: float
    Q4: float
    f5: float = math.inf
    Q5: float = 1.0
    f6: float = math.inf
    Q6: float = 1.0
    K: float = 1.0

    def transfer(self):
        """The weighting as a ``scipy.signal.lti`` (numerator, denominator in s)."""
        from scipy import signal

        w1, w2 = 2 * math.pi * self.f1, 2 * math.pi * self.f2
        q1 = 1 / math.sqrt(2)
        num = np.poly1d([1.0, 0.0, 0.0]) * w2 ** 2
        den = np.poly1d([1.0, w1 / q1, w1 ** 2]) * np.poly1d([1.0, w2 / q1, w2 ** 2])
        if math.isfinite(self.f3):
            w3, w4 = 2 * math.pi * self.f3, 2 * math.pi * self.f4
            num = num * np.poly1d([1 / w3, 1.0])
            den = den * np.poly1d([1 / w4 ** 2, 1 / (self.Q4 * w4), 1.0])
        if math.isfinite(self.f5):
            w5, w6 = 2 * math.pi * self.f5, 2 * math.pi * self.f6
            num = num * np.poly1d([1 / w5 ** 2, 1 / (self.Q5 * w5), 1.0]) * (w5 / w6) ** 2
            den = den * np.poly1d([1 / w6 ** 2, 1 / (self.Q6 * w6), 1.0])
        return signal.lti(self.K * num.coeffs, den.coeffs)


WEIGHTINGS = {
    # ISO 2631-1:1997 Table A.2 / ISO 8041 Table 3.1
    "Wk": Weighting("Wk", 0.4, 100.0, 12.5, 12.5, 0.63, 2.37, 0.91, 3.35, 0.91),
    "Wd": Weighting("Wd", 0.4, 100.0, 2.0, 2.0, 0.63),
}


def _weighting(name: str) -> Weighting:
    try:
        return WEIGHTINGS[name]
    except KeyError:
        raise ParameterError(f"weighting {name!r}; expected one of {sorted(WEIGHTINGS)} (W_k vertical, W_d "
                             f"lateral)") from None


def weighting_gain(name: str, freq_hz) -> np.ndarray:
    """|W(j 2 pi f)| of a weighting at the given frequencies."""
    w = _weighting(name)
    tf = w.transfer()
    f = np.atleast_1d(np.asarray(freq_hz, float))
    _, h = tf.freqresp(2 * math.pi * f)
    return np.abs(h)


def weighted_rms(acc: np.ndarray, dt: float, name: str = "Wk", t_min_s: float = 0.0) -> float:
    """Frequency-weighted RMS (m/s^2) of an acceleration history sampled every ``dt`` s:
    the exact analogue filter discretised by its zero-order-hold equivalent at dt."""
    from scipy import signal

    if not dt > 0:
        raise ParameterError(f"weighted_rms: dt = {dt!r}; expected a positive sample time in s")
    _weighting(name)  # an unknown name: its one-line error before any work
    t = np.arange(len(acc)) * dt
    u = np.asarray(acc, float)
    y = _response_from_rest(_discrete_map(name, float(dt)), u) if len(u) > 1 else \
        signal.lsim(_weighting(name).transfer(), u, t)[1]
    y = y[t >= t_min_s]
    return float(np.sqrt(np.mean(y ** 2)))


@functools.lru_cache(maxsize=16)
def _discrete_map(name: str, dt: float) -> tuple[np.ndarray, ...]:
    """``(Ad, Bd0, Bd1, C, D)`` of a weighting's state-space model sampled every ``dt`` with
    linear interpolation between samples, the discrete map of ``scipy.signal.lsim`` (the
    exponential of the augmented matrix), once per weighting and step in a process."""
    from scipy import linalg

    ss = _weighting(name).transfer().to_ss()
    A, B, C, D = (np.asarray(M, float) for M in (ss.A, ss.B, ss.C, ss.D))
    n = A.shape[0]
    M = np.zeros((n + 2, n + 2))
    M[:n, :n], M[:n, n:n + 1], M[n, n + 1] = A * dt, B * dt, 1.0
    E = linalg.expm(M.T).T  # lsim's own exponential (of the transpose: row-vector states)
    Ad, Bd1 = E[:n, :n], E[:n, n + 1]
    Bd0 = E[:n, n] - Bd1
    out = (Ad, Bd0, Bd1, C[0], D[0, 0:1])
    for a in out:
        a.setflags(write=False)
    return out


def _response_from_rest(discrete: tuple[np.ndarray, ...], u: np.ndarray) -> np.ndarray:
    """The response from rest of a single-input single-output system, given by its
    discrete map ``(Ad, Bd0, Bd1, C, D)`` (:func:`_discrete_map`), to the samples ``u``
    linearly interpolated between samples: ``x_i = Ad x_(i-1) + Bd0 u_(i-1) + Bd1 u_i``,
    the map of ``scipy.signal.lsim``, with the recursion run as a prefix scan over powers of
    ``Ad`` instead of a loop over the samples.  The sums are the same, taken in another
    order (the RMS agrees with ``lsim`` to 1e-15).  Before the first non-zero input the
    system is at rest and the response is zero: the scan starts at the last zero sample
    (a cabin on a smooth track before the first span: two thirds of the base case)."""
    Ad, Bd0, Bd1, C, D = discrete
    y = np.zeros(len(u))
    nonzero = np.flatnonzero(u)
    if not nonzero.size:
        return y
    u = u[max(int(nonzero[0]) - 1, 0):]
    N, n = len(u), Ad.shape[0]
    # x_i = sum_j Ad^(i-j) f_j as a prefix scan: after level l every x_i holds the terms
    # j > i - 2^(l+1); 13 levels of (n x n) @ (n x N) products for 7200 samples
    X, work = np.zeros((n, N)), np.empty((n, N))
    np.add(np.outer(Bd0, u[:-1]), np.outer(Bd1, u[1:]), out=X[:, 1:])  # forcing of steps 1..N-1
    P, s = Ad, 1
    while s < N:
        X[:, s:] += np.matmul(P, X[:, :-s], out=work[:, :N - s])
        P, s = P @ P, 2 * s
    y[len(y) - N:] = C @ X + D[0] * u
    return y


def weighted_rms_from_psd(freq_hz: np.ndarray, psd: np.ndarray, name: str = "Wk") -> float:
    """Weighted RMS from a one-sided acceleration PSD ((m/s^2)^2/Hz) on a frequency grid."""
    g = weighting_gain(name, freq_hz)
    return float(np.sqrt(np.trapezoid(g ** 2 * np.asarray(psd, float), freq_hz)))


# --------------------------------------------------------------------------- Sperling
def sperling_weighting(freq_hz, direction: str = "vertical") -> np.ndarray:
    """Sperling's frequency weighting B(f) (acceleration in cm/s^2):
    ``B_v(f) = 0.588 sqrt((1.911 f^2 + (0.25 f^2)^2) / ((1 - 0.277 f^2)^2 + (1.563 f - 0.0368 f^3)^2))``
    for vertical and ``B_h = 1.25 B_v`` for lateral vibration."""
    if direction not in ("vertical", "lateral"):
        raise ParameterError(f"sperling_weighting: direction {direction!r}; expected 'vertical' or 'lateral'")
    f = np.asarray(freq_hz, float)
    num = 1.911 * f ** 2 + (0.25 * f ** 2) ** 2
    den = (1 - 0.277 * f ** 2) ** 2 + (1.563 * f - 0.0368 * f ** 3) ** 2
    b = 0.588 * np.sqrt(num / den)
    return b * (1.25 if direction == "lateral" else 1.0)


def sperling_index_from_psd(freq_hz, psd, direction: str = "vertical", band_hz=(0.5, 30.0)) -> float:
    """Sperling ride index ``W_z = (int B(f)^2 G(f) df)^(1/6.67)`` over ``band_hz``, with G the
    one-sided acceleration PSD in (cm/s^2)^2/Hz (input in (m/s^2)^2/Hz, converted here).
    For one sine of amplitude a [cm/s^2] this is ``(B^2 a^2 / 2)^(1/6.67)``: W_z grows as
    a^0.3, Sperling's law."""
    f = np.asarray(freq_hz, float)
    G = np.asarray(psd, float) * 1e4  # (m/s^2)^2 -> (cm/s^2)^2
    sel = (f >= band_hz[0]) & (f <= band_hz[1])
    if sel.sum() < 2:
        raise ParameterError(f"sperling_index_from_psd: fewer than 2 frequencies in the band {band_hz} Hz")
    val = np.trapezoid(sperling_weighting(f[sel], direction) ** 2 * G[sel], f[sel])
    return float(val ** (1 / 6.67))


def sperling_index(acc: np.ndarray, dt: float, direction: str = "vertical", t_min_s: float = 0.0) -> float:
    """Sperling ride index of an acceleration history (m/s^2) from its Welch PSD."""
    from scipy.signal import welch

    if not dt > 0:
        raise ParameterError(f"sperling_index: dt = {dt!r}; expected a positive sample time in s")
    a = np.asarray(acc, float)[int(round(t_min_s / dt)):]
    nper = min(len(a), int(2 ** np.ceil(np.log2(20.0 / dt))))  # 20 s segments: 0.05 Hz resolution
    if nper == len(a) > 1:  # one segment: Welch's estimate is the Hann-windowed periodogram
        f, P = _periodogram(a, 1 / dt, _hann(nper))
    else:
        f, P = welch(a, fs=1 / dt, nperseg=nper, window=_hann(nper) if nper > 0 else "hann", detrend="constant")
    return sperling_index_from_psd(f, P, direction)


def _periodogram(a: np.ndarray, fs: float, window: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``scipy.signal.welch`` of ``a`` when its one segment is the whole record (``nperseg =
    len(a)``, detrend 'constant', density scaling, one-sided): the mean removed, the window
    applied, ``|rfft|^2 / (fs sum w^2)``, doubled except at 0 Hz and Nyquist.  The same
    numbers to rounding (5e-15 of the peak), without Welch's segment machinery (a run's
    record shorter than 20 s: 0.07 against 0.54 ms for 7200 samples).  The window's energy is
    summed as Welch sums it, not by a BLAS dot product, whose last bit depends on where the
    array lies in memory (two processes gave two values: a parallel sweep's table differed
    from one process's)."""
    from scipy import fft

    P = np.abs(fft.rfft((a - a.mean()) * window)) ** 2 / (fs * (window * window).sum())
    P[1:None if len(a) % 2 else -1] *= 2
    return fft.rfftfreq(len(a), 1 / fs), P


@functools.lru_cache(maxsize=8)
def _hann(n: int) -> np.ndarray:
    """``scipy.signal.get_window("hann", n)`` (the window ``welch`` makes of the name), once
    per length in a process: a run's histories have one length, and building the window
    is a quarter of the Welch estimate of one."""
    from scipy.signal import get_window

    w = get_window("hann", n)
    w.setflags(write=False)
    return w
