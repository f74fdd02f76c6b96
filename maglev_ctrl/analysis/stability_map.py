"""Where is the levitation stability boundary on the flexible guideway?  A study over a
guideway design space (first vertical frequency, girder modal mass relative to the
vehicle, structural damping, loop delay) for one controller (by default Table 3).

**The guideway of a design point** ``(f1, mu, zeta)`` is one simply supported span of the
parameter set's length ``guideway.span_length`` L (25 m by default), the Table 4 girder
scaled in mass and in stiffness:

* mass: ``density`` times ``s_m`` such that the modal mass of the first vertical mode,
  ``rho A L / 2`` (shape ``sin(pi x / L)``), is ``mu`` times the vehicle's mass
  ``m_c + 4 m_b`` (the mass whose weight the 32 magnets carry, Eq. 12).  The torsional
  mass inertia ``rho I_p`` scales with it (the section, A and I_p, is kept);
* stiffness: ``elastic_modulus`` and ``shear_modulus`` times ``s_k`` such that the first
  vertical frequency ``(pi / L)^2 sqrt(EI_y / (rho A)) / (2 pi)`` is ``f1``.  EI_z and GJ
  scale with EI_y, so the lateral and torsional modes are kept, at the Table 4 girder's
  ratios to the vertical one (first lateral 0.765 f1, first torsional 7.20 f1), with the
  modal masses scaled by ``s_m`` like the vertical ones;
* damping: the modal damping ratio of every mode (vertical, lateral, torsional) is
  ``zeta``;
* modes: the parameter set's ``guideway.n_modes_*`` (10 per family by default).

So ``(f1, mu) = (5.154 Hz, 2.03)`` with ``zeta = 0.02`` is the paper's girder.  The
vehicle is parked with its centre at ``position`` (default midspan) and the loop delay
``tau`` is on all loops at once, in the linear model as the Pade filter of
:mod:`maglev_ctrl.analysis.delay` (order ``pade_order``).

**What is computed**: the spectral abscissa (largest real part of the coupled poles) of
every point of the grid ``f1 x mu x zeta x tau``; for every ``(f1, mu, zeta)`` the
critical delay ``tau_c``, the smallest delay at which the coupled system loses stability
(the first unstable grid delay and the last stable one below it, bisected), beside the
rigid-track vehicle's own ``tau_c``; the crossings in ``f1`` of each ``(mu, zeta, tau)``
row where the abscissa changes sign (bisected in ``f1``); and, for the points whose
``tau_c`` is below the rigid-track one (the guideway sets the boundary), a short scan of
positions over the half span (the design is symmetric; vehicle centre from the entry
support to midspan) with ``tau_c`` at the worst one.
A delay grid only samples the delay axis: stability between two sampled stable delays
is not proven, and the bisection finds the first crossing in the bracket it is given.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from ..config.params import Params, default_params
from ..config.scenario import Scenario, default_scenario
from ..vehicle.model import VehicleModel, build_vehicle
from .delay import with_loop_delay
from .linear import one_blas_thread

__all__ = ["MapSpec", "StabilityMap", "design_overrides", "design_model", "abscissa", "critical_delay",
           "stability_map", "mode_convergence", "plot_abscissa_map", "plot_critical_delay", "vehicle_mass",
           "COLUMNS"]

def vehicle_mass(p: Params) -> float:
    """The mass the magnets carry, ``m_c + 4 m_b`` (kg, Eq. 12)."""
    return p["vehicle.cabin.mass"] + 4 * p["vehicle.bogie.mass"]


def design_overrides(p: Params, f1_hz: float, mass_ratio: float, zeta: float) -> dict[str, float]:
    """The ``guideway.*`` overrides that make the parameter set's girder the design point
    (module text): first vertical frequency ``f1_hz``, first vertical modal mass
    ``mass_ratio`` times the vehicle's mass, every modal damping ratio ``zeta``."""
    if not (f1_hz > 0 and mass_ratio > 0 and 0 <= zeta < 1):
        raise ValueError(f"design point f1 = {f1_hz!r} Hz, mass ratio = {mass_ratio!r}, zeta = {zeta!r}; expected "
                         f"f1 > 0, mass ratio > 0 and 0 <= zeta < 1")
    L, A, I_y = p["guideway.span_length"], p["guideway.area"], p["guideway.I_y"]
    rhoA = 2.0 * mass_ratio * vehicle_mass(p) / L
    EI = rhoA * (2 * math.pi * f1_hz) ** 2 * (L / math.pi) ** 4
    s_k = EI / (p["guideway.elastic_modulus"] * I_y)
    return {"guideway.density": rhoA / A, "guideway.elastic_modulus": p["guideway.elastic_modulus"] * s_k,
            "guideway.shear_modulus": p["guideway.shear_modulus"] * s_k, "guideway.damping_vertical": zeta,
            "guideway.damping_lateral": zeta, "guideway.damping_torsion": zeta}


