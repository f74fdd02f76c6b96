"""Design-code checks of a run: functions of result arrays that return named verdicts.

Each check returns a :class:`CodeCheck` record (name, value, unit, limit, source, verdict
'pass' / 'fail').  The limits are parameters of the ``design_codes`` section
(``models/design_codes.toml``), each with its source; :class:`DesignLimits` reads them.

Checks (EN 1990 Annex A2 and EN 1991-2 as quoted in the parameter sources):

* **deck vertical acceleration**: the peak of the deck acceleration after a zero-phase
  low-pass filter with the cut-off ``max(30 Hz, 1.5 f_1, f_3)`` (f_1, f_3 the first and
  third vertical deck frequencies), against the limit of the deck type (a maglev guideway
  is a direct-fastening deck).  Filter: Butterworth of order ``filter_order`` applied
  forward and backward (``scipy.signal.sosfiltfilt``: zero phase, squared magnitude
  response, -6 dB at the cut-off; mirrored ends), on uniformly sampled time histories;
* **vertical deflection**: span / peak deflection against a minimum ratio;
* **deck twist over 3 m**: the largest change of cross-level between two sections
  ``base_length`` apart, cross-level = rail spacing * twist angle, against the limit for the
  speed (V <= speed_1, <= speed_2, above);
* **vehicle vertical acceleration b_v**: the peak cabin vertical acceleration against the
  comfort level asked for (very good / good / acceptable);
* **ride indices** of the cabin vertical acceleration: the ISO 2631-1 W_k weighted RMS and
  Sperling's W_z (:mod:`.comfort`) against their comfort limits;
* **dynamic amplification**: peak dynamic / peak quasi-static deflection against EN 1991-2's
  dynamic factor Phi_2 (carefully maintained track) or Phi_3 (standard maintenance) of the
  determinant length L_Phi;
* **gap margin**: the smallest air gap / nominal gap against a minimum ratio (the maglev
  check; no code value, a parameter).

:func:`code_checks` runs them on a result-like object (``.time`` and named channels) so the
hook into summaries, sweep rows and printed tables is one call.
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ..config.params import ParameterError, Params
from .comfort import sperling_index, weighted_rms

__all__ = [
    "CodeCheck", "DesignLimits", "determinant_length", "dynamic_factor", "deck_acceleration_cutoff",
    "filters", "lowpass_zero_phase", "check_deck_acceleration", "check_deflection", "check_deck_twist",
    "check_vehicle_acceleration", "check_ride_indices", "check_dynamic_amplification", "check_gap_margin",
    "code_checks", "format_checks", "CHECK_KEYS", "governing", "check_summary", "checks_from_summary",
    "plot_check_envelope",
]


@dataclass(frozen=True)
class CodeCheck:
    """One design-code check: ``value`` against ``limit`` (both in ``unit``)."""

    name: str
    value: float
    unit: str
    limit: float
    source: str
    verdict: str  # 'pass' | 'fail'
    key: str = ""  # short identifier, one of CHECK_KEYS (summary keys check_<key>...)
    bound: str = "max"  # 'max': the value must not exceed the limit; 'min': it must reach it

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _verdict(ok: bool) -> str:
    return "pass" if ok else "fail"


@dataclass(frozen=True)
class DesignLimits:
    """The ``design_codes`` parameters (SI) and their sources."""

    values: Mapping[str, Any]
    sources: Mapping[str, str]

    @classmethod
    def from_params(cls, p: Params) -> "DesignLimits":
        sec = p.section("design_codes")
        if not sec:
            raise ParameterError("design-code checks: the parameter set has no 'design_codes' section; expected the "
                                 "default models/design_codes.toml or a file with a complete [design_codes] table")
        return cls(sec, {k: p.sources[f"design_codes.{k}"] for k in sec})

    def __getitem__(self, key: str) -> Any:
        return self.values[key]

    def source(self, *keys: str) -> str:
        return "; ".join(f"{k}: {self.sources[k]}" for k in keys)


# ---------------------------------------------------------------------------- formulas
def determinant_length(span_lengths: Sequence[float]) -> float:
    """EN 1991-2 Table 6.2 case 5.2 (as quoted): a simple span's L_Phi is its length; a
    girder continuous over n = 2, 3, 4, >= 5 spans has L_Phi = k L_m with k = 1.2, 1.3, 1.4,
    1.5 and L_m the mean span, but not less than the longest span."""
    L = np.asarray(span_lengths, dtype=float)
    if L.ndim != 1 or L.size == 0 or not np.all(np.isfinite(L) & (L > 0)):
        raise ParameterError(f"determinant length: span lengths {span_lengths!r}; expected one or more lengths > 0 m")
    if L.size == 1:
        return float(L[0])
    k = {2: 1.2, 3: 1.3, 4: 1.4}.get(L.size, 1.5)
    return float(max(k * L.mean(), L.max()))


def dynamic_factor(L_phi: float, maintenance: str) -> float:
    """EN 1991-2 6.4.5.2: Phi_2 = 1.44 / (sqrt(L_Phi) - 0.2) + 0.82 in [1.00, 1.67]
    ('careful' track maintenance), Phi_3 = 2.16 / (sqrt(L_Phi) - 0.2) + 0.73 in
    [1.00, 2.00] ('standard')."""
    if not (isinstance(L_phi, (int, float)) and math.isfinite(L_phi) and L_phi > 0.04):
        raise ParameterError(f"dynamic factor: L_Phi = {L_phi!r}; expected a determinant length > 0.04 m")
    r = math.sqrt(L_phi) - 0.2
    if maintenance == "careful":
        return min(max(1.44 / r + 0.82, 1.00), 1.67)
    if maintenance == "standard":
        return min(max(2.16 / r + 0.73, 1.00), 2.00)
    raise ParameterError(f"dynamic factor: track maintenance {maintenance!r}; expected 'careful' (Phi_2) or "
                         f"'standard' (Phi_3)")


def deck_acceleration_cutoff(f1: float, f3: float, f_min: float = 30.0, f1_factor: float = 1.5) -> float:
    """Upper end of the frequency band of the deck acceleration check (Hz):
    max(f_min, f1_factor * f_1, f_3)."""
    return float(max(f_min, f1_factor * f1, f3))


def lowpass_zero_phase(t: Any, signal: Any, f_cut: float, order: int) -> np.ndarray:
    """Butterworth low-pass of ``order`` at ``f_cut`` (Hz) run forward and backward
    (zero phase, mirrored ends) over a uniformly sampled signal; the Nyquist frequency must
    exceed the cut-off."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(signal, dtype=float)
    if t.ndim != 1 or t.size < 16 or x.shape[0] != t.size:
        raise ParameterError(f"low-pass: {t.size} time samples for a signal of shape {x.shape}; expected at least "
                             f"16 samples, one per time")
    dt = np.diff(t)
    if np.any(dt <= 0) or np.ptp(dt) > 1e-6 * dt.mean():
        raise ParameterError("low-pass: the time samples are not uniform and increasing; expected a fixed step")
    nyq = 0.5 / dt.mean()
    if not f_cut < nyq:
        raise ParameterError(f"low-pass: cut-off {f_cut:.4g} Hz is not below the Nyquist frequency {nyq:.4g} Hz; "
                             f"expected a smaller time step (dt < {0.5 / f_cut:.3g} s)")
    sos = _lowpass_sos(order, f_cut / nyq).copy()  # (the filter takes a writable array)
    # mirror ('even') extension at the ends: the default odd extension pins the filtered end
    # samples to the unfiltered ones, which would carry out-of-band content into the peak
    return filters()[1](sos, x, axis=0, padtype="even")


