"""Surface irregularity of the two reaction plates (Sec. 3.2, Eqs. 34a-34b, Table 5).

Conventions
-----------
* ``Omega`` is the **circular** wavenumber in rad/m; a harmonic is ``cos(Omega x - theta)``.
* PSDs are **one-sided** in Omega: the variance of a profile is ``integral_0^inf S(Omega) dOmega``.
  With Table 5's A printed in m, Eq. (34a) is read as m^2/(rad/m).
* Four plate channels:
  ``vertical_left``, ``vertical_right`` (vertical rail profile z_r, **positive downward** like
  z: a positive value moves the reaction plate down and closes the gap, PAPER-NOTES),
  ``lateral_left``, ``lateral_right`` (lateral profile y_r, positive +y).
  "right" is the reaction plate on the **+y side** (magnets with e_ky > 0), "left" the -y
  side: in the right-handed frame with x forward and z down, +y points to the right of the
  direction of travel.
* x is the global track coordinate (the same x as :class:`maglev_ctrl.guideway.Layout`).

Two descriptions of the two plates
----------------------------------
``independent`` (the paper's Sec. 3.2): each channel is its own realisation of Eq. (34a).
``coherent`` (:class:`CoherentProfile`): four independent processes, the mean vertical
profile, the cross-level ``c = z_right - z_left``, the mean alignment and the gauge
``g = y_right - y_left``, each with its own spectrum (the FRA class spectra, by default
splitting each plate's Table 5 spectrum, :func:`coherent_component_psds`), give the
channels by :data:`MIXING`: left = mean - difference / 2, right = mean + difference / 2.

Synthesis (Eq. 34b)
-------------------
``w(x) = sum_i a_i cos(Omega_i x - theta_i)``, ``a_i = sqrt(2 S(Omega_i) dOmega)``.  The
wavenumbers are the integer multiples of dOmega inside the band,
``Omega_i = m_i dOmega`` for ``Omega_min <= m_i dOmega <= Omega_max`` (a midpoint rule: harmonic i
stands for [Omega_i - dOmega/2, Omega_i + dOmega/2]).  This choice makes every profile exactly
periodic with period ``2 pi / dOmega`` (3141.6 m for dOmega = 0.002) and puts every harmonic on
an FFT bin, which the fast evaluator uses.  Phases are drawn from
``numpy.random.default_rng(seed).uniform(0, 2 pi, N)`` once per channel, in the channel order
above.  Grades: ``good``/``normal``/``poor`` apply ``grade_factor.<grade>`` to the PSD
(``grade_scales = 'psd'``, amplitude x sqrt(factor)) or to the amplitude
(``grade_scales = 'amplitude'``); ``none`` gives zero profiles.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
from collections import OrderedDict
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..config.params import ParameterError, Params
from .hermite import compiled_hermite, quintic_basis, request_hermite

__all__ = [
    "CHANNELS",
    "GRADES",
    "psd_eq34a",
    "psd_fra_class",
    "psd_seven_parameter",
    "fra_constants",
    "COMPONENTS",
    "PLATES",
    "MIXING",
    "harmonic_wavenumbers",
    "IrregularityProfile",
    "CoherentProfile",
    "PSDFit",
    "fit_psd",
    "bogie_base",
    "TrackGeometryReport",
    "track_geometry_report",
    "coherent_component_psds",
    "MeasuredProfile",
    "load_profile",
]

CHANNELS = ("vertical_left", "vertical_right", "lateral_left", "lateral_right")
GRADES = ("none", "good", "normal", "poor")
PLATES = ("independent", "coherent")
#: the processes of the coherent description: cross-level c = z_right - z_left and gauge
#: g = y_right - y_left (z down, y to the right), so c > 0 lowers the right plate and g > 0
#: widens the plate spacing
COMPONENTS = ("mean_vertical", "cross_level", "mean_lateral", "gauge")
#: plate channel (row, CHANNELS order) = MIXING @ component (column, COMPONENTS order):
#: left = mean - difference / 2, right = mean + difference / 2
MIXING = np.array([[1.0, -0.5, 0.0, 0.0],
                   [1.0, 0.5, 0.0, 0.0],
                   [0.0, 0.0, 1.0, -0.5],
                   [0.0, 0.0, 1.0, 0.5]])
MIXING.setflags(write=False)
_CSV_MAGIC = "maglev_ctrl irregularity profile"

# The fast evaluator's FFT grids, shared by every profile of the same content in this
# process (a speed sweep, the runs of a benchmark, a notebook re-running a scenario all
# synthesise the same realisation again): key = SHA-256 of the harmonics' multipliers,
# amplitudes and phases and the grid size, so a changed profile can never meet a stale
# grid.  Each grid is (5, M) float64 (5.2 MB for the default band); least recently used
# grids are dropped beyond GRID_CACHE_SIZE.
GRID_CACHE_SIZE = 16
#: points per block of the fast evaluator (its work arrays of a block, about 20 of them,
#: fit the processor's cache)
HERMITE_BLOCK = 4096
_GRID_CACHE: "OrderedDict[str, np.ndarray]" = OrderedDict()


def _grid_key(multipliers: np.ndarray, delta_Omega: float, amplitudes: np.ndarray, phases: np.ndarray,
              M: int) -> str:
    h = hashlib.sha256()
    for a in (np.ascontiguousarray(multipliers, np.int64), np.ascontiguousarray(amplitudes, float),
              np.ascontiguousarray(phases, float), np.array([delta_Omega, M], float)):
        h.update(a.tobytes())
    return h.hexdigest()


def _synthesize_grid(multipliers: np.ndarray, wavenumbers: np.ndarray, amplitudes: np.ndarray,
                     phases: np.ndarray, M: int) -> np.ndarray:
    """(5, M) values of d^r w/dx^r, r = 0..4, at x_j = j h: the real inverse FFT of the
    half spectrum (every m_i is below M/2, so Re sum_i C_i e^(2 pi i m_i j / M) is the
    real transform of C/2)."""
    g = np.zeros((5, M))
    if multipliers.size:
        base = 0.5 * amplitudes * np.exp(-1j * phases)
        iW = 1j * wavenumbers
        C = np.zeros(M // 2 + 1, dtype=complex)
        for r in range(5):
            C[multipliers] = base * iW ** r
            g[r] = np.fft.irfft(C, M) * M
    g.setflags(write=False)
    return g


def cached_grid(multipliers: np.ndarray, delta_Omega: float, wavenumbers: np.ndarray, amplitudes: np.ndarray,
                phases: np.ndarray, M: int) -> np.ndarray:
    """The fast evaluator's grid of one channel, from the process-wide content-keyed cache
    (built on a miss)."""
    key = _grid_key(multipliers, delta_Omega, amplitudes, phases, M)
    g = _GRID_CACHE.get(key)
    if g is None:
        g = _synthesize_grid(multipliers, wavenumbers, amplitudes, phases, M)
        _GRID_CACHE[key] = g
        while len(_GRID_CACHE) > GRID_CACHE_SIZE:
            _GRID_CACHE.popitem(last=False)
    else:
        _GRID_CACHE.move_to_end(key)
    return g


def psd_eq34a(Omega: Any, A: float, Omega1: float, Omega2: float) -> np.ndarray:
    """Eq. (34a): ``S(Omega) = A Omega2^2 / ((Omega^2 + Omega1^2)(Omega^2 + Omega2^2))``.

    One-sided, per rad/m; with A in m (Table 5) the result is in m^2/(rad/m).  ``Omega``
    in rad/m (scalar or array)."""
    W = np.asarray(Omega, dtype=float)
    return A * Omega2 ** 2 / ((W ** 2 + Omega1 ** 2) * (W ** 2 + Omega2 ** 2))



def psd_seven_parameter(Omega: Any, A: float, B: float, C: float, D: float, E: float, F: float,
                        G: float) -> np.ndarray:
    """The seven-parameter form ``S(f) = A (f^2 + B f + C) / (f^4 + D f^3 + E f^2 + F f + G)``
    in the spatial frequency ``f = Omega / (2 pi)`` (cycles/m), the form of the Chinese
    main-line track spectra and of the fitted spectra of the Shanghai high-speed maglev
    line (Shi, Fang, Wang & Zhao, J. Zhejiang Univ. Sci. A 15(6) 385-394, 2014,
    doi:10.1631/jzus.A1300163).  SI: S(f) in m^2/(1/m), so A in m^2/m (a coefficient
    quoted for mm^2 is 1e-6 times it in m^2), B in 1/m, C 1/m^2, D 1/m, E 1/m^2, F 1/m^3,
    G 1/m^4.  Returned per rad/m like every spectrum here: ``S(Omega) = S(f) / (2 pi)``."""
    f = np.asarray(Omega, dtype=float) / (2 * np.pi)
    return A * (f ** 2 + B * f + C) / (f ** 4 + D * f ** 3 + E * f ** 2 + F * f + G) / (2 * np.pi)

def _fra_psd(Omega: Any, kind: str, c: Mapping[str, float]) -> np.ndarray:
    """The FRA class spectra from the constants ``c`` (k, Omega_c, A_v, A_a, Omega_s of one
    class, SI): see :func:`psd_fra_class`."""
    W2 = np.asarray(Omega, dtype=float) ** 2
    Oc2 = c["Omega_c"] ** 2
    A = c["A_v"] if kind in ("vertical", "cross_level") else c["A_a"]
    if kind in ("vertical", "lateral"):
        return c["k"] * A * Oc2 / (W2 * (W2 + Oc2))
    return 4 * c["k"] * A * Oc2 / ((W2 + Oc2) * (W2 + c["Omega_s"] ** 2))


FRA_KINDS = ("vertical", "lateral", "cross_level", "gauge")


def fra_constants(p: Params | Mapping[str, Any], track_class: int | None = None) -> dict[str, float]:
    """The FRA constants of one class (default ``irregularity.fra.track_class``) from the
    parameter set (``models/irregularity_fra.toml``): k, Omega_c, A_v, A_a (m^2 rad/m),
    Omega_s (rad/m) and the class."""
    sec = p.section("irregularity") if isinstance(p, Params) else dict(p)
    cls_ = sec["fra.track_class"] if track_class is None else track_class
    if isinstance(cls_, bool) or cls_ not in range(1, len(sec["fra.A_v"]) + 1):
        raise ParameterError(f"irregularity: key 'irregularity.fra.track_class': FRA track class {cls_!r} is unknown; "
                             f"expected 1..{len(sec['fra.A_v'])}")
    i = int(cls_) - 1
    return {"track_class": int(cls_), "k": sec["fra.k"], "Omega_c": sec["fra.Omega_c"], "A_v": sec["fra.A_v"][i],
            "A_a": sec["fra.A_a"][i], "Omega_s": sec["fra.Omega_s"][i]}


def psd_fra_class(Omega: Any, track_class: int, kind: str = "vertical", params: Params | None = None) -> np.ndarray:
    """Classical FRA spectrum of track class 1..6 (a separate named spectrum, not Eq. 34a).

    ``kind``: 'vertical' (profile) or 'lateral' (alignment), ``S = k A Omega_c^2 /
    (Omega^2 (Omega^2 + Omega_c^2))`` with A = A_v or A_a; 'cross_level' or 'gauge'
    (the difference of the two plates), ``S = 4 k A Omega_c^2 / ((Omega^2 + Omega_c^2)
    (Omega^2 + Omega_s^2))``.  One-sided, m^2/(rad/m), Omega in rad/m (> 0 for the first
    two, which diverge as 1/Omega^2).  The constants are parameters
    (``irregularity.fra.*``, with their source); ``params`` defaults to the packaged set.

    The profile and alignment are read as the spectra of the *mean* of the two plates: then
    at short wavelengths S_c -> 4 S_v, the difference of two independent plates, and at long
    wavelengths the cross-level stays bounded while the profile grows, i.e. the plates move
    together.  See README 'Irregularity of the two plates'."""
    if kind not in FRA_KINDS:
        raise ParameterError(f"psd_fra_class: kind {kind!r} is unknown; expected one of {FRA_KINDS}")
    if params is None:
        from ..config.params import default_params

        params = default_params()
    if isinstance(track_class, bool) or track_class not in range(1, 7):
        raise ParameterError(f"psd_fra_class: track class {track_class!r} is unknown; expected 1..6")
    return _fra_psd(Omega, kind, fra_constants(params, track_class))


def harmonic_wavenumbers(delta_Omega: float, Omega_min: float, Omega_max: float) -> np.ndarray:
    """Integer multipliers m_i with ``Omega_min <= m_i dOmega <= Omega_max`` (so
    ``Omega_i = m_i * delta_Omega``); a relative tolerance of 1e-9 on the band edges."""
    for name, v in (("delta_Omega", delta_Omega), ("Omega_min", Omega_min), ("Omega_max", Omega_max)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise ParameterError(f"irregularity: '{name}' = {v!r}; expected a positive wavenumber in rad/m")
    if Omega_min >= Omega_max:
        raise ParameterError(f"irregularity: 'Omega_min' = {Omega_min!r} is not below 'Omega_max' = "
                             f"{Omega_max!r}; expected Omega_min < Omega_max")
    lo = math.ceil(Omega_min / delta_Omega - 1e-9)
    hi = math.floor(Omega_max / delta_Omega + 1e-9)
    if hi < lo:
        raise ParameterError(f"irregularity: no multiple of delta_Omega = {delta_Omega!r} lies in "
                             f"[{Omega_min!r}, {Omega_max!r}]; expected a band wider than delta_Omega")
    return np.arange(max(lo, 1), hi + 1, dtype=np.int64)


def _check_channel(channel: str) -> str:
    if channel not in CHANNELS:
        raise ParameterError(f"irregularity channel {channel!r} is unknown; expected one of {CHANNELS}")
    return channel


def _check_order(order: Any) -> int:
    if isinstance(order, bool) or order not in (0, 1, 2):
        raise ParameterError(f"derivative order {order!r}; expected 0, 1 or 2")
    return int(order)


def _top_orders(requests) -> dict[str, int]:
    """The highest order asked of each channel, channels in name order (one compiled
    evaluator per list of orders, whatever order the requests came in)."""
    top: dict[str, int] = {}
    for channel, order in requests:
        top[channel] = max(top.get(channel, 0), order)
    return dict(sorted(top.items()))


class _ProfileBase:
    """Shared output helpers: sampling, PSD estimate, plot."""

    metadata: dict

    def evaluate(self, channel: str, x: Any, order: int = 0) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def target_psd(self, channel: str, Omega: Any) -> np.ndarray | None:
        """The PSD the profile was synthesised from (None for measured data)."""
        return None

    def sample(self, length: float, dx: float, x0: float = 0.0) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Values of all channels on ``x = x0 + dx * arange(n)``, n = round(length/dx) + 1."""
        if not (dx > 0 and length > 0):
            raise ParameterError(f"sample: length {length!r} and dx {dx!r}; expected both > 0 in m")
        x = x0 + dx * np.arange(int(round(length / dx)) + 1)
        return x, {ch: self.evaluate(ch, x) for ch in CHANNELS}

    def estimate_psd(self, channel: str, length: float = 1000.0, dx: float = 0.25, x0: float = 0.0,
                     segment_length: float | None = None, overlap: float = 0.75
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Welch estimate of the one-sided PSD per rad/m of the stretch ``[x0, x0 + length)``
        of a plate channel or of a component (:data:`COMPONENTS`, see
        :meth:`evaluate_component`).

        Samples at ``dx`` (the fast evaluator for synthetic profiles), runs
        ``scipy.signal.welch`` (Hann window, segments of ``segment_length`` m, default
        ``length / 40``, ``overlap`` fraction, linear detrend per segment), and converts from
        cycles/m to rad/m: ``Omega = 2 pi f``, ``S_Omega = S_f / (2 pi)``.  Returns
        ``(Omega, S)`` without the zero bin.  For the steep Eq. (34a) spectrum the lowest ~5
        bins carry a resolution bias (the window spreads the Omega^-4 slope); each bin has a
        statistical scatter of about 0.09 in ln S for a 1000 m stretch."""
        from scipy.signal import welch

        if channel not in COMPONENTS:
            _check_channel(channel)
        n = int(round(length / dx))
        if n < 16:
            raise ParameterError(f"estimate_psd: length {length!r} / dx {dx!r} gives {n} samples; expected >= 16")
        if not 0 <= overlap < 1:
            raise ParameterError(f"estimate_psd: overlap {overlap!r}; expected a fraction in [0, 1)")
        x = x0 + dx * np.arange(n)
        y = self._evaluate_for_sampling(channel, x)
        seg = length / 40 if segment_length is None else segment_length
        nper = min(max(int(round(seg / dx)), 8), n)
        f, S = welch(y, fs=1.0 / dx, window="hann", nperseg=nper, noverlap=int(overlap * nper), detrend="linear",
                     scaling="density")
        return 2 * np.pi * f[1:], S[1:] / (2 * np.pi)

    def _evaluate_for_sampling(self, channel: str, x: np.ndarray) -> np.ndarray:
        if channel in COMPONENTS:
            return self.evaluate_component(channel, x)
        return self.evaluate(channel, x)

    def fit_psd(self, channel: str, form: str = "eq34a", length: float = 1000.0, dx: float = 0.25,
                x0: float = 0.0, segment_length: float | None = None,
                Omega_range: tuple[float, float] | None = None) -> "PSDFit":
        """Fit ``form`` ('eq34a' or 'seven', see :func:`fit_psd`) to the Welch estimate
        (:meth:`estimate_psd`) of a plate channel or a component (:data:`COMPONENTS`).  The
        default band leaves out the lowest four bins, which the window biases, and ends at
        the estimate's Nyquist wavenumber or at the synthesis band's upper end
        (``metadata['Omega_max']``), whichever is lower."""
        W, S = self.estimate_psd(channel, length, dx, x0, segment_length)
        top = min(float(W[-1]), float(self.metadata.get("Omega_max", np.inf)))
        rng = Omega_range if Omega_range is not None else (float(W[min(4, W.size - 1)]), top)
        return fit_psd(W, S, form, rng)

    def geometry_report(self, params: Params | None = None, **kw: Any) -> "TrackGeometryReport":
        """Cross-level, twist over the bogie base and gauge: :func:`track_geometry_report`."""
        return track_geometry_report(self, params, **kw)

    def evaluate_component(self, component: str, x: Any, order: int = 0, **kw: Any) -> np.ndarray:
        """A combination of the plate channels at x (m): ``mean_vertical`` = (z_left +
        z_right) / 2, ``cross_level`` = z_right - z_left, ``mean_lateral``, ``gauge`` =
        y_right - y_left (the inverse of :data:`MIXING`); ``kw`` goes to :meth:`evaluate`."""
        if component not in COMPONENTS:
            raise ParameterError(f"component {component!r} is unknown; expected one of {COMPONENTS}")
        fam = "vertical" if component in ("mean_vertical", "cross_level") else "lateral"
        left = self.evaluate(f"{fam}_left", x, order, **kw)
        right = self.evaluate(f"{fam}_right", x, order, **kw)
        return 0.5 * (left + right) if component.startswith("mean") else right - left

    def plot(self, length: float = 300.0, dx: float = 0.1, psd_length: float = 1000.0, psd_dx: float = 0.25):
        """A matplotlib Figure: the four profiles over ``[0, length]`` (mm) and, below, their
        Welch PSD estimates over ``psd_length`` against the target spectrum (if known)."""
        from matplotlib.figure import Figure

        fig = Figure(figsize=(11, 7), layout="constrained")
        axs = fig.subplots(2, 2)
        x, vals = self.sample(length, dx)
        for col, fam in enumerate(("vertical", "lateral")):
            ax = axs[0, col]
            for side in ("left", "right"):
                ch = f"{fam}_{side}"
                ax.plot(x, 1e3 * vals[ch], lw=0.8, label=ch)
            ax.set_xlabel("x (m)")
            ax.set_ylabel(("z_r, down +" if fam == "vertical" else "y_r") + " (mm)")
            ax.set_title(f"{fam} irregularity")
            ax.legend(fontsize=8)
            ax = axs[1, col]
            for side in ("left", "right"):
                ch = f"{fam}_{side}"
                W, S = self.estimate_psd(ch, psd_length, psd_dx)
                ax.loglog(W, S, lw=0.8, label=f"{ch} (Welch)")
            tgt = self.target_psd(f"{fam}_left", W)
            if tgt is not None:
                ax.loglog(W, tgt, "k--", lw=1.2, label="target spectrum")
            ax.set_xlabel("Omega (rad/m)")
            ax.set_ylabel("S (m^2/(rad/m))")
            ax.legend(fontsize=8)
        return fig

    def to_csv(self, path: str | Path, length: float | None = None, dx: float | None = None) -> Path:
        """Write ``x, vertical_left, vertical_right, lateral_left, lateral_right`` (m) with the
        metadata as ``# key = value`` header lines; values with 17 significant digits so
        that reading back gives the same floats."""
        x, vals = self._csv_samples(length, dx)
        path = Path(path)
        meta = dict(self.metadata)
        with open(path, "w", newline="") as fh:
            fh.write(f"# {_CSV_MAGIC}\n")
            for k, v in meta.items():
                fh.write(f"# {k} = {json.dumps(v)}\n")
            fh.write(",".join(("x",) + CHANNELS) + "\n")
            cols = np.column_stack([x] + [vals[ch] for ch in CHANNELS])
            for row in cols:
                fh.write(",".join(repr(float(v)) for v in row) + "\n")
        return path

    def _csv_samples(self, length: float | None, dx: float | None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        if length is None or dx is None:
            raise ParameterError("to_csv: length and dx are required for a synthetic profile; expected the "
                                 "stretch to sample (m)")
        return self.sample(length, dx)


def _synthesis_setup(p: Params | Mapping[str, Any], grade: str, seed: Any) -> tuple[dict, dict]:
    """Check grade and seed; read the irregularity section; the profile metadata (band,
    grade, Table 5 constants)."""
    sec = p.section("irregularity") if isinstance(p, Params) else dict(p)
    if grade not in GRADES:
        raise ParameterError(f"irregularity grade {grade!r} is unknown; expected one of {GRADES}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ParameterError(f"irregularity seed {seed!r}; expected a non-negative integer")
    try:
        dW, Wmin, Wmax = sec["delta_Omega"], sec["Omega_min"], sec["Omega_max"]
        psd = {fam: {"A": sec[f"{fam}.A"], "Omega1": sec[f"{fam}.Omega1"], "Omega2": sec[f"{fam}.Omega2"]}
               for fam in ("vertical", "lateral")}
        scales = sec["grade_scales"]
        factor = 0.0 if grade == "none" else sec[f"grade_factor.{grade}"]
    except KeyError as exc:
        raise ParameterError(f"irregularity: parameter 'irregularity.{exc.args[0]}' is missing; expected it "
                             f"in the irregularity section") from None
    if scales not in ("psd", "amplitude"):
        raise ParameterError(f"irregularity: 'grade_scales' = {scales!r}; expected 'psd' or 'amplitude'")
    meta = {"grade": grade, "seed": int(seed), "delta_Omega": dW, "Omega_min": Wmin, "Omega_max": Wmax,
            "grade_scales": scales, "grade_factor": factor, "psd": psd, "spectrum": "eq34a"}
    return sec, meta


class IrregularityProfile(_ProfileBase):
    """A synthetic irregularity realisation (Eq. 34b) for the four channels.

    Build it with :meth:`synthesize` (from the parameter set) or :meth:`from_npz`.  Attributes:
    ``multipliers`` (int m_i), ``delta_Omega``, ``wavenumbers`` (Omega_i), ``amplitudes`` and
    ``phases`` (dicts channel -> array), ``metadata`` (grade, seed, band, PSD constants).
    """

    def __init__(self, multipliers: Any, delta_Omega: float, amplitudes: Mapping[str, Any],
                 phases: Mapping[str, Any], metadata: Mapping[str, Any] | None = None,
                 fast_points: int | None = None):
        m = np.asarray(multipliers, dtype=np.int64).ravel()
        if m.size and (np.any(m < 1) or np.any(np.diff(m) <= 0)):
            raise ParameterError("IrregularityProfile: multipliers are not strictly increasing positive integers; "
                                 "expected Omega_i = m_i * delta_Omega")
        self.multipliers = m
        self.delta_Omega = float(delta_Omega)
        self.wavenumbers = m * self.delta_Omega
        self.period = 2 * np.pi / self.delta_Omega
        self.amplitudes: dict[str, np.ndarray] = {}
        self.phases: dict[str, np.ndarray] = {}
        for ch in CHANNELS:
            if ch not in amplitudes or ch not in phases:
                raise ParameterError(f"IrregularityProfile: channel '{ch}' is missing; expected all of {CHANNELS}")
            a = np.asarray(amplitudes[ch], dtype=float).ravel()
            th = np.asarray(phases[ch], dtype=float).ravel()
            if a.shape != m.shape or th.shape != m.shape:
                raise ParameterError(f"IrregularityProfile: channel '{ch}' has {a.size} amplitudes and {th.size} "
                                     f"phases; expected {m.size} (one per harmonic)")
            a.setflags(write=False)
            th.setflags(write=False)
            self.amplitudes[ch], self.phases[ch] = a, th
        self.metadata = dict(metadata or {})
        self._fast_points = fast_points
        self._grids: dict[str, np.ndarray] = {}

    # ------------------------------------------------------------ construction
    @classmethod
    def synthesize(cls, p: Params | Mapping[str, Any], grade: str = "normal", seed: int = 0,
                   plates: str = "independent") -> "IrregularityProfile":
        """Synthesise the four channels by Eq. (34b).

        ``p``: a :class:`Params` (its ``irregularity`` section is used) or that section as a
        mapping.  ``grade`` one of ``none``, ``good``, ``normal``, ``poor``; ``seed`` a
        non-negative integer for ``numpy.random.default_rng``.  ``plates``:
        'independent' (Sec. 3.2: each channel its own realisation of Eq. 34a with Table 5)
        or 'coherent' (a :class:`CoherentProfile`: mean profile and alignment, cross-level
        and gauge, each its own realisation, combined into the four channels)."""
        if plates not in PLATES:
            raise ParameterError(f"irregularity plates {plates!r} is unknown; expected one of {PLATES}")
        sec, meta = _synthesis_setup(p, grade, seed)
        if plates == "coherent":
            return CoherentProfile._synthesize(sec, meta)
        dW, psd, factor = meta["delta_Omega"], meta["psd"], meta["grade_factor"]
        if grade == "none":
            empty = {ch: np.zeros(0) for ch in CHANNELS}
            return cls(np.zeros(0, dtype=np.int64), dW, empty, empty, meta)
        m = harmonic_wavenumbers(dW, meta["Omega_min"], meta["Omega_max"])
        W = m * dW
        amp_scale = math.sqrt(factor) if meta["grade_scales"] == "psd" else factor
        rng = np.random.default_rng(int(seed))
        amps, phases = {}, {}
        for ch in CHANNELS:
            c = psd[ch.split("_")[0]]
            amps[ch] = amp_scale * np.sqrt(2.0 * psd_eq34a(W, c["A"], c["Omega1"], c["Omega2"]) * dW)
            phases[ch] = rng.uniform(0.0, 2 * np.pi, W.size)
        return cls(m, dW, amps, phases, meta)

    @classmethod
    def zero(cls, delta_Omega: float = 0.002) -> "IrregularityProfile":
        """A profile that is identically zero (grade 'none')."""
        empty = {ch: np.zeros(0) for ch in CHANNELS}
        return cls(np.zeros(0, dtype=np.int64), delta_Omega, empty, empty, {"grade": "none"})

    @property
    def n_harmonics(self) -> int:
        return int(self.multipliers.size)

    def _psd_factor(self) -> float:
        f = self.metadata.get("grade_factor", 1.0)
        return f if self.metadata.get("grade_scales", "psd") == "psd" else f ** 2

    def target_psd(self, channel: str, Omega: Any) -> np.ndarray | None:
        """Eq. (34a) times the grade factor (as PSD) for the channel's family.  A component
        name (:data:`COMPONENTS`) gives the spectrum of that combination of two independent
        plates: S / 2 for a mean, 2 S for a difference."""
        psd = self.metadata.get("psd")
        if not psd:
            return None
        if channel in COMPONENTS:
            fam = "vertical" if channel in ("mean_vertical", "cross_level") else "lateral"
            share = 0.5 if channel.startswith("mean") else 2.0
        else:
            fam, share = _check_channel(channel).split("_")[0], 1.0
        c = psd[fam]
        return share * self._psd_factor() * psd_eq34a(Omega, c["A"], c["Omega1"], c["Omega2"])

    def harmonic_covariance(self) -> np.ndarray:
        """(n_harmonics, 4, 4) ensemble covariance of the plate channels' harmonic i (m^2),
        CHANNELS order; divided by dOmega it is the one-sided cross-spectral matrix.  For
        independent channels it is diagonal, ``a_i^2 / 2``."""
        v = np.array([self.amplitudes[ch] ** 2 / 2 for ch in CHANNELS]).T  # (n, 4)
        out = np.zeros((v.shape[0], 4, 4))
        idx = np.arange(4)
        out[:, idx, idx] = v
        return out

    def _evaluate_for_sampling(self, channel: str, x: np.ndarray) -> np.ndarray:
        if channel in COMPONENTS:
            return self.evaluate_component(channel, x, method="fast")
        return self.evaluate(channel, x, method="fast")

    def variance(self, channel: str) -> float:
        """sum a_i^2 / 2: the exact mean square over one period 2 pi / dOmega."""
        return float(0.5 * np.sum(self.amplitudes[_check_channel(channel)] ** 2))

    # ------------------------------------------------------------ evaluation
    def evaluate(self, channel: str, x: Any, order: int = 0, method: str = "exact") -> np.ndarray:
        """Profile value (order 0) or its first/second derivative d^r w / dx^r at global x (m).

        ``method='exact'``: the analytic harmonic sum of Eq. (34b) (chunked; memory bounded
        by about 100 MB).  ``method='fast'``: quintic Hermite interpolation of FFT-computed
        grid values (see :meth:`fast_grid`); relative error about 1e-9 for the default band.
        Returns an array of the shape of ``x``."""
        _check_channel(channel)
        order = _check_order(order)
        if method == "fast":
            return self._evaluate_fast(channel, x, order)
        if method != "exact":
            raise ParameterError(f"evaluate: method {method!r}; expected 'exact' or 'fast'")
        return self._evaluate_exact(channel, x, order)

    def _evaluate_exact(self, channel: str, x: Any, order: int) -> np.ndarray:
        xa = np.asarray(x, dtype=float)
        flat = np.mod(xa.ravel(), self.period)  # exact periodicity of integer multiples of dOmega
        out = np.zeros(flat.size)
        if self.n_harmonics == 0 or flat.size == 0:
            return out.reshape(xa.shape)
        W = self.wavenumbers
        a = self.amplitudes[channel] * W ** order
        th = self.phases[channel]
        # Re[(i)^r exp(i(W x - th))] = cos(W x - th + r pi/2)
        shift = order * np.pi / 2
        ca, sa = a * np.cos(th - shift), a * np.sin(th - shift)
        chunk = max(1, int(2_000_000 // W.size))  # 16 MB per (chunk x N) array
        for i in range(0, flat.size, chunk):
            arg = np.multiply.outer(flat[i:i + chunk], W)
            # cos(Wx - th') = cos(Wx) cos(th') + sin(Wx) sin(th')
            out[i:i + chunk] = np.cos(arg) @ ca + np.sin(arg) @ sa
        return out.reshape(xa.shape)

    def fast_grid(self) -> tuple[int, float]:
        """(M, h) of the fast evaluator: M a power of two with ``M > 2 max(m_i)`` and
        ``Omega_max h <= 0.25`` (h = 2 pi / (dOmega M)); harmonics fall on FFT bins m_i."""
        if self._fast_points is not None:
            M = int(self._fast_points)
            if M & (M - 1) or (self.n_harmonics and M <= 2 * int(self.multipliers[-1])):
                raise ParameterError(f"fast_points {M} is not a power of two above 2*max(m_i); expected e.g. "
                                     f"{2 ** math.ceil(math.log2(2 * int(self.multipliers[-1]) + 1))}")
        else:
            mmax = int(self.multipliers[-1]) if self.n_harmonics else 1
            need = max(2 * mmax + 1, math.ceil(2 * np.pi * mmax / 0.25), 16)
            M = 2 ** math.ceil(math.log2(need))
        return M, self.period / M

    def _grid(self, channel: str) -> np.ndarray:
        """(5, M) values of d^r w/dx^r, r = 0..4, at x_j = j h by inverse FFT (shared by
        profiles of the same content: :func:`cached_grid`)."""
        g = self._grids.get(channel)
        if g is None:
            M, _ = self.fast_grid()
            g = cached_grid(self.multipliers, self.delta_Omega, self.wavenumbers, self.amplitudes[channel],
                            self.phases[channel], M)
            self._grids[channel] = g
        return g

    def evaluate_orders(self, channel: str, x: Any, max_order: int) -> list[np.ndarray]:
        """Value and derivatives up to ``max_order`` (<= 2) by the fast path, sharing the
        grid look-up and the Hermite basis between the orders."""
        got = self.evaluate_many(x, [(channel, o) for o in range(max_order + 1)])
        return [got[(channel, o)] for o in range(max_order + 1)]

    def evaluate_many(self, x: Any, requests) -> dict:
        """Fast-path values ``{(channel, order): array}`` at the same positions ``x`` for
        several channels and derivative orders (0..2), sharing the grid look-up and the
        quintic Hermite basis: in compiled code when a C compiler is available
        (:mod:`~maglev_ctrl.guideway.hermite`, the same values bit for bit), else with NumPy
        in blocks of :data:`HERMITE_BLOCK` points (the work arrays of a block stay in the
        processor's cache)."""
        xa = np.asarray(x, dtype=float)
        requests = list(requests)
        if self.n_harmonics == 0:
            return {r: np.zeros(xa.shape) for r in requests}
        want = {(_check_channel(ch), _check_order(o)) for ch, o in requests}
        top = _top_orders(want)
        flat = xa.ravel()
        M, h = self.fast_grid()
        fast = compiled_hermite(tuple(top.values()), M) if flat.size else None
        if fast is not None:
            inside = flat.min() >= 0 and flat.max() < self.period  # mod would return these points unchanged
            vals = fast.evaluate(flat if inside else np.mod(flat, self.period), [self._grid(ch) for ch in top], h)
            rows = [(ch, o) for ch, n in top.items() for o in range(n + 1)]
            return {r: vals[rows.index(r)].reshape(xa.shape) for r in want}
        # one gather of the rows every asked order needs (order o reads rows o..o+2)
        grids = {channel: self._grid(channel)[:n + 3] for channel, n in top.items()}
        out = {r: np.empty(flat.size) for r in want}
        for i in range(0, flat.size, HERMITE_BLOCK):
            self._hermite_block(flat[i:i + HERMITE_BLOCK], grids, want, {r: v[i:i + HERMITE_BLOCK] for r, v in out.items()})
        return {r: out[r].reshape(xa.shape) for r in want}

    def prepare_many(self, orders: dict[str, int], wait: bool = False) -> None:
        """Start building (in the background) the compiled evaluator that
        :meth:`evaluate_many` uses for the channels and highest orders ``orders`` and return
        at once (:func:`~maglev_ctrl.guideway.hermite.request_hermite`); with ``wait``, wait
        for it (:func:`~maglev_ctrl.guideway.hermite.compiled_hermite`)."""
        if self.n_harmonics:
            top = _top_orders({(_check_channel(ch), _check_order(n)) for ch, n in orders.items()})
            (compiled_hermite if wait else request_hermite)(tuple(top.values()), self.fast_grid()[0])

    def _hermite_block(self, x: np.ndarray, grids: dict, want: set, out: dict) -> None:
        """The quintic Hermite interpolation of :meth:`evaluate_many` for one block of points."""
        M, h = self.fast_grid()
        if x.min() >= 0 and x.max() < self.period:  # already in [0, period): mod would return x itself
            u = x / h
        else:
            u = np.mod(x, self.period) / h
        jf = np.floor(u)
        t = u - jf
        j = jf.astype(np.int64)
        j &= M - 1  # M is a power of two: j mod M (j = M when the position rounds up to the period)
        j1 = j + 1
        j1 &= M - 1
        H0, H1, H2, H3, H4, H5 = quintic_basis(t, h)
        for channel, g in grids.items():
            a, b = np.take(g, j, axis=1), np.take(g, j1, axis=1)
            for order in range(len(g) - 2):
                if (channel, order) in want:
                    o = out[(channel, order)]
                    np.multiply(H0, a[order], out=o)
                    o += H3 * b[order]
                    o += H1 * a[order + 1]
                    o += H4 * b[order + 1]
                    o += H2 * a[order + 2]
                    o += H5 * b[order + 2]

    def _evaluate_fast(self, channel: str, x: Any, order: int) -> np.ndarray:
        return self.evaluate_many(x, [(channel, order)])[(channel, order)]

    # ------------------------------------------------------------ files
    def to_npz(self, path: str | Path) -> Path:
        """Save harmonics (multipliers, dOmega, amplitudes, phases) and metadata; reading it
        back with :meth:`from_npz` reproduces :meth:`evaluate` bit for bit."""
        path = Path(path)
        with open(path, "wb") as fh:
            np.savez(fh, **self._npz_arrays())
        return path

    def _npz_arrays(self) -> dict[str, np.ndarray]:
        arrays = {"kind": np.array("synthetic"), "multipliers": self.multipliers,
                  "delta_Omega": np.array(self.delta_Omega), "metadata": np.array(json.dumps(self.metadata))}
        for ch in CHANNELS:
            arrays[f"amplitude_{ch}"] = self.amplitudes[ch]
            arrays[f"phase_{ch}"] = self.phases[ch]
        return arrays

    @classmethod
    def from_npz(cls, path: str | Path) -> "IrregularityProfile":
        path = Path(path)
        with _open_npz(path) as z:
            kind = str(z["kind"]) if "kind" in z else "?"
            if kind != "synthetic":
                raise ParameterError(f"{path}: field 'kind' is {kind!r}; expected 'synthetic' (use load_profile "
                                     f"for measured profiles)")
            for name in ["multipliers", "delta_Omega", "metadata"] + [f"{w}_{ch}" for ch in CHANNELS
                                                                       for w in ("amplitude", "phase")]:
                if name not in z:
                    raise ParameterError(f"{path}: field '{name}' is missing; expected a file written by "
                                         f"IrregularityProfile.to_npz")
            meta = json.loads(str(z["metadata"]))
            if all(f"component_amplitude_{k}" in z and f"component_phase_{k}" in z for k in COMPONENTS):
                return CoherentProfile(z["multipliers"], float(z["delta_Omega"]),
                                       {k: z[f"component_amplitude_{k}"] for k in COMPONENTS},
                                       {k: z[f"component_phase_{k}"] for k in COMPONENTS}, meta)
            return IrregularityProfile(z["multipliers"], float(z["delta_Omega"]),
                                       {ch: z[f"amplitude_{ch}"] for ch in CHANNELS},
                                       {ch: z[f"phase_{ch}"] for ch in CHANNELS}, meta)


def coherent_component_psds(meta: Mapping[str, Any], Omega: Any) -> dict[str, np.ndarray]:
    """One-sided PSDs (m^2/(rad/m), grade factor not applied) of :data:`COMPONENTS` for the
    coherent description whose constants are in ``meta`` (see :meth:`CoherentProfile.synthesize`).

    'table5': every plate keeps its Eq. (34a) spectrum S (Table 5), and the FRA class splits
    it: the half-difference carries the fraction ``phi = (S_c / 4) / (S_v + S_c / 4)`` of
    the FRA class (``Omega^2 / (2 Omega^2 + Omega_s^2)``), the mean the rest, so
    ``S_mean = (1 - phi) S`` and ``S_diff = 4 phi S``.  'fra': the four FRA spectra as they
    are (railway-track levels)."""
    W = np.asarray(Omega, dtype=float)
    fra = meta["fra"]
    if meta["coherent_spectra"] == "fra":
        return {"mean_vertical": _fra_psd(W, "vertical", fra), "cross_level": _fra_psd(W, "cross_level", fra),
                "mean_lateral": _fra_psd(W, "lateral", fra), "gauge": _fra_psd(W, "gauge", fra)}
    out = {}
    for fam, mean, diff, fm, fd in (("vertical", "mean_vertical", "cross_level", "vertical", "cross_level"),
                                    ("lateral", "mean_lateral", "gauge", "lateral", "gauge")):
        c = meta["psd"][fam]
        S = psd_eq34a(W, c["A"], c["Omega1"], c["Omega2"])
        quarter_diff = _fra_psd(W, fd, fra) / 4
        phi = quarter_diff / (_fra_psd(W, fm, fra) + quarter_diff)
        out[mean], out[diff] = (1 - phi) * S, 4 * phi * S
    return out


class CoherentProfile(IrregularityProfile):
    """A synthetic irregularity of two plates that move together at long wavelengths.

    Four independent processes (:data:`COMPONENTS`: mean vertical profile, cross-level,
    mean alignment, gauge), each synthesised by Eq. (34b) with its own spectrum
    (:func:`coherent_component_psds`) and phases, are combined into the four plate channels
    by :data:`MIXING` (left = mean - difference / 2, right = mean + difference / 2).  Since
    every process lives on the same harmonics, each plate channel is again a sum of
    harmonics: ``amplitudes``/``phases`` hold the plate channels (so the simulation and
    :meth:`evaluate` need nothing new) and ``component_amplitudes``/``component_phases``
    the processes, from which :meth:`harmonic_covariance` gives the cross-spectral matrix.
    """

    def __init__(self, multipliers: Any, delta_Omega: float, component_amplitudes: Mapping[str, Any],
                 component_phases: Mapping[str, Any], metadata: Mapping[str, Any] | None = None,
                 fast_points: int | None = None):
        for k in COMPONENTS:
            if k not in component_amplitudes or k not in component_phases:
                raise ParameterError(f"CoherentProfile: component '{k}' is missing; expected all of {COMPONENTS}")
        ca = {k: np.array(component_amplitudes[k], dtype=float).ravel() for k in COMPONENTS}
        cp = {k: np.array(component_phases[k], dtype=float).ravel() for k in COMPONENTS}
        for k in COMPONENTS:
            if ca[k].shape != cp[k].shape:
                raise ParameterError(f"CoherentProfile: component '{k}' has {ca[k].size} amplitudes and "
                                     f"{cp[k].size} phases; expected one of each per harmonic")
        Z = np.array([ca[k] * np.exp(-1j * cp[k]) for k in COMPONENTS])  # (4, n): a e^{-j theta}
        P = MIXING @ Z
        amps = {ch: np.abs(P[i]) for i, ch in enumerate(CHANNELS)}
        phases = {ch: np.mod(-np.angle(P[i]), 2 * np.pi) for i, ch in enumerate(CHANNELS)}
        super().__init__(multipliers, delta_Omega, amps, phases, metadata, fast_points)
        self.component_amplitudes, self.component_phases = ca, cp
        for d in (self.component_amplitudes, self.component_phases):
            for v in d.values():
                v.setflags(write=False)

    @classmethod
    def synthesize(cls, p: Params | Mapping[str, Any], grade: str = "normal", seed: int = 0,
                   plates: str = "coherent") -> "IrregularityProfile":
        """:meth:`IrregularityProfile.synthesize` with ``plates='coherent'`` by default."""
        return IrregularityProfile.synthesize(p, grade, seed, plates)

    @classmethod
    def _synthesize(cls, sec: Mapping[str, Any], meta: dict) -> "CoherentProfile":
        """Phases: ``default_rng(seed).uniform(0, 2 pi, N)`` once per component, in the order
        of :data:`COMPONENTS`; amplitudes ``sqrt(2 f S_k(Omega_i) dOmega)`` (f the grade factor
        on the PSD, or its square on the amplitude)."""
        try:
            spectra = sec["coherent.spectra"]
            fra = fra_constants(sec)
        except KeyError as exc:
            raise ParameterError(f"irregularity: parameter 'irregularity.{exc.args[0]}' is missing; expected it "
                                 f"in the irregularity section (coherent plates)") from None
        if spectra not in ("table5", "fra"):
            raise ParameterError(f"irregularity: 'coherent.spectra' = {spectra!r}; expected 'table5' or 'fra'")
        meta = dict(meta, plates="coherent", coherent_spectra=spectra, fra=fra)
        dW = meta["delta_Omega"]
        if meta["grade"] == "none":
            empty = {k: np.zeros(0) for k in COMPONENTS}
            return cls(np.zeros(0, dtype=np.int64), dW, empty, empty, meta)
        m = harmonic_wavenumbers(dW, meta["Omega_min"], meta["Omega_max"])
        W = m * dW
        f = meta["grade_factor"]
        amp_scale = math.sqrt(f) if meta["grade_scales"] == "psd" else f
        S = coherent_component_psds(meta, W)
        rng = np.random.default_rng(meta["seed"])
        amps, phases = {}, {}
        for k in COMPONENTS:
            amps[k] = amp_scale * np.sqrt(2.0 * S[k] * dW)
            phases[k] = rng.uniform(0.0, 2 * np.pi, W.size)
        return cls(m, dW, amps, phases, meta)

    def component_target_psd(self, component: str, Omega: Any) -> np.ndarray:
        """The spectrum (times the grade factor as PSD) a component was synthesised from."""
        if component not in COMPONENTS:
            raise ParameterError(f"component {component!r} is unknown; expected one of {COMPONENTS}")
        return self._psd_factor() * coherent_component_psds(self.metadata, Omega)[component]

    def target_psd(self, channel: str, Omega: Any) -> np.ndarray | None:
        """Plate channel: ``sum_k MIXING[c, k]^2 S_k`` (the components are independent);
        a component name: its own spectrum."""
        if channel in COMPONENTS:
            return self.component_target_psd(channel, Omega)
        i = CHANNELS.index(_check_channel(channel))
        return sum(MIXING[i, j] ** 2 * self.component_target_psd(k, Omega) for j, k in enumerate(COMPONENTS))

    def harmonic_covariance(self) -> np.ndarray:
        """(n_harmonics, 4, 4) ensemble covariance of the plate channels' harmonic i (m^2):
        ``MIXING diag(a_k^2 / 2) MIXING^T``; divided by dOmega it is the one-sided
        cross-spectral matrix.  Real: the mixing has no phase and vertical and lateral
        processes are independent in this description."""
        v = np.array([self.component_amplitudes[k] ** 2 / 2 for k in COMPONENTS]).T  # (n, 4)
        return np.einsum("ck,nk,dk->ncd", MIXING, v, MIXING)

    def component_variance(self, component: str) -> float:
        """sum a_i^2 / 2 of a component: its exact mean square over one period."""
        return float(0.5 * np.sum(self.component_amplitudes[component] ** 2))

    def _npz_arrays(self) -> dict[str, np.ndarray]:
        arrays = super()._npz_arrays()
        for k in COMPONENTS:
            arrays[f"component_amplitude_{k}"] = self.component_amplitudes[k]
            arrays[f"component_phase_{k}"] = self.component_phases[k]
        return arrays


def _open_npz(path: Path):
    try:
        return np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise ParameterError(f"{path}: file not found; expected an .npz profile file") from None
    except (ValueError, OSError) as exc:
        raise ParameterError(f"{path}: not a readable .npz file ({exc})") from None


class MeasuredProfile(_ProfileBase):
    """An irregularity given as samples (e.g. a measured track), with the same
    :meth:`evaluate` interface as :class:`IrregularityProfile`.

    ``x`` strictly increasing sample positions (m, global track x); ``channels`` maps each of
    :data:`CHANNELS` to the sampled values (m).  Interpolation: ``kind='quintic'`` (default, a
    C^4 interpolating B-spline of degree 5, ``scipy.interpolate.make_interp_spline``) or
    ``'cubic'`` (``scipy.interpolate.CubicSpline``, not-a-knot; its second derivative is only
    piecewise linear).  Outside ``[x[0], x[-1]]``: ``outside='error'`` (default) raises,
    ``'zero'`` returns 0 (for every order).  ``source`` names the origin in error messages.
    """

    def __init__(self, x: Any, channels: Mapping[str, Any], source: str = "<arrays>", kind: str = "quintic",
                 outside: str = "error", metadata: Mapping[str, Any] | None = None):
        from scipy.interpolate import CubicSpline, make_interp_spline

        if kind not in ("quintic", "cubic"):
            raise ParameterError(f"{source}: interpolation kind {kind!r}; expected 'quintic' or 'cubic'")
        if outside not in ("error", "zero"):
            raise ParameterError(f"{source}: outside = {outside!r}; expected 'error' or 'zero'")
        x = _check_column(source, "x", x)
        need = 6 if kind == "quintic" else 4
        if x.size < need:
            raise ParameterError(f"{source}: column 'x' has {x.size} samples; expected at least {need} for a "
                                 f"{kind} spline")
        bad = np.nonzero(np.diff(x) <= 0)[0]
        if bad.size:
            i = int(bad[0])
            raise ParameterError(f"{source}: column 'x' is not strictly increasing between samples {i + 1} and "
                                 f"{i + 2} "
                                 f"(x = {float(x[i])!r} then {float(x[i + 1])!r}); expected increasing positions")
        missing = [ch for ch in CHANNELS if ch not in channels]
        extra = [k for k in channels if k not in CHANNELS]
        if missing or extra:
            raise ParameterError(f"{source}: wrong columns (missing {missing}, unexpected {extra}); expected "
                                 f"exactly x and {list(CHANNELS)}")
        self.x = x
        self.x.setflags(write=False)
        self.values: dict[str, np.ndarray] = {}
        self._splines = {}
        for ch in CHANNELS:
            y = _check_column(source, ch, channels[ch])
            if y.shape != x.shape:
                raise ParameterError(f"{source}: column '{ch}' has {y.size} samples; expected {x.size} (as 'x')")
            y.setflags(write=False)
            self.values[ch] = y
            self._splines[ch] = make_interp_spline(x, y, k=5) if kind == "quintic" else CubicSpline(x, y)
        self.source, self.kind, self.outside = source, kind, outside
        self.metadata = dict(metadata or {})

    def evaluate(self, channel: str, x: Any, order: int = 0, method: str = "exact") -> np.ndarray:
        """Interpolated value or first/second derivative at global x (m).  ``method`` is
        accepted for interface compatibility with :class:`IrregularityProfile` ('exact' and
        'fast' both evaluate the spline)."""
        _check_channel(channel)
        if method not in ("exact", "fast"):
            raise ParameterError(f"evaluate: method {method!r}; expected 'exact' or 'fast'")
        order = _check_order(order)
        xa = np.asarray(x, dtype=float)
        out_of = (xa < self.x[0]) | (xa > self.x[-1])
        if np.any(out_of) and self.outside == "error":
            bad = xa[out_of].ravel()
            raise ParameterError(f"{self.source}: position x = {float(bad[0])!r} (and {bad.size - 1} more) "
                                 f"outside the measured range [{float(self.x[0])!r}, {float(self.x[-1])!r}]; "
                                 f"expected positions inside it (or outside='zero')")
        y = np.asarray(self._splines[channel](xa, order), dtype=float)
        return np.where(out_of, 0.0, y)

    def _csv_samples(self, length, dx):
        if length is None and dx is None:
            return self.x, self.values
        return self.sample(length, dx, float(self.x[0]))

    @classmethod
    def from_csv(cls, path: str | Path, kind: str = "quintic", outside: str = "error") -> "MeasuredProfile":
        """Read a CSV with a header row ``x,vertical_left,vertical_right,lateral_left,lateral_right``
        (any column order), optional ``# key = value`` metadata lines before it, values in m."""
        path = Path(path)
        try:
            text = path.read_text()
        except FileNotFoundError:
            raise ParameterError(f"{path}: file not found; expected a CSV irregularity profile") from None
        meta: dict[str, Any] = {}
        lines = text.splitlines()
        body_start = None
        for i, line in enumerate(lines):
            s = line.strip()
            if not s:
                continue
            if s.startswith("#"):
                s = s[1:].strip()
                if "=" in s:
                    k, v = s.split("=", 1)
                    try:
                        meta[k.strip()] = json.loads(v.strip())
                    except json.JSONDecodeError:
                        meta[k.strip()] = v.strip()
                continue
            body_start = i
            break
        if body_start is None:
            raise ParameterError(f"{path}: no header row; expected a row 'x,{','.join(CHANNELS)}'")
        rows = list(csv.reader(lines[body_start:]))
        header = [h.strip() for h in rows[0]]
        dup = sorted({h for h in header if header.count(h) > 1})
        if dup:
            raise ParameterError(f"{path}: column {dup[0]!r} appears more than once; expected each column once")
        missing = [c for c in ("x",) + CHANNELS if c not in header]
        extra = [c for c in header if c not in ("x",) + CHANNELS]
        if missing or extra:
            raise ParameterError(f"{path}: wrong columns: missing {missing}, unexpected {extra}; expected exactly "
                                 f"x and {list(CHANNELS)}")
        data = {c: [] for c in header}
        for r, row in enumerate(rows[1:], start=body_start + 2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise ParameterError(f"{path}: line {r} has {len(row)} fields; expected {len(header)} "
                                     f"({','.join(header)})")
            for c, v in zip(header, row):
                try:
                    data[c].append(float(v))
                except ValueError:
                    raise ParameterError(f"{path}: column '{c}', line {r}: value {v.strip()!r} is not a number; "
                                         f"expected a real number in m") from None
        cols = {c: np.array(v) for c, v in data.items()}
        for c in header:
            nonfinite = np.nonzero(~np.isfinite(cols[c]))[0]
            if nonfinite.size:
                raise ParameterError(f"{path}: column '{c}': value {float(cols[c][nonfinite[0]])!r} at data row "
                                     f"{int(nonfinite[0]) + 1} is not finite; expected finite numbers "
                                     f"(fill gaps before loading)")
        return cls(cols["x"], {ch: cols[ch] for ch in CHANNELS}, source=str(path), kind=kind, outside=outside,
                   metadata=meta)

    def to_npz(self, path: str | Path) -> Path:
        path = Path(path)
        arrays = {"kind": np.array("measured"), "x": self.x, "metadata": np.array(json.dumps(self.metadata)),
                  "interpolation": np.array(self.kind)}
        arrays.update({ch: self.values[ch] for ch in CHANNELS})
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)
        return path

    @classmethod
    def from_npz(cls, path: str | Path, outside: str = "error") -> "MeasuredProfile":
        path = Path(path)
        with _open_npz(path) as z:
            kind = str(z["kind"]) if "kind" in z else "?"
            if kind != "measured":
                raise ParameterError(f"{path}: field 'kind' is {kind!r}; expected 'measured'")
            for name in ("x",) + CHANNELS:
                if name not in z:
                    raise ParameterError(f"{path}: field '{name}' is missing; expected x and {list(CHANNELS)}")
            return cls(z["x"], {ch: z[ch] for ch in CHANNELS}, source=str(path), kind=str(z["interpolation"]),
                       outside=outside, metadata=json.loads(str(z["metadata"])))


def _check_column(source: str, name: str, values: Any) -> np.ndarray:
    try:
        arr = np.array(values, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ParameterError(f"{source}: column '{name}' is not numeric; expected real numbers in m") from None
    bad = np.nonzero(~np.isfinite(arr))[0]
    if bad.size:
        raise ParameterError(f"{source}: column '{name}': value {float(arr[bad[0]])!r} at sample "
                             f"{int(bad[0]) + 1} is not finite (NaN or inf); expected finite numbers")
    return arr


def load_profile(path: str | Path, **kw: Any) -> IrregularityProfile | MeasuredProfile:
    """Read a profile file: ``.npz`` (synthetic or measured, by its 'kind' field) or ``.csv``
    (a :class:`MeasuredProfile`)."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        return MeasuredProfile.from_csv(path, **kw)
    if path.suffix.lower() == ".npz":
        with _open_npz(path) as z:
            kind = str(z["kind"]) if "kind" in z else "?"
        if kind == "synthetic":
            return IrregularityProfile.from_npz(path)
        if kind == "measured":
            return MeasuredProfile.from_npz(path, **kw)
        raise ParameterError(f"{path}: field 'kind' is {kind!r}; expected 'synthetic' or 'measured'")
    raise ParameterError(f"{path}: unknown extension {path.suffix!r}; expected .npz or .csv")


# ----------------------------------------------------------------------------- PSD fits
PSD_FORMS = {"eq34a": ("A", "Omega1", "Omega2"), "seven": ("A", "B", "C", "D", "E", "F", "G")}


@dataclass(frozen=True)
class PSDFit:
    """A spectrum fitted to a PSD estimate: ``form`` ('eq34a' or 'seven'), its ``params``
    (SI, as :func:`psd_eq34a` / :func:`psd_seven_parameter` take them), the fitted band
    ``Omega_range`` (rad/m) and ``rms_log_error``, the RMS of ln(S_fit / S_est) over the
    log-spaced bands it was fitted to."""

    form: str
    params: dict
    Omega_range: tuple[float, float]
    rms_log_error: float

    def __call__(self, Omega: Any) -> np.ndarray:
        fn = psd_eq34a if self.form == "eq34a" else psd_seven_parameter
        return fn(Omega, *(self.params[k] for k in PSD_FORMS[self.form]))

    def as_dict(self) -> dict:
        return asdict(self)


def _log_bands(Omega: np.ndarray, S: np.ndarray, n_bands: int) -> tuple[np.ndarray, np.ndarray]:
    """Geometric band centres and ln of the band means of S over ``n_bands`` log-spaced
    bands (empty bands dropped): every decade weighs alike in the fit."""
    edges = np.geomspace(Omega[0], Omega[-1] * (1 + 1e-12), n_bands + 1)
    idx = np.searchsorted(edges, Omega, side="right") - 1
    Wc, lnS = [], []
    for b in range(n_bands):
        sel = idx == b
        if sel.any():
            Wc.append(math.exp(float(np.mean(np.log(Omega[sel])))))
            lnS.append(math.log(float(np.mean(S[sel]))))
    return np.array(Wc), np.array(lnS)


def fit_psd(Omega: Any, S: Any, form: str = "eq34a", Omega_range: tuple[float, float] | None = None,
            n_bands: int = 30) -> PSDFit:
    """Least-squares fit of ``form`` to a one-sided PSD estimate ``S(Omega)`` (m^2/(rad/m),
    Omega in rad/m), in ln S over log-spaced bands of ``Omega_range`` (default: all of it).

    'eq34a': the paper's ``A Omega2^2 / ((Omega^2 + Omega1^2)(Omega^2 + Omega2^2))``
    (positive A, Omega1, Omega2, fitted in logarithms).  'seven': the seven-parameter form
    (:func:`psd_seven_parameter`), started from the Eq. (34a) fit written in that form
    (B = D = F = 0, C well above the band so the numerator starts flat).  A wavenumber
    below the estimate's resolution (a few bins) is not determined by it: fit the band the
    data resolve."""
    from scipy.optimize import least_squares

    if form not in PSD_FORMS:
        raise ParameterError(f"fit_psd: form {form!r} is unknown; expected one of {tuple(PSD_FORMS)}")
    W, Sa = np.asarray(Omega, dtype=float).ravel(), np.asarray(S, dtype=float).ravel()
    lo, hi = Omega_range if Omega_range is not None else (W.min(), W.max())
    sel = (W >= lo) & (W <= hi) & (Sa > 0) & np.isfinite(Sa)
    if sel.sum() < len(PSD_FORMS[form]) + 2:
        raise ParameterError(f"fit_psd: {int(sel.sum())} usable PSD values in [{lo!r}, {hi!r}] rad/m; expected at "
                             f"least {len(PSD_FORMS[form]) + 2} positive values")
    Wc, lnS = _log_bands(W[sel], Sa[sel], n_bands)
    first = _fit_eq34a(Wc, lnS, least_squares)
    if form == "eq34a":
        x = first
    else:
        x = _fit_seven(Wc, lnS, first, least_squares)
    fit = PSDFit(form, dict(zip(PSD_FORMS[form], (float(v) for v in x))), (float(lo), float(hi)), 0.0)
    err = float(np.sqrt(np.mean((np.log(np.maximum(fit(Wc), 1e-300)) - lnS) ** 2)))
    return PSDFit(form, fit.params, fit.Omega_range, err)


def _fit_eq34a(Wc: np.ndarray, lnS: np.ndarray, least_squares) -> np.ndarray:
    def res(q):
        A, O1, O2 = np.exp(q)
        return np.log(psd_eq34a(Wc, A, O1, O2)) - lnS

    best = None
    for O1 in (Wc[0], math.sqrt(Wc[0] * Wc[-1]) / 10):
        for O2 in (math.sqrt(Wc[0] * Wc[-1]), Wc[-1] / 3):
            A0 = math.exp(lnS[len(lnS) // 2]) / float(psd_eq34a(Wc[len(Wc) // 2], 1.0, O1, O2))
            r = least_squares(res, np.log([A0, O1, O2]), method="lm")
            if best is None or r.cost < best.cost:
                best = r
    return np.exp(best.x)


def _fit_seven(Wc: np.ndarray, lnS: np.ndarray, eq34a: np.ndarray, least_squares) -> np.ndarray:
    A, O1, O2 = eq34a
    f1, f2, fmax = O1 / (2 * np.pi), O2 / (2 * np.pi), Wc[-1] / (2 * np.pi)
    C = (10 * fmax) ** 2
    x0 = np.array([A * f2 ** 2 / (2 * np.pi * C), 0.0, C, 0.0, f1 ** 2 + f2 ** 2, 0.0, (f1 * f2) ** 2])
    scale = np.abs(x0) + np.array([0.0, fmax, 0.0, fmax, 0.0, fmax ** 3, 0.0])

    def res(q):
        S = psd_seven_parameter(Wc, *(q * scale))
        return np.log(np.maximum(np.abs(S), 1e-300)) - lnS + 10.0 * (S <= 0)

    r = least_squares(res, x0 / scale, method="trf", x_scale="jac", max_nfev=5000)
    return r.x * scale


# ----------------------------------------------------------------------------- track geometry
def bogie_base(p: Params) -> float:
    """The base over which a bogie meets the track's twist: the distance between its front
    and rear gap sensors (``vehicle.sensor.x``; 1.42 m for the UTM), the points at which
    its four levitation loops hold the gap."""
    x = p["vehicle.sensor.x"]
    return float(max(x) - min(x))


@dataclass(frozen=True)
class TrackGeometryReport:
    """RMS and largest absolute value (m) of the cross-level c = z_right - z_left, the
    twist ``c(x + base) - c(x)`` over ``base_m`` (also as a gradient, per metre of base),
    and the gauge g = y_right - y_left, over ``[x0_m, x0_m + length_m]`` sampled at
    ``dx_m``."""

    base_m: float
    x0_m: float
    length_m: float
    dx_m: float
    cross_level_rms_m: float
    cross_level_max_m: float
    twist_rms_m: float
    twist_max_m: float
    twist_max_per_m: float
    gauge_rms_m: float
    gauge_max_m: float

    def as_dict(self) -> dict:
        return asdict(self)


def track_geometry_report(profile: "_ProfileBase", params: Params | None = None, length: float | None = None,
                          dx: float = 0.05, x0: float | None = None, base: float | None = None) -> TrackGeometryReport:
    """Cross-level, twist over the bogie base (:func:`bogie_base` of ``params``, default
    the packaged vehicle, unless ``base`` is given in m) and gauge of a profile.  The
    stretch defaults to the measured range of a :class:`MeasuredProfile` (less one base)
    and to one period of a synthetic profile (evaluated by the fast path, relative error
    ~1e-9)."""
    if params is None:
        from ..config.params import default_params

        params = default_params()
    b = bogie_base(params) if base is None else float(base)
    if isinstance(profile, MeasuredProfile):
        x0 = float(profile.x[0]) if x0 is None else x0
        length = float(profile.x[-1]) - x0 - b if length is None else length
    else:
        x0 = 0.0 if x0 is None else x0
        length = getattr(profile, "period", 1000.0) if length is None else length
    if not (b > 0 and dx > 0 and length > 0):
        raise ParameterError(f"track_geometry_report: base {b!r} m, dx {dx!r} m, length {length!r} m; expected all > 0 "
                             f"(a measured range longer than the base)")
    x = x0 + dx * np.arange(int(math.floor(length / dx + 1e-9)) + 1)
    c = profile.evaluate_component("cross_level", x, method="fast")
    tw = profile.evaluate_component("cross_level", x + b, method="fast") - c
    g = profile.evaluate_component("gauge", x, method="fast")
    rms = lambda v: float(np.sqrt(np.mean(v ** 2)))  # noqa: E731
    return TrackGeometryReport(b, float(x0), float(length), float(dx), rms(c), float(np.max(np.abs(c))), rms(tw),
                               float(np.max(np.abs(tw))), float(np.max(np.abs(tw))) / b, rms(g),
                               float(np.max(np.abs(g))))