def _one_span(scenario: Scenario) -> Scenario:
    return scenario.replace(n_spans=1, span_overrides=(), units=(), rigid_track=False)


def design_model(p: Params, f1_hz: float, mass_ratio: float, zeta: float, position: float | None = None,
                 model: VehicleModel | None = None, scenario: Scenario | None = None):
    """The coupled linear model (:class:`~maglev_ctrl.analysis.coupled.CoupledLinearModel`)
    of the vehicle parked with its centre at ``position`` (m from the span's start; default
    midspan) on the design point's span."""
    from ..simulation.plan import build_layout
    from .guideway_stability import on_guideway_model

    sc = _one_span(scenario or default_scenario())
    pd = p.with_overrides(design_overrides(p, f1_hz, mass_ratio, zeta))
    model = model or build_vehicle(p, sc.model)
    x = p["guideway.span_length"] / 2 if position is None else position
    return on_guideway_model(sc, pd, x, 0.0, model=model, layout=build_layout(sc, pd))


class _OpenLoopOnce:
    """``model`` whose ``linearize`` is computed once per loop gain: a sweep or bisection
    over the delay changes only the Pade filter around the same open-loop matrices."""

    def __init__(self, model):
        self.base, self._lin = model, {}

    def __getattr__(self, name):
        return getattr(self.base, name)

    def linearize(self, loop_gain=1.0):
        key = tuple(np.ravel(np.asarray(loop_gain, float)))
        if key not in self._lin:
            self._lin[key] = self.base.linearize(loop_gain)
        return self._lin[key]


def _once(model):
    return model if isinstance(model, _OpenLoopOnce) else _OpenLoopOnce(model)


def abscissa(cm, tau: float, order: int) -> tuple[float, float]:
    """Spectral abscissa (1/s) of ``cm`` with the delay ``tau`` (s) on every loop (Pade of
    ``order``) and the frequency (Hz) of the rightmost pole."""
    A = with_loop_delay(cm, tau, order).linearize(1.0)[0]
    ev = np.linalg.eigvals(A)
    j = int(np.argmax(ev.real))
    return float(ev[j].real), abs(float(ev[j].imag)) / (2 * math.pi)


@one_blas_thread
def critical_delay(cm, delays: Sequence[float], order: int, sa: Sequence[float] | None = None,
                   rtol: float = 1e-3) -> float:
    """The smallest delay (s) at which ``cm`` loses stability: the first unstable delay of
    the ascending grid ``delays`` and the stable one before it, bisected to ``rtol``;
    0 when unstable without delay, ``inf`` when stable at every grid delay.  ``sa`` are
    the abscissae at ``delays`` when already known."""
    d, cm = np.asarray(delays, float), _once(cm)
    s = np.array([abscissa(cm, t, order)[0] for t in d]) if sa is None else np.asarray(sa, float)
    bad = np.flatnonzero(s >= 0)
    if not bad.size:
        return math.inf
    j = int(bad[0])
    if j == 0:
        return 0.0 if d[0] == 0 else _bisect(lambda t: abscissa(cm, t, order)[0], 0.0, d[0], rtol)
    return _bisect(lambda t: abscissa(cm, t, order)[0], d[j - 1], d[j], rtol)