def filters():
    """``(butter, sosfiltfilt)`` of ``scipy.signal``, imported on first use: the import
    takes most of a second (it loads ``scipy.stats`` too), which a command that runs no
    check need not pay and a first run can pay while its compilers run."""
    from scipy.signal import butter, sosfiltfilt

    return butter, sosfiltfilt


@functools.lru_cache(maxsize=32)
def _lowpass_sos(order: int, wn: float) -> np.ndarray:
    """The Butterworth low-pass of ``order`` at ``wn`` (fraction of the Nyquist frequency) as
    second-order sections, designed once per order and cut-off in a process."""
    return filters()[0](order, wn, btype="low", output="sos")


def _peak(a: Any) -> float:
    a = np.asarray(a, dtype=float)
    if a.size == 0 or not np.all(np.isfinite(a)):
        raise ParameterError(f"code check: {a.size} values, some not finite; expected finite samples")
    return float(np.max(np.abs(a)))


# ---------------------------------------------------------------------------- checks
def check_deck_acceleration(t: Any, acceleration: Any, f1: float, f3: float, lim: DesignLimits) -> CodeCheck:
    """Peak filtered deck vertical acceleration (m/s^2) against the deck-type limit."""
    fc = deck_acceleration_cutoff(f1, f3, lim["deck_acceleration_band_min"], lim["deck_acceleration_band_f1_factor"])
    filt = lowpass_zero_phase(t, acceleration, fc, lim["deck_acceleration_filter_order"])
    deck = lim["deck_type"]
    key = f"deck_acceleration_{deck}"
    value, limit = _peak(filt), float(lim[key])
    return CodeCheck(f"deck vertical acceleration ({deck.replace('_', ' ')}, up to {fc:.1f} Hz)", value, "m/s^2",
                     limit, lim.source(key, "deck_acceleration_band_min"), _verdict(value <= limit),
                     "deck_acceleration")