def _bisect(fun: Callable[[float], float], stable: float, unstable: float, rtol: float) -> float:
    """Bisection of the sign change of ``fun`` (< 0 at ``stable``, >= 0 at ``unstable``)."""
    while abs(unstable - stable) > rtol * abs(unstable):
        mid = 0.5 * (stable + unstable)
        if fun(mid) < 0:
            stable = mid
        else:
            unstable = mid
    return 0.5 * (stable + unstable)


@dataclass(frozen=True)
class MapSpec:
    """The design space and how it is sampled (SI: Hz, -, -, s, m)."""

    f1_hz: tuple[float, ...] = tuple(np.geomspace(1.0, 200.0, 12))
    mass_ratio: tuple[float, ...] = tuple(np.geomspace(0.05, 20.0, 12))
    zeta: tuple[float, ...] = (0.002, 0.01, 0.05)
    delay_s: tuple[float, ...] = (0.0, 1e-4, 2e-4, 3e-4, 4e-4, 5e-4, 1e-3, 2e-3, 5e-3)
    pade_order: int = 4
    position_m: float | None = None  # vehicle centre from the span's start; None: midspan
    n_positions: int = 6  # short scan over the half span for the points near the boundary
    rtol: float = 1e-3  # relative tolerance of every bisection

    @classmethod
    def coarse(cls) -> "MapSpec":
        """A 5 x 5 x 2 x 4 grid of the same space (for a quick look and the notebook)."""
        return cls(f1_hz=tuple(np.geomspace(1.0, 200.0, 5)), mass_ratio=tuple(np.geomspace(0.05, 20.0, 5)),
                   zeta=(0.002, 0.05), delay_s=(0.0, 2e-4, 5e-4, 5e-3), n_positions=4)

    def check(self) -> None:
        for name in ("f1_hz", "mass_ratio", "zeta", "delay_s"):
            v = np.asarray(getattr(self, name), float)
            if not v.size or not np.all(np.isfinite(v)) or np.any(np.diff(v) <= 0):
                raise ValueError(f"MapSpec.{name}: value {list(v)}; expected a non-empty ascending list of finite "
                                 f"numbers")
        if min(self.f1_hz) <= 0 or min(self.mass_ratio) <= 0 or min(self.delay_s) < 0 or \
                not 0 <= min(self.zeta) <= max(self.zeta) < 1:
            raise ValueError("MapSpec: expected f1 > 0, mass ratio > 0, delay >= 0 and 0 <= zeta < 1")
        if self.pade_order < 1 or self.n_positions < 1:
            raise ValueError(f"MapSpec: pade_order {self.pade_order}, n_positions {self.n_positions}; expected >= 1")


COLUMNS = ("f1_hz", "mass_ratio", "zeta", "delay_s", "spectral_abscissa", "rightmost_freq_hz", "stable",
           "critical_delay_s", "critical_delay_worst_s", "worst_position_m")


@dataclass
class StabilityMap:
    """The study's results; arrays indexed ``[f1, mass_ratio, zeta(, delay)]``."""

    spec: MapSpec
    spectral_abscissa: np.ndarray  # 1/s, (nf, nm, nz, nd)
    rightmost_freq_hz: np.ndarray  # Hz, the rightmost pole's frequency
    critical_delay_s: np.ndarray  # s, (nf, nm, nz), vehicle at spec.position_m
    rigid_critical_delay_s: float  # s, the vehicle on a rigid track
    critical_delay_worst_s: np.ndarray = field(default=None)  # s, at the worst position (nan: not scanned)
    worst_position_m: np.ndarray = field(default=None)  # m from the span's start (nan: not scanned)
    f1_crossings: list = field(default_factory=list)  # (mass_ratio, zeta, delay_s, f1_hz, stable_side)
    vehicle_mass_kg: float = math.nan
    span_length_m: float = math.nan
    wall_s: float = math.nan

    @property
    def stable(self) -> np.ndarray:
        return self.spectral_abscissa < 0

    def rows(self) -> list[dict]:
        """One row per grid point (the CSV table)."""
        s, out = self.spec, []
        for i, f in enumerate(s.f1_hz):
            for j, mu in enumerate(s.mass_ratio):
                for k, z in enumerate(s.zeta):
                    for m, d in enumerate(s.delay_s):
                        out.append({"f1_hz": f, "mass_ratio": mu, "zeta": z, "delay_s": d,
                                    "spectral_abscissa": self.spectral_abscissa[i, j, k, m],
                                    "rightmost_freq_hz": self.rightmost_freq_hz[i, j, k, m],
                                    "stable": bool(self.spectral_abscissa[i, j, k, m] < 0),
                                    "critical_delay_s": self.critical_delay_s[i, j, k],
                                    "critical_delay_worst_s": self.critical_delay_worst_s[i, j, k],
                                    "worst_position_m": self.worst_position_m[i, j, k]})
        return out

    def to_csv(self) -> str:
        buf = io.StringIO()
        w = csv.DictWriter(buf, COLUMNS, lineterminator="\n")
        w.writeheader()
        for r in self.rows():
            w.writerow({k: (repr(float(v)) if isinstance(v, (float, np.floating)) else v) for k, v in r.items()})
        return buf.getvalue()

    def write_csv(self, path) -> None:
        """The table, written atomically (a temporary name, renamed when complete)."""
        from ..simulation.atomic import atomic_write

        with atomic_write(path) as fh:
            fh.write(self.to_csv())

    def summary(self) -> dict:
        """The findings in numbers (JSON-ready)."""
        s, tc = self.spec, self.critical_delay_s
        fin = lambda v: None if not math.isfinite(v) else float(v)  # noqa: E731
        i = np.unravel_index(int(np.argmin(np.where(np.isfinite(tc), tc, np.inf))), tc.shape)
        return {"points": int(self.spectral_abscissa.size), "stable_points": int(self.stable.sum()),
                "stable_without_delay": bool(np.all(self.spectral_abscissa[..., 0] < 0)) if s.delay_s[0] == 0 else None,
                "rigid_critical_delay_s": fin(self.rigid_critical_delay_s),
                "critical_delay_min_s": fin(float(tc[i])),
                "critical_delay_min_at": {"f1_hz": s.f1_hz[i[0]], "mass_ratio": s.mass_ratio[i[1]],
                                          "zeta": s.zeta[i[2]]},
                "critical_delay_max_s": fin(float(np.nanmax(np.where(np.isfinite(tc), tc, np.nan)))),
                "guideway_limited_points": int(np.sum(tc < self.rigid_critical_delay_s * (1 - 2 * s.rtol))),
                "critical_delay_worst_min_s": fin(float(np.nanmin(self.critical_delay_worst_s)))
                if np.any(np.isfinite(self.critical_delay_worst_s)) else None,
                "f1_crossings": len(self.f1_crossings), "vehicle_mass_kg": self.vehicle_mass_kg,
                "span_length_m": self.span_length_m, "wall_s": self.wall_s}


def _f1_crossings(sa: np.ndarray, spec: MapSpec, fun: Callable[[float, int, int, int], float]) -> list:
    """Bisected sign changes of the abscissa along f1 for every (mu, zeta, delay) row."""
    out = []
    f = np.asarray(spec.f1_hz, float)
    for j in range(sa.shape[1]):
        for k in range(sa.shape[2]):
            for m in range(sa.shape[3]):
                st = sa[:, j, k, m] < 0
                for i in np.flatnonzero(st[:-1] != st[1:]):
                    a, b = (f[i], f[i + 1]) if st[i] else (f[i + 1], f[i])
                    x = _bisect(lambda f1: fun(f1, j, k, m), a, b, spec.rtol)
                    out.append((spec.mass_ratio[j], spec.zeta[k], spec.delay_s[m], x,
                                "below" if st[i] else "above"))
    return out