def check_deflection(deflection: Any, span_length: float, lim: DesignLimits) -> CodeCheck:
    """span / peak vertical deflection against the minimum ratio."""
    d = _peak(deflection)
    value = span_length / d if d > 0 else math.inf
    limit = float(lim["deflection_span_ratio_min"])
    return CodeCheck("vertical deflection span/delta", value, "-", limit, lim.source("deflection_span_ratio_min"),
                     _verdict(value >= limit), "deflection", "min")


def check_deck_twist(twist_a: Any, twist_b: Any, rail_spacing: float, speed: float, lim: DesignLimits) -> CodeCheck:
    """Largest change of cross-level (m) between two sections ``base_length`` apart whose
    twist angles (rad) are ``twist_a``, ``twist_b``; the limit depends on ``speed`` (m/s)."""
    t = rail_spacing * (np.asarray(twist_b, dtype=float) - np.asarray(twist_a, dtype=float))
    value = _peak(t)
    if speed <= lim["twist_speed_1"]:
        key = "twist_limit_1"
    elif speed <= lim["twist_speed_2"]:
        key = "twist_limit_2"
    else:
        key = "twist_limit_3"
    limit = float(lim[key])
    return CodeCheck(f"deck twist over {lim['twist_base_length']:g} m", value, "m", limit, lim.source(key),
                     _verdict(value <= limit), "deck_twist")


def check_vehicle_acceleration(acceleration: Any, lim: DesignLimits) -> CodeCheck:
    """Peak vehicle (cabin) vertical acceleration b_v against the asked comfort level."""
    level = lim["comfort_level"]
    key = f"comfort_{level}"
    value, limit = _peak(acceleration), float(lim[key])
    return CodeCheck(f"vehicle vertical acceleration b_v ({level.replace('_', ' ')})", value, "m/s^2", limit,
                     lim.source(key), _verdict(value <= limit), "vehicle_acceleration")


def check_ride_indices(t: Any, accelerations: Sequence[Any], lim: DesignLimits) -> list[CodeCheck]:
    """ISO 2631-1 W_k weighted RMS and Sperling's vertical W_z of cabin vertical
    accelerations (the largest over the given points) against their limits."""
    t = np.asarray(t, dtype=float)
    dt = float(np.mean(np.diff(t)))
    wk = max(weighted_rms(np.asarray(a, dtype=float), dt, "Wk") for a in accelerations)
    wz = max(sperling_index(np.asarray(a, dtype=float), dt, "vertical") for a in accelerations)
    lk, lz = float(lim["iso2631_wk_rms_max"]), float(lim["sperling_wz_max"])
    return [CodeCheck("cabin vertical ISO 2631-1 W_k weighted RMS", wk, "m/s^2", lk, lim.source("iso2631_wk_rms_max"),
                      _verdict(wk <= lk), "ride_wk"),
            CodeCheck("cabin vertical Sperling W_z", wz, "-", lz, lim.source("sperling_wz_max"), _verdict(wz <= lz),
                      "ride_wz")]