@one_blas_thread
def stability_map(spec: MapSpec | None = None, params: Params | None = None, scenario: Scenario | None = None,
                  on_progress: Callable[[float], None] | None = None) -> StabilityMap:
    """Run the study (module text); ``on_progress(fraction)`` is called after every design
    point (the command line draws it)."""
    import time

    spec = spec or MapSpec()
    spec.check()
    p = params or default_params()
    sc = _one_span(scenario or default_scenario())
    t0 = time.perf_counter()
    model = build_vehicle(p, sc.model)
    F, M, Z, D = (np.asarray(v, float) for v in (spec.f1_hz, spec.mass_ratio, spec.zeta, spec.delay_s))
    sa, fr = np.full((len(F), len(M), len(Z), len(D)), np.nan), np.full((len(F), len(M), len(Z), len(D)), np.nan)
    tc = np.full((len(F), len(M), len(Z)), np.nan)
    n_pts, done = len(F) * len(M) * len(Z), 0
    for i, f in enumerate(F):
        for j, mu in enumerate(M):
            for k, z in enumerate(Z):
                cm = _once(design_model(p, f, mu, z, spec.position_m, model, sc))
                for m, d in enumerate(D):
                    sa[i, j, k, m], fr[i, j, k, m] = abscissa(cm, d, spec.pade_order)
                tc[i, j, k] = critical_delay(cm, D, spec.pade_order, sa[i, j, k], spec.rtol)
                done += 1
                if on_progress:
                    on_progress(0.8 * done / n_pts)
    rigid = critical_delay(model, D, spec.pade_order, rtol=spec.rtol)
    res = StabilityMap(spec, sa, fr, tc, rigid, np.full(tc.shape, np.nan), np.full(tc.shape, np.nan),
                       vehicle_mass_kg=vehicle_mass(p), span_length_m=p["guideway.span_length"])

    def sa_at(f1: float, j: int, k: int, m: int) -> float:
        return abscissa(design_model(p, f1, M[j], Z[k], spec.position_m, model, sc), D[m], spec.pade_order)[0]

    res.f1_crossings = _f1_crossings(sa, spec, sa_at)
    _worst_positions(res, p, model, sc)
    if on_progress:
        on_progress(1.0)
    res.wall_s = time.perf_counter() - t0
    return res


def _worst_positions(res: StabilityMap, p: Params, model: VehicleModel, sc: Scenario) -> None:
    """For the points whose critical delay is below the rigid-track one: the position over
    the half span (vehicle centre from the span's entry support to midspan, ``n_positions``
    steps) with the largest abscissa at that critical delay, and the critical delay there."""
    spec, L = res.spec, res.span_length_m
    xs = np.linspace(0.0, L / 2, spec.n_positions)
    near = np.argwhere(res.critical_delay_s < res.rigid_critical_delay_s * (1 - 2 * spec.rtol))
    for i, j, k in near:
        f, mu, z = spec.f1_hz[i], spec.mass_ratio[j], spec.zeta[k]
        tau = float(res.critical_delay_s[i, j, k])
        cms = [_once(design_model(p, f, mu, z, x, model, sc)) for x in xs]
        s = [abscissa(cm, tau, spec.pade_order)[0] for cm in cms]
        w = int(np.argmax(s))
        res.worst_position_m[i, j, k] = xs[w]
        res.critical_delay_worst_s[i, j, k] = critical_delay(cms[w], spec.delay_s, spec.pade_order,
                                                             rtol=spec.rtol)


@one_blas_thread
def mode_convergence(p: Params, points: Sequence[tuple[float, float, float]], n_modes: Sequence[int],
                     delays: Sequence[float], pade_order: int = 4, rtol: float = 1e-3,
                     scenario: Scenario | None = None) -> list[dict]:
    """The critical delay of design points ``(f1, mu, zeta)`` (vehicle at midspan) with
    ``n`` modes per family for each ``n`` of ``n_modes``: whether the boundary is a
    property of the girder's low modes or of where the mode set is cut off."""
    out = []
    sc = _one_span(scenario or default_scenario())
    model = build_vehicle(p, sc.model)
    for f, mu, z in points:
        for n in n_modes:
            pn = p.with_overrides({f"guideway.n_modes_{fam}": int(n) for fam in ("vertical", "lateral", "torsion")})
            cm = design_model(pn, f, mu, z, None, model, sc)
            tc = critical_delay(cm, delays, pade_order, rtol=rtol)
            fr = abscissa(cm, tc * (1 + 4 * rtol), pade_order)[1] if 0 < tc < math.inf else math.nan
            out.append({"f1_hz": f, "mass_ratio": mu, "zeta": z, "n_modes": int(n), "critical_delay_s": tc,
                        "crossing_freq_hz": fr, "highest_mode_hz": float(cm.omega.max() / (2 * math.pi))})
    return out


def plot_abscissa_map(res: StabilityMap, delays: Sequence[float] | None = None):
    """Spectral abscissa over f1 x mass ratio, one panel per (delay, zeta); the zero
    contour (the stability boundary) drawn in black."""
    from matplotlib.colors import SymLogNorm

    import matplotlib.pyplot as plt
    s = res.spec
    D = list(s.delay_s) if delays is None else list(delays)
    fig, axes = plt.subplots(len(D), len(s.zeta), figsize=(3.4 * len(s.zeta), 2.8 * len(D)), squeeze=False,
                             sharex=True, sharey=True)
    lim = float(np.nanmax(np.abs(res.spectral_abscissa)))
    norm = SymLogNorm(linthresh=0.1, vmin=-lim, vmax=lim)
    for r, d in enumerate(D):
        m = list(s.delay_s).index(d)
        for c, z in enumerate(s.zeta):
            ax = axes[r, c]
            S = res.spectral_abscissa[:, :, c, m].T
            pc = ax.pcolormesh(s.f1_hz, s.mass_ratio, S, norm=norm, cmap="RdBu_r", shading="nearest")
            if np.nanmin(S) < 0 < np.nanmax(S):
                ax.contour(s.f1_hz, s.mass_ratio, S, levels=[0.0], colors="k", linewidths=1.2)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_title(f"delay {d * 1e3:g} ms, zeta {z:g}", fontsize=9)
            if r == len(D) - 1:
                ax.set_xlabel("first vertical frequency f1 [Hz]")
            if c == 0:
                ax.set_ylabel("modal mass / vehicle mass")
    fig.colorbar(pc, ax=axes, label="spectral abscissa [1/s] (> 0: unstable)", shrink=0.8)
    return fig


def plot_critical_delay(res: StabilityMap):
    """The critical delay over f1 x mass ratio for each zeta (vehicle at the map's
    position); the rigid-track vehicle's critical delay is the colour scale's top."""
    import matplotlib.pyplot as plt

    s = res.spec
    fig, axes = plt.subplots(1, len(s.zeta), figsize=(3.8 * len(s.zeta), 3.4), squeeze=False, sharey=True)
    top = res.rigid_critical_delay_s * 1e3
    for c, z in enumerate(s.zeta):
        ax = axes[0, c]
        T = np.minimum(res.critical_delay_s[:, :, c].T * 1e3, top)
        pc = ax.pcolormesh(s.f1_hz, s.mass_ratio, T, vmin=0.0, vmax=top, cmap="viridis", shading="nearest")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(f"zeta {z:g}", fontsize=9)
        ax.set_xlabel("first vertical frequency f1 [Hz]")
        if c == 0:
            ax.set_ylabel("modal mass / vehicle mass")
    fig.colorbar(pc, ax=axes, label=f"critical loop delay [ms] (rigid track {top:.3f})", shrink=0.9)
    return fig