def check_dynamic_amplification(dynamic: Any, static: Any, span_lengths: Sequence[float], lim: DesignLimits
                                ) -> CodeCheck:
    """Peak dynamic / peak quasi-static deflection against Phi_2 or Phi_3 of L_Phi."""
    s = _peak(static)
    if not s > 0:
        raise ParameterError("dynamic amplification: the quasi-static deflection is zero; expected a loaded span")
    value = _peak(dynamic) / s
    maint = lim["track_maintenance"]
    L_phi = determinant_length(span_lengths)
    limit = dynamic_factor(L_phi, maint)
    phi = "Phi_2" if maint == "careful" else "Phi_3"
    return CodeCheck(f"dynamic amplification vs EN 1991-2 {phi} (L_Phi = {L_phi:.2f} m)", value, "-", limit,
                     lim.source("track_maintenance"), _verdict(value <= limit), "dynamic_amplification")


def check_gap_margin(gap_min: float, nominal_gap: float, lim: DesignLimits) -> CodeCheck:
    """Smallest air gap / nominal gap against the minimum margin."""
    if not nominal_gap > 0:
        raise ParameterError(f"gap margin: nominal gap {nominal_gap!r}; expected > 0 m")
    value = float(gap_min) / nominal_gap
    limit = float(lim["gap_margin_min"])
    return CodeCheck("gap margin (smallest gap / nominal gap)", value, "-", limit, lim.source("gap_margin_min"),
                     _verdict(value >= limit), "gap_margin", "min")


def code_checks(result_like: Any, lim: DesignLimits, *, span_lengths: Sequence[float], f1: float, f3: float,
                speed: float, rail_spacing: float, nominal_gap: float,
                channels: Mapping[str, str | Sequence[str]]) -> list[CodeCheck]:
    """Every check on a result-like object (``.time`` and ``obj[name]`` arrays).

    ``channels`` names the channels: ``deck_acceleration``, ``deflection`` and
    ``static_deflection`` (the span's governing point), ``twist_pair`` (two twist channels
    ``base_length`` apart), ``vehicle_acceleration`` (one or more cabin vertical
    accelerations) and ``gaps`` (gap deviations from the nominal gap, m).  A check whose
    channel is not given is left out."""
    t = np.asarray(result_like.time, dtype=float)
    out = []

    def arr(name: str) -> np.ndarray:
        return np.asarray(result_like[name], dtype=float)

    if "deck_acceleration" in channels:
        out.append(check_deck_acceleration(t, arr(channels["deck_acceleration"]), f1, f3, lim))
    if "deflection" in channels:
        out.append(check_deflection(arr(channels["deflection"]), max(span_lengths), lim))
    if "twist_pair" in channels:
        a, b = channels["twist_pair"]
        out.append(check_deck_twist(arr(a), arr(b), rail_spacing, speed, lim))
    if "vehicle_acceleration" in channels:
        names = channels["vehicle_acceleration"]
        names = [names] if isinstance(names, str) else list(names)
        out.append(check_vehicle_acceleration(np.concatenate([arr(n) for n in names]), lim))
        out += check_ride_indices(t, [arr(n) for n in names], lim)
    if "deflection" in channels and "static_deflection" in channels:
        out.append(check_dynamic_amplification(arr(channels["deflection"]), arr(channels["static_deflection"]),
                                               span_lengths, lim))
    if "gaps" in channels:
        gmin = min(float(np.min(arr(n))) for n in channels["gaps"]) + nominal_gap
        out.append(check_gap_margin(gmin, nominal_gap, lim))
    return out


CHECK_KEYS: dict[str, str] = {  # key -> unit of the value, in the order code_checks returns them
    "deck_acceleration": "m/s^2", "deflection": "-", "deck_twist": "m", "vehicle_acceleration": "m/s^2",
    "ride_wk": "m/s^2", "ride_wz": "-", "dynamic_amplification": "-", "gap_margin": "-"}


def _margin(c: CodeCheck) -> float:
    """How far the value is inside its limit (negative: outside), relative to the limit."""
    return (c.limit - c.value) / c.limit if c.bound == "max" else (c.value - c.limit) / c.limit


def governing(candidates: Sequence[Sequence[CodeCheck]]) -> list[CodeCheck]:
    """Per check key, the candidate with the smallest margin to its limit (e.g. the worst of
    the same checks on several spans); keys in the order they first appear."""
    best: dict[str, CodeCheck] = {}
    for checks in candidates:
        for c in checks:
            if c.key not in best or _margin(c) < _margin(best[c.key]):
                best[c.key] = c
    return list(best.values())


def check_summary(checks: Sequence[CodeCheck]) -> dict[str, Any]:
    """Flat summary entries of the checks: ``check_<key>`` (the value) and
    ``check_<key>_limit``, ``_verdict``, ``_name``, ``_source``."""
    out: dict[str, Any] = {}
    for c in checks:
        out[f"check_{c.key}"] = c.value
        out.update({f"check_{c.key}_limit": c.limit, f"check_{c.key}_verdict": c.verdict,
                    f"check_{c.key}_name": c.name, f"check_{c.key}_source": c.source})
    return out


def checks_from_summary(summary: Mapping[str, Any]) -> list[CodeCheck]:
    """The checks held in a summary (or a sweep row) by :func:`check_summary`."""
    out = []
    for key, unit in CHECK_KEYS.items():
        if f"check_{key}_verdict" not in summary or not isinstance(summary.get(f"check_{key}_name"), str):
            continue
        bound = "min" if key in ("deflection", "gap_margin") else "max"
        out.append(CodeCheck(summary[f"check_{key}_name"], float(summary[f"check_{key}"]), unit,
                             float(summary[f"check_{key}_limit"]), summary[f"check_{key}_source"],
                             summary[f"check_{key}_verdict"], key, bound))
    return out


def plot_check_envelope(rows: Sequence[Mapping[str, Any]], path: Any = None):
    """Envelope figure of a sweep: each check's value against speed (one panel per check),
    its limit drawn as a dashed line, failing runs marked; saved to ``path`` if given."""
    import matplotlib

    if path is not None:
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    keys = [k for k in CHECK_KEYS if any(isinstance(r.get(f"check_{k}_name"), str) for r in rows)]
    fig, axes = plt.subplots(max(1, (len(keys) + 1) // 2), 2, figsize=(10, 2.4 * max(1, (len(keys) + 1) // 2)),
                             squeeze=False)
    for ax, key in zip(axes.ravel(), keys):
        pts = sorted((float(r["scenario.speed_kmh"]), float(r[f"check_{key}"]), float(r[f"check_{key}_limit"]),
                      r[f"check_{key}_verdict"]) for r in rows if isinstance(r.get(f"check_{key}_name"), str))
        v = [p[0] for p in pts]
        ax.plot(v, [p[1] for p in pts], "o-", label="value")
        ax.plot(v, [p[2] for p in pts], "k--", label="limit")
        bad = [p for p in pts if p[3] == "fail"]
        if bad:
            ax.plot([p[0] for p in bad], [p[1] for p in bad], "rx", ms=9, label="fail")
        ax.set_title(key.replace("_", " "), fontsize=9)
        ax.set_xlabel("speed (km/h)")
        ax.set_ylabel(CHECK_KEYS[key])
        ax.legend(fontsize=7)
    for ax in axes.ravel()[len(keys):]:
        ax.set_visible(False)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
    return fig


def format_checks(checks: Sequence[CodeCheck]) -> str:
    """A short plain-text table of the checks (for the CLI)."""
    rows = [f"{'check':<62} {'value':>11} {'limit':>11} {'unit':<6} verdict"]
    rows += [f"{c.name:<62} {c.value:>11.4g} {c.limit:>11.4g} {c.unit:<6} {c.verdict}" for c in checks]
    return "\n".join(rows)
