"""Redesign of the UTM controller by nonlinear programming (CasADi ``nlpsol`` with IPOPT,
exact derivatives through the CasADi expressions).

Design variables: chosen gains k1..k5 and, optionally, observer constants T1..T5,
V1..V3, each as a factor of its starting value within bounds.  Every linear model the
problem reads (the vehicle, the single loop, the vehicle frozen on a guideway) is a
:class:`~maglev_ctrl.design.parametric.ControllerFamily`: its matrices are exactly affine
in the entries of the controller matrices (Eqs. 27-28), which are CasADi expressions of
the constants (the gains enter them linearly, the observer constants do not), and the
loop delay ``controller.loop_delay_s`` is in every model as its Pade filter.

Objective: a weighted sum of mean-square responses at the chosen speeds and grade,
each normalised by its value at the start: cabin vertical acceleration (centre), sensor
gaps and magnet currents (mean over all sensors/loops).  The mean squares are the
frequency-domain random response of :mod:`maglev_ctrl.analysis.random_response` on a
reduced wavenumber grid (``n_bins`` logarithmic bins of the synthesis harmonics, each
carried by one wavenumber with the bin's summed plate covariance); the result is
re-checked with the full grid.  The plates are described as in the scenarios
(``plates``: 'independent' or 'coherent'); the inputs enter as the independent
components of :func:`~maglev_ctrl.analysis.random_response.input_components`, so one
weighting serves both descriptions.

Constraints: closed-loop spectral abscissa <= -sigma_min (the rightmost eigenvalues of
the vehicle and of the single loop, with their exact eigenvalue derivatives
``d lambda = w^H dA v``, :mod:`maglev_ctrl.design.eigen`); the single loop's sensitivity
peak <= ms_max on a frequency grid; on the guideway (the vehicle frozen at standstill at
each of a set of positions on each of a set of layouts, girder in the loop): spectral
abscissa <= -guideway_sigma_min and the damping ratio of the pole carrying each girder
mode >= guideway_zeta_min; a budget: RMS current <= current_rms_max_A and RMS applied
voltage <= voltage_rms_max_V (mean squares over the loops; the reduced grid is scaled to
the full grid at the optimum, re-solved until the two agree); design variables within
bounds.  A feasibility phase (least uniform violation) rejects a problem no controller
within the bounds can meet, naming the constraint, before the main solve.  The result
lists the active constraints and bounds with their multipliers: how much the objective
would fall per unit of each limit relaxed.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

import casadi as ca
import numpy as np

from ..guideway.irregularity import PLATES, IrregularityProfile
from ..config.params import ParameterError, Params, default_params
from ..simulation.atomic import atomic_write
from ..analysis.delay import with_loop_delay
from ..analysis.random_response import input_components, random_response
from ..vehicle.model import VehicleModel, build_vehicle
from .eigen import GirderModeDampingRatios, RightmostEigenvalues
from .parametric import GAINS, OBSERVER_CONSTANTS, ControllerFamily

__all__ = ["RedesignSpec", "RedesignResult", "ActiveItem", "redesign", "objective_mean_squares",
           "affine_gain_model", "write_controller_toml", "place_loop_poles", "target_pole", "PlacementResult",
           "check_gains", "check_observer", "guideway_positions", "IPOPT_QUIET", "GAINS", "OBSERVER_CONSTANTS"]


@dataclass(frozen=True)
class RedesignSpec:
    gains: tuple[str, ...] = ("k1", "k2", "k4", "k5")
    factor_bounds: tuple[float, float] = (0.25, 4.0)  # each gain within [lo, hi] x its Table 3 value
    speeds_kmh: tuple[float, ...] = (300.0,)
    grade: str = "normal"
    model: str = "3d"
    weight_acc: float = 1.0
    weight_gap: float = 1.0
    weight_current: float = 0.2
    sigma_min: float = 0.05      # 1/s: every closed-loop eigenvalue has Re <= -sigma_min
    ms_max: float = 1.6          # single-loop sensitivity peak bound
    current_rms_max_A: float | None = None
    n_bins: int = 60
    n_eig: int = 8               # rightmost eigenvalues constrained (vehicle); 3 for the single loop
    plates: str = "independent"  # the scenario default (scenario key irregularity.plates)
    observer: tuple[str, ...] = ()  # observer constants (T1..T5, V1..V3) optimised as well
    observer_bounds: tuple[float, float] = (0.5, 2.0)  # each within [lo, hi] x its starting value
    voltage_rms_max_V: float | None = None  # RMS applied voltage deviation (mean over the loops)
    guideway_sigma_min: float | None = None  # 1/s: spectral abscissa on the guideway <= -this
    guideway_zeta_min: float | None = None   # damping ratio of every girder mode's pole >= this
    guideway_positions_m: tuple[float, ...] = ()  # vehicle centre from the first span's start; () = 5 over span 1
    guideway_scenarios: tuple[str, ...] = ()  # further scenario files whose layouts are constrained too

    @property
    def variables(self) -> tuple[str, ...]:
        return tuple(self.gains) + tuple(self.observer)

    @property
    def on_guideway(self) -> bool:
        return self.guideway_sigma_min is not None or self.guideway_zeta_min is not None

    def check(self) -> None:
        """Raise :class:`ParameterError` (one line naming the field, the value and what was
        expected) for a spec that cannot be solved."""
        check_gains(self.gains, "redesign")
        check_observer(self.observer, "redesign")
        for name in ("factor_bounds", "observer_bounds"):
            _check_bounds(name, getattr(self, name))
        if self.plates not in PLATES:
            raise ParameterError(f"redesign: plates {self.plates!r}; expected one of {', '.join(PLATES)}")
        if self.model not in ("3d", "2d"):
            raise ParameterError(f"redesign: model {self.model!r}; expected '3d' or '2d'")
        if not self.speeds_kmh or not all(_positive(v) for v in self.speeds_kmh):
            raise ParameterError(f"redesign: speeds_kmh {self.speeds_kmh!r}; expected one or more speeds > 0 km/h")
        for name in ("sigma_min", "ms_max"):
            if not _positive(getattr(self, name)):
                raise ParameterError(f"redesign: {name} = {getattr(self, name)!r}; expected > 0")
        if self.ms_max <= 1:
            raise ParameterError(f"redesign: ms_max = {self.ms_max!r}; expected > 1 (|S| = 1 at high frequency)")
        for name in ("weight_acc", "weight_gap", "weight_current"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(f"redesign: {name} = {v!r}; expected a finite weight >= 0")
        for name, unit in (("current_rms_max_A", "A"), ("voltage_rms_max_V", "V"), ("guideway_sigma_min", "1/s")):
            v = getattr(self, name)
            if v is not None and not _positive(v):
                raise ParameterError(f"redesign: {name} = {v!r}; expected > 0 {unit}")
        z = self.guideway_zeta_min
        if z is not None and not (_positive(z) and z < 1):
            raise ParameterError(f"redesign: guideway_zeta_min = {z!r}; expected a damping ratio 0 < zeta < 1")
        self._check_guideway()

    def _check_guideway(self) -> None:
        pos = self.guideway_positions_m
        if not all(isinstance(x, (int, float)) and math.isfinite(x) for x in pos):
            raise ParameterError(f"redesign: guideway_positions_m {pos!r}; expected finite positions in m")
        for f in self.guideway_scenarios:
            if not Path(f).is_file():
                raise ParameterError(f"redesign: guideway scenario {str(f)!r} is not a file; expected a scenario "
                                     f"TOML file like models/base_case.toml")
        if (pos or self.guideway_scenarios) and not self.on_guideway:
            raise ParameterError("redesign: guideway positions or scenarios given without a guideway constraint; "
                                 "expected guideway_sigma_min and/or guideway_zeta_min")


def _check_bounds(name: str, fb) -> None:
    if (not isinstance(fb, (tuple, list)) or len(fb) != 2
            or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in fb)):
        raise ParameterError(f"redesign: {name} {fb!r}; expected two numbers LO,HI with 0 < LO <= 1 <= HI")
    lo, hi = fb
    if not 0 < lo <= 1 <= hi:
        raise ParameterError(f"redesign: {name} {tuple(fb)!r}; expected 0 < lo <= 1 <= hi")


def _positive(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v) and v > 0


def check_gains(gains: Sequence[str], who: str) -> None:
    """One-line :class:`ParameterError` unless ``gains`` are distinct names among k1..k5."""
    bad = [g for g in gains if g not in GAINS]
    if bad or not gains or len(set(gains)) != len(gains):
        raise ParameterError(f"{who}: gains {','.join(map(str, gains)) or '(none)'}; expected distinct names "
                             f"among {','.join(GAINS)}" + (f" (unknown: {','.join(map(str, bad))})" if bad else ""))


def check_observer(names: Sequence[str], who: str) -> None:
    """One-line :class:`ParameterError` unless ``names`` are distinct observer constants."""
    bad = [n for n in names if n not in OBSERVER_CONSTANTS]
    if bad or len(set(names)) != len(names):
        raise ParameterError(f"{who}: observer {','.join(map(str, names))}; expected distinct names among "
                             f"{','.join(OBSERVER_CONSTANTS)}" + (f" (unknown: {','.join(map(str, bad))})"
                                                                  if bad else ""))


@dataclass(frozen=True)
class ActiveItem:
    """An active constraint or bound at the optimum: its value and limit (in the units of
    its name), the solver's multiplier(s) (summed over the rows of a constraint with
    several) and ``objective_per_unit``: how much the objective falls per unit of the
    limit relaxed (first-order sensitivity from the multiplier)."""

    name: str
    value: float
    limit: float
    multiplier: float
    objective_per_unit: float

    def to_dict(self) -> dict:
        return {"name": self.name, "value": self.value, "limit": self.limit, "multiplier": self.multiplier,
                "objective_per_unit": self.objective_per_unit}


@dataclass(frozen=True)
class RedesignResult:
    gains_before: dict[str, float]  # every design variable (gains and observer constants)
    gains_after: dict[str, float]
    objective_before: float
    objective_after: float
    active_constraints: tuple[str, ...]
    table: dict[str, dict[str, float]]  # quantity -> {"before": ..., "after": ...}
    status: str
    spec: RedesignSpec = field(repr=False)
    active: tuple[ActiveItem, ...] = ()

    def to_pandas(self):
        import pandas as pd

        return pd.DataFrame(self.table).T


# --------------------------------------------------------------------------- affine model
def _with_gains(p: Params, gains: Mapping[str, float]) -> Params:
    """``p`` with controller constants (gains or observer constants) replaced by name."""
    return p.with_overrides({f"controller.{k}": float(v) for k, v in gains.items()})


def affine_gain_model(p: Params, kind: str, gains: Sequence[str], loop_gain=1.0):
    """``(model, (A0, B0, C0, D0), {gain: (dA, dB, dC, dD)})``: the vehicle model built at
    the parameters' gains, its exact linear model (``model.linearize(loop_gain)``) and the
    change of each matrix per unit of each gain (exact: the model is affine in the gains)."""
    m0 = build_vehicle(p, kind)
    base = m0.linearize(loop_gain)
    d = {}
    for g in gains:
        k0 = p[f"controller.{g}"]
        step = abs(k0) if k0 != 0 else 1.0
        m1 = build_vehicle(_with_gains(p, {g: k0 + step}), kind)
        d[g] = tuple((b1 - b0) / step for b1, b0 in zip(m1.linearize(loop_gain), base))
    return m0, base, d


# --------------------------------------------------------------------------- symbolic pieces
@dataclass(frozen=True)
class _BinnedSpectrum:
    """The plate covariance summed over log-spaced bins of the harmonics: ``wavenumbers``
    (one per bin) and ``harmonic_covariance()`` (n_bins, 4, 4), the two things
    :func:`~maglev_ctrl.analysis.random_response.input_components` reads of a profile."""

    wavenumbers: np.ndarray
    covariance: np.ndarray

    def harmonic_covariance(self) -> np.ndarray:
        return self.covariance


def _bins(prof: IrregularityProfile, n_bins: int) -> _BinnedSpectrum:
    """Log-spaced bins of the harmonics, each carried by the geometric mean of its
    wavenumbers with the sum of its harmonics' 4 x 4 plate covariances."""
    W = prof.wavenumbers
    edges = np.geomspace(W[0], W[-1] * (1 + 1e-9), n_bins + 1)
    idx = np.clip(np.searchsorted(edges, W, side="right") - 1, 0, n_bins - 1)
    keep = np.unique(idx)
    Wb = np.array([np.exp(np.mean(np.log(W[idx == b]))) for b in keep])
    P = np.moveaxis(prof.harmonic_covariance(), 0, -1)  # (4, 4, n): sum each entry over a contiguous axis
    return _BinnedSpectrum(Wb, np.array([np.ascontiguousarray(P[..., idx == b]).sum(axis=-1) for b in keep]))


def _mean_squares(Asym, Bsym, Csym, Dsym, model: VehicleModel, rows: dict[str, list[int]], speeds, prof, n_bins):
    """Symbolic mean squares {group: MX} (mean over the rows of each group):
    ``sum_k v_k |H U_k|^2`` over the independent input components of each bin (the
    matrices may carry more states than ``model``, e.g. the loop delay's filter)."""
    n = Asym.size1()
    binned = _bins(prof, n_bins)
    I = ca.DM.eye(n)
    out = {g: 0 for g in rows}
    all_rows = sorted({r for rs in rows.values() for r in rs})
    Cr = Csym[all_rows, :]
    Dr = Dsym[all_rows, :]
    pos = {r: k for k, r in enumerate(all_rows)}
    for V in speeds:
        U, v = input_components(model, V, binned)
        comps = [k for k in range(len(v)) if np.any(v[k]) and np.any(U[k])]
        for b, Om in enumerate(binned.wavenumbers):
            om = V * Om
            cols_r = ca.horzcat(*[ca.DM(U[k, b].real) for k in comps])
            cols_i = ca.horzcat(*[ca.DM(U[k, b].imag) for k in comps])
            M = ca.vertcat(ca.horzcat(-Asym, -om * I), ca.horzcat(om * I, -Asym))
            rhs = ca.vertcat(ca.mtimes(Bsym, cols_r), ca.mtimes(Bsym, cols_i))
            X = ca.solve(M, rhs, "lapacklu", {})  # dense LAPACK LU: 2.4x faster than the default sparse QR
            Yr = ca.mtimes(Cr, X[:n, :]) + ca.mtimes(Dr, cols_r)
            Yi = ca.mtimes(Cr, X[n:, :]) + ca.mtimes(Dr, cols_i)
            w = ca.DM([v[k, b] for k in comps]).T / len(speeds)
            P = (Yr ** 2 + Yi ** 2) * ca.repmat(w, len(all_rows), 1)
            for g, rs in rows.items():
                out[g] = out[g] + ca.sum2(ca.sum1(P[[pos[r] for r in rs], :])) / len(rs)
    return out


MS_KEYS = ("acc", "gap", "current", "voltage")


def _groups(model: VehicleModel) -> dict[str, list[int]]:
    names = model.output_names
    return {"acc": [names.index("cabin.acc_z")],
            "gap": [names.index(f"{s}.gap") for s in model.groups["sensors"]],
            "current": [names.index(f"{l}.current") for l in model.loop_names()],
            "voltage": [names.index(f"{l}.voltage") for l in model.loop_names()]}


def _numeric_ms(model: VehicleModel, p: Params, speeds, grade, plates: str) -> dict[str, float]:
    """Exact (full harmonic grid) mean squares of the groups, by the random response of
    the model with its loop delay (:func:`~maglev_ctrl.analysis.delay.with_loop_delay`)."""
    g = _groups(model)
    dm = with_loop_delay(model)
    outs = [model.output_names[r] for rs in g.values() for r in rs]
    res = {k: 0.0 for k in g}
    for V in speeds:
        rr = random_response(dm, V, outs, grade, p, plates=plates)
        for k, rs in g.items():
            res[k] += np.mean([rr.rms[model.output_names[r]] ** 2 for r in rs]) / len(speeds)
    return res


# --------------------------------------------------------------------------- constraints
# IPOPT stays silent on stdout: no banner (sb), no iteration table, no timing summary.
IPOPT_QUIET = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False}
FEASIBILITY_MAX_ITER = 40
MAX_ITER = 200  # IPOPT iterations of one solve of the redesign
BUDGETS = (("current", "current_rms_max_A", "A"), ("voltage", "voltage_rms_max_V", "V"))


class _IterationReport(ca.Callback):
    """IPOPT's per-iteration hook: calls ``report(iteration, objective)`` (progress for the
    caller; the library prints nothing).  Returns 0, so the solver never stops because of it."""

    def __init__(self, name: str, nx: int, ng: int, n_p: int, report: Callable[[int, float], None]):
        ca.Callback.__init__(self)
        self.sizes = {"x": nx, "lam_x": nx, "g": ng, "lam_g": ng, "lam_p": n_p, "f": 1}
        self.report, self.iteration = report, 0
        self.construct(name, {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.sizes[ca.nlpsol_out(i)], 1)

    def eval(self, arg):
        self.iteration += 1
        self.report(self.iteration, float(arg[ca.nlpsol_out().index("f")]))
        return [0]


def _ipopt_options(verbose: bool, max_iter: int) -> dict:
    return {**IPOPT_QUIET, "ipopt.print_level": 5 if verbose else 0,
            "ipopt.hessian_approximation": "limited-memory", "ipopt.max_iter": max_iter,
            "ipopt.tol": 1e-7, "ipopt.acceptable_tol": 1e-5, "ipopt.bound_relax_factor": 0.0,
            "ipopt.honor_original_bounds": "yes"}

@dataclass
class _Constraints:
    """The NLP's constraints ``lb <= g(s, p) <= ub`` with a name each; ``p`` holds 1/Ms^2
    and the two budgets' grid scales.  ``group`` names the constraint a row belongs to,
    ``kind`` how its value reads (see :func:`_natural`) and ``slope`` the change of the row's
    bound per unit of the constraint's limit (for the multipliers' meaning)."""

    g: list = field(default_factory=list)
    lb: list = field(default_factory=list)
    ub: list = field(default_factory=list)
    names: list = field(default_factory=list)
    groups: list = field(default_factory=list)
    kinds: dict = field(default_factory=dict)  # group -> (kind, limit, slope)
    weights: list = field(default_factory=list)  # a row's unit of violation in the feasibility phase
    ms_bound: ca.MX = field(default_factory=lambda: ca.MX.sym("ms_bound"))  # 1 / Ms^2 (a parameter)
    scale: ca.MX = field(default_factory=lambda: ca.MX.sym("budget_scale", 2))  # full / binned mean squares
    callbacks: list = field(default_factory=list)  # CasADi callbacks must outlive the expressions

    def add(self, expr, lb: float, ub: float, name: str, n: int = 1, group: str | None = None,
            kind: tuple = ("max", None, 1.0), weight: float = 1.0) -> None:
        self.g.append(expr)
        self.weights += [weight] * n
        self.lb += [lb] * n
        self.ub += [ub] * n
        self.names += [name] * n
        self.groups += [group or name] * n
        self.kinds.setdefault(group or name, kind)

    @property
    def p_sym(self):
        return ca.vertcat(self.ms_bound, self.scale)

    def violation(self, gv: np.ndarray) -> np.ndarray:
        return np.maximum(np.array(self.lb) - gv, gv - np.array(self.ub))

    def worst(self, gv: np.ndarray) -> str:
        k = int(np.argmax(self.violation(gv)))
        return (f"'{self.names[k]}' (value {gv[k]:.4g}, allowed [{self.lb[k]:.4g}, {self.ub[k]:.4g}])")


def _eig_constraint(c: _Constraints, cb, arg, bound: float, name: str, lower: bool = False) -> None:
    c.callbacks.append(cb)
    lb, ub = (bound, np.inf) if lower else (-np.inf, bound)
    c.add(cb(arg), lb, ub, name, cb.n_out, kind=("min" if lower else "max", bound, 1.0), weight=max(abs(bound), 1e-3))


def _margin_constraints(spec: RedesignSpec, p0: Params, fam: ControllerFamily, theta) -> _Constraints:
    """Spectral abscissa of the vehicle and of the single loop <= -sigma_min, and the single
    loop's sensitivity |1 + L|^2 >= 1/Ms^2 on a frequency grid (every model with its loop
    delay)."""
    c = _Constraints()
    names = spec.variables
    _eig_constraint(c, RightmostEigenvalues("rightmost_vehicle", fam.base[0], fam.dA(), spec.n_eig),
                    fam.delta(theta), -spec.sigma_min,
                    f"spectral abscissa of the {spec.model} vehicle <= -{spec.sigma_min:g} 1/s")
    sl = build_vehicle(p0, "single_loop")
    closed = ControllerFamily(sl, names, p0)
    _eig_constraint(c, RightmostEigenvalues("rightmost_loop", closed.base[0], closed.dA(), 3),
                    closed.delta(theta), -spec.sigma_min,
                    f"spectral abscissa of the single loop <= -{spec.sigma_min:g} 1/s")
    opened = ControllerFamily(sl, names, p0, loop_gain=0.0)
    iu = sl.input_names.index("loop1.voltage")
    iy = sl.output_names.index("loop1.voltage_ctrl")
    Al, Bl, Cl, Dl = opened.matrices(theta)
    Bl, Cl, Dl = Bl[:, iu], Cl[iy, :], Dl[iy, iu]
    nl = opened.n_states
    Il = ca.DM.eye(nl)
    group = f"single-loop sensitivity peak <= {spec.ms_max:g}"
    for f in np.geomspace(0.3, 200.0, 120):
        om = 2 * math.pi * f
        M = ca.vertcat(ca.horzcat(-Al, -om * Il), ca.horzcat(om * Il, -Al))
        X = ca.solve(M, ca.vertcat(Bl, ca.DM.zeros(nl, 1)))
        Gr = ca.mtimes(Cl, X[:nl]) + Dl
        Gi = ca.mtimes(Cl, X[nl:])
        # L = -G (negative-feedback convention): |1 + L|^2 = |1 - G|^2 >= 1 / Ms^2
        c.add((1 - Gr) ** 2 + Gi ** 2 - c.ms_bound, 0.0, np.inf, f"{group} (at {f:.3g} Hz)", group=group,
              kind=("ms", spec.ms_max, 2 / spec.ms_max ** 3), weight=1 / spec.ms_max ** 2)
    return c


def _guideways(spec: RedesignSpec, params: Params, scenario) -> list[tuple[str, object, object]]:
    """``(label, scenario, layout)`` of every guideway the constraints hold on: the given
    scenario (default the base case) when it has spans, and ``spec.guideway_scenarios``."""
    from ..config.scenario import load_scenario
    from ..simulation.plan import build_layout

    base = scenario if scenario is not None else load_scenario()
    out = []
    for sc in [base] + [load_scenario(f) for f in spec.guideway_scenarios]:
        layout = build_layout(sc, params)
        if layout is None or not layout.n_spans:
            if sc is base and spec.guideway_scenarios:
                continue  # the further scenarios carry the guideways
            raise ParameterError(f"{sc.source}: the guideway constraint needs a layout with spans; the scenario "
                                 f"has a rigid track (scenario.layout.rigid_track / n_spans)")
        out.append((Path(sc.source).stem, sc, layout))
    return out


def guideway_positions(spec: RedesignSpec, layout) -> tuple[float, ...]:
    """The constrained positions on ``layout`` (vehicle centre from the first span's
    start, m): the spec's, or five from the first span's entry to its exit."""
    if spec.guideway_positions_m:
        return tuple(float(x) for x in spec.guideway_positions_m)
    return tuple(float(x) for x in np.linspace(0.0, layout.span_end(0) - float(layout.span_starts[0]), 5))


def _guideway_constraints(spec: RedesignSpec, p0: Params, model: VehicleModel, theta, c: _Constraints,
                          guideways) -> None:
    """On each guideway and position, the vehicle frozen at standstill with the girder in
    the loop (:func:`~maglev_ctrl.analysis.guideway_stability.on_guideway_model`, loop
    delay included): spectral abscissa <= -guideway_sigma_min and each girder mode's pole
    damping >= guideway_zeta_min."""
    from ..analysis.coupled import girder_state_names
    from ..analysis.guideway_stability import on_guideway_model

    for label, sc, layout in guideways:
        for x in guideway_positions(spec, layout):
            cm = on_guideway_model(sc, p0, x, 0.0, model=model, layout=layout)
            fam = ControllerFamily(cm, spec.variables, p0)
            where = f"on {label} at x = {x:g} m"
            k = len(c.callbacks)
            if spec.guideway_sigma_min is not None:
                _eig_constraint(c, RightmostEigenvalues(f"rightmost_guideway{k}", fam.base[0], fam.dA(), spec.n_eig),
                                fam.delta(theta), -spec.guideway_sigma_min,
                                f"spectral abscissa {where} <= -{spec.guideway_sigma_min:g} 1/s")
            if spec.guideway_zeta_min is not None:
                gn = girder_state_names(cm.modes)
                nm = len(gn) // 2
                idx = {n: i for i, n in enumerate(fam.state_names)}
                groups = [[idx[gn[i]], idx[gn[nm + i]]] for i in range(nm)]
                _eig_constraint(c, GirderModeDampingRatios(f"girder_damping{k}", fam.base[0], fam.dA(), groups),
                                fam.delta(theta), spec.guideway_zeta_min,
                                f"girder-mode damping {where} >= {spec.guideway_zeta_min:g}", lower=True)


def _budget_constraints(spec: RedesignSpec, c: _Constraints, ms: dict) -> None:
    """RMS current / voltage <= limit, as ``ms * scale / limit^2 <= 1`` (``scale``: the
    full grid's mean square over the reduced grid's, a parameter of the solve)."""
    for k, (key, name, unit) in enumerate(BUDGETS):
        lim = getattr(spec, name)
        if lim is not None:
            c.add(ms[key] * c.scale[k] / lim ** 2, -np.inf, 1.0, f"RMS {key} <= {lim:g} {unit}",
                  kind=("rms", lim, 2 / lim))


def _bounds(spec: RedesignSpec) -> tuple[np.ndarray, np.ndarray]:
    lo = np.r_[[spec.factor_bounds[0]] * len(spec.gains), [spec.observer_bounds[0]] * len(spec.observer)]
    hi = np.r_[[spec.factor_bounds[1]] * len(spec.gains), [spec.observer_bounds[1]] * len(spec.observer)]
    return lo, hi


def _bounds_text(spec: RedesignSpec) -> str:
    t = f"factor_bounds {tuple(spec.factor_bounds)}"
    return t + (f" and observer_bounds {tuple(spec.observer_bounds)}" if spec.observer else "")


def _check_feasible(spec: RedesignSpec, c: _Constraints, s, p, verbose: bool, what: str, tol=1e-6) -> None:
    """Phase 1: the least uniform relative violation ``t`` of the constraints so far within
    the bounds (``min t`` subject to ``g - t w <= ub``, ``g + t w >= lb``, ``t >= 0``, with
    ``w`` each row's unit: sigma, zeta, 1/Ms^2 or the budget; at most
    FEASIBILITY_MAX_ITER iterations).  A remaining violation beyond ``tol`` (per row, in
    the row's units) raises ParameterError naming the constraint that cannot be met."""
    g = ca.vertcat(*c.g)
    n = s.numel()
    lb, ub, w = np.array(c.lb), np.array(c.ub), np.array(c.weights)
    gfun = ca.Function("g_phase1", [s, c.p_sym], [g])
    ones = np.ones(n)
    viol0 = c.violation(np.asarray(gfun(ones, p)).ravel())
    if viol0.max() <= 0:
        return
    t = ca.MX.sym("t")
    iu, il = np.flatnonzero(np.isfinite(ub)), np.flatnonzero(np.isfinite(lb))
    G = ca.vertcat(g[iu.tolist()] - t * ca.DM(w[iu]), g[il.tolist()] + t * ca.DM(w[il]))
    solver = ca.nlpsol("feasibility", "ipopt", {"x": ca.vertcat(s, t), "f": t, "g": G, "p": c.p_sym},
                       _ipopt_options(verbose, FEASIBILITY_MAX_ITER))
    lo, hi = _bounds(spec)
    sol = solver(x0=np.r_[ones, (viol0 / w).max() * 1.01], p=p, lbx=np.r_[lo, 0.0], ubx=np.r_[hi, np.inf],
                 lbg=np.r_[np.full(len(iu), -np.inf), lb[il]], ubg=np.r_[ub[iu], np.full(len(il), np.inf)])
    s1 = np.asarray(sol["x"]).ravel()[:n]
    gv = np.asarray(gfun(s1, p)).ravel()
    if np.any(c.violation(gv) > tol):
        st = solver.stats()
        how = ("converged to a least violation > 0" if st["success"] else
               f"no feasible point within {st['iter_count']} iterations, IPOPT: {st['return_status']}")
        raise ParameterError(
            f"redesign: no controller within {_bounds_text(spec)} meets {what} (feasibility phase, {how}); the "
            f"constraint that cannot be met is {c.worst(gv)} - relax it or widen the bounds")


# --------------------------------------------------------------------------- main entry
def redesign(spec: RedesignSpec | None = None, params: Params | None = None, verbose: bool = False,
             on_iteration: Callable[[int, float], None] | None = None, scenario=None) -> RedesignResult:
    """Optimise the controller constants of ``spec`` (see the module text); the guideway
    constraints hold on ``scenario``'s layout (default the base case) and on
    ``spec.guideway_scenarios``.  A spec whose constraints no controller within the
    bounds can meet is rejected by a feasibility phase (ParameterError naming the
    constraint): the margin and guideway constraints before the objective is built, the
    budget after.  ``on_iteration(iteration, objective)`` is called after every IPOPT
    iteration of the main solve (at most :data:`MAX_ITER` per solve; progress for the caller)."""
    spec = spec or RedesignSpec()
    spec.check()
    p0 = params or default_params()
    names = spec.variables
    theta0 = np.array([float(p0[f"controller.{g}"]) for g in names])
    for g, v in zip(names, theta0):
        if v == 0:
            raise ParameterError(f"redesign: controller.{g} = 0 in the starting parameters; the design variables "
                                 f"are scaled by factors of their starting values, so a zero value cannot move - "
                                 f"leave it out of 'gains'/'observer' or start from a nonzero value")
    guideways = _guideways(spec, p0, scenario) if spec.on_guideway else []
    model = build_vehicle(p0, spec.model)
    fam = ControllerFamily(model, names, p0)
    s = ca.MX.sym("s", len(names))  # factors: theta_i = s_i theta_i0
    theta = s * ca.DM(theta0)
    con = _margin_constraints(spec, p0, fam, theta)
    _guideway_constraints(spec, p0, model, theta, con, guideways)
    _check_feasible(spec, con, s, np.r_[1 / spec.ms_max ** 2, 1.0, 1.0], verbose,
                    "the margin constraints" + (" on the guideway" if guideways else ""))

    speeds = [v / 3.6 for v in spec.speeds_kmh]
    budget = any(getattr(spec, b[1]) is not None for b in BUDGETS)
    if budget:  # before the objective is built: an infeasible budget is named quickly
        full0 = _numeric_ms(model, p0, speeds, spec.grade, spec.plates)
        _check_budget_feasible(spec, p0, model, fam, theta, s, con, full0, verbose)
    ms = _symbolic_ms(spec, p0, model, fam, theta)
    ms_fun = ca.Function("ms", [s], [ms[k] for k in MS_KEYS])
    ones = np.ones(len(names))
    binned0 = [float(v) for v in ms_fun(ones)]
    J = (spec.weight_acc * ms["acc"] / binned0[0] + spec.weight_gap * ms["gap"] / binned0[1]
         + spec.weight_current * ms["current"] / binned0[2])
    scale0 = np.ones(2)
    if budget:
        scale0 = np.array([full0[k] / binned0[MS_KEYS.index(k)] for k, _, _ in BUDGETS])
        _budget_constraints(spec, con, ms)
    sol, status, s_opt, p_opt = _solve(spec, s, J, con, p0, theta0, verbose, on_iteration, ms_fun, scale0)
    gv = np.asarray(ca.Function("g", [s, con.p_sym], [ca.vertcat(*con.g)])(s_opt, p_opt)).ravel()
    active = _active_set(spec, con, gv, sol, s_opt, p_opt)
    after = {g: float(v * si) for g, v, si in zip(names, theta0, s_opt)}
    table = _before_after(p0, _with_gains(p0, after), spec, speeds, guideways)
    J0 = float(ca.Function("J", [s], [J])(ones))
    return RedesignResult(dict(zip(names, map(float, theta0))), after, J0, float(sol["f"]),
                          tuple(a.name for a in active), table, status, spec, tuple(active))


PHASE1_BINS = 15  # the budget's feasibility phase runs on this coarser grid
PHASE1_BUDGET_SLACK = 0.05  # ... and calls the budget infeasible beyond this excess of (RMS / limit)^2


def _check_budget_feasible(spec: RedesignSpec, p0: Params, model, fam, theta, s, con: _Constraints, full0,
                           verbose: bool) -> None:
    """Phase 1 of the budget: the margin constraints and the budget on a grid of
    PHASE1_BINS bins (scaled to the full grid at the start), so that an infeasible budget
    is named in seconds; a violation below PHASE1_BUDGET_SLACK (the coarse grid's error
    across the bounds is smaller) is left to the main solve, which names it too."""
    coarse = _symbolic_ms(dataclasses.replace(spec, n_bins=min(spec.n_bins, PHASE1_BINS)), p0, model, fam, theta)
    c0 = [float(v) for v in ca.Function("ms1", [s], [coarse[k] for k in MS_KEYS])(np.ones(s.numel()))]
    c1 = dataclasses.replace(con, g=list(con.g), lb=list(con.lb), ub=list(con.ub), names=list(con.names),
                             groups=list(con.groups), kinds=dict(con.kinds), weights=list(con.weights))
    _budget_constraints(spec, c1, coarse)
    tol = np.where(np.arange(len(c1.lb)) >= len(con.lb), PHASE1_BUDGET_SLACK, 1e-6)
    scale = [full0[k] / c0[MS_KEYS.index(k)] for k, _, _ in BUDGETS]
    _check_feasible(spec, c1, s, np.r_[1 / spec.ms_max ** 2, scale], verbose, "the budget", tol)


def _symbolic_ms(spec: RedesignSpec, p0: Params, model: VehicleModel, fam: ControllerFamily, theta) -> dict:
    """The binned mean squares {group: MX} as functions of the controller constants."""
    prof = IrregularityProfile.synthesize(p0, spec.grade, 0, spec.plates)
    A, B, C, D = fam.matrices(theta)
    return _mean_squares(A, B, C, D, model, _groups(model), [v / 3.6 for v in spec.speeds_kmh], prof, spec.n_bins)


def objective_mean_squares(spec: RedesignSpec | None = None, params: Params | None = None) -> dict[str, float]:
    """The mean squares the objective and the budget of :func:`redesign` are built from,
    at the start (binned grid of ``spec.n_bins``; mean over the speeds): ``{"acc": m^2/s^4,
    "gap": m^2, "current": A^2, "voltage": V^2, "n_bins": bins used}``.  With at least one
    bin per harmonic they are the random response's own mean squares."""
    spec = spec or RedesignSpec()
    spec.check()
    p0 = params or default_params()
    names = spec.variables
    theta0 = np.array([float(p0[f"controller.{g}"]) for g in names])
    model = build_vehicle(p0, spec.model)
    s = ca.MX.sym("s", len(names))
    ms = _symbolic_ms(spec, p0, model, ControllerFamily(model, names, p0), s * ca.DM(theta0))
    vals = ca.Function("ms", [s], [ms[k] for k in MS_KEYS])(np.ones(len(names)))
    n_bins = len(_bins(IrregularityProfile.synthesize(p0, spec.grade, 0, spec.plates), spec.n_bins).wavenumbers)
    return {**{k: float(v) for k, v in zip(MS_KEYS, vals)}, "n_bins": n_bins}


def _solve(spec: RedesignSpec, s, J, con: _Constraints, p0: Params, theta0, verbose: bool,
           on_iteration: Callable[[int, float], None] | None, ms_fun, scale0):
    """IPOPT from the start; the optimum is re-checked by the analysis code and the
    problem re-solved from it (<= 6 solves): the frequency grid can miss the exact
    sensitivity peak (the bound is tightened) and the budgets' reduced grid is rescaled
    to the full grid at the optimum."""
    from ..analysis import linear

    g_all = ca.vertcat(*con.g)
    opts = _ipopt_options(verbose, MAX_ITER)
    hook = None
    if on_iteration is not None:  # kept referenced while the solver lives
        hook = _IterationReport("redesign_iterations", s.numel(), g_all.numel(), con.p_sym.numel(), on_iteration)
        opts["iteration_callback"] = hook
    solver = ca.nlpsol("redesign", "ipopt", {"x": s, "f": J, "g": g_all, "p": con.p_sym}, opts)
    gfun = ca.Function("g", [s, con.p_sym], [g_all])
    lo, hi = _bounds(spec)
    target, scale, x_start = spec.ms_max, np.array(scale0, float), np.ones(s.numel())
    budgets = [(k, key, getattr(spec, name)) for k, (key, name, _) in enumerate(BUDGETS) if getattr(spec, name)]
    for _attempt in range(6):
        pv = np.r_[1 / target ** 2, scale]
        sol = solver(x0=x_start, p=pv, lbx=lo, ubx=hi, lbg=con.lb, ubg=con.ub)
        st = solver.stats()
        s_opt = np.asarray(sol["x"]).ravel()
        gv = np.asarray(gfun(s_opt, pv)).ravel()
        if not st["success"] or np.max(con.violation(gv)) > 1e-6:
            raise ParameterError(
                f"redesign: no feasible controller found (IPOPT: {st['return_status']}); the constraint that cannot "
                f"be met is {con.worst(gv)} - relax it or widen {_bounds_text(spec)}")
        p_try = _with_gains(p0, {g: v * si for g, v, si in zip(spec.variables, theta0, s_opt)})
        ms_exact = linear.loop_margins(with_loop_delay(build_vehicle(p_try, "single_loop")))[0].sensitivity_peak
        done = ms_exact <= spec.ms_max
        if budgets:
            full = _numeric_ms(build_vehicle(p_try, spec.model), p_try, [v / 3.6 for v in spec.speeds_kmh],
                               spec.grade, spec.plates)
            binned = [float(v) for v in ms_fun(s_opt)]
            lam = np.asarray(sol["lam_g"]).ravel()
            for k, key, lim in budgets:
                rms, row = math.sqrt(full[key]), con.names.index(f"RMS {key} <= {lim:g} {BUDGETS[k][2]}")
                # met on the full grid, and at the limit (to 1e-5) when the budget is active
                done &= rms <= lim * (1 + 1e-5) and (lam[row] <= 1e-10 or rms >= lim * (1 - 1e-5))
                scale[k] = full[key] / binned[MS_KEYS.index(key)]
        if done:
            return sol, st["return_status"], s_opt, pv
        if ms_exact > spec.ms_max:
            target *= spec.ms_max / ms_exact * (1 - 1e-4)
        x_start = s_opt
    raise ParameterError(f"redesign: the optimum does not meet ms_max = {spec.ms_max:g} (single-loop sensitivity "
                         f"peak {ms_exact:.4g}) or the RMS budget on the full grid after 6 re-solves; refine the "
                         f"frequency grid (n_bins)")


def _natural(kind: str, gv: np.ndarray, p_ms: float) -> float:
    """A constraint's value in the units of its limit from its rows ``gv``."""
    if kind == "ms":
        return float(np.max(1 / np.sqrt(np.maximum(gv + p_ms, 1e-300))))
    if kind == "rms":
        return float(np.sqrt(np.max(gv)))  # times the limit: the row is (RMS / limit)^2
    return float(np.max(gv) if kind == "max" else np.min(gv))


def _active_set(spec: RedesignSpec, con: _Constraints, gv, sol, s_opt, pv) -> list[ActiveItem]:
    """The constraints with a row at its bound (within 1e-5 of the row's unit; an interior
    point method leaves tiny multipliers on inactive rows, so those do not count) and the
    design variables on their bounds, each with its value, limit, multiplier and
    objective change per unit."""
    lam_g, lam_x = np.asarray(sol["lam_g"]).ravel(), np.asarray(sol["lam_x"]).ravel()
    lb, ub, w = np.array(con.lb), np.array(con.ub), np.array(con.weights)
    groups = np.array(con.groups)
    out = []
    for grp, (kind, limit, slope) in con.kinds.items():
        rows = np.flatnonzero(groups == grp)
        near = np.minimum(np.abs(gv[rows] - lb[rows]), np.abs(gv[rows] - ub[rows]))
        lam = float(np.abs(lam_g[rows]).sum())
        if np.any(near <= 1e-5 * w[rows]):
            val = _natural(kind, gv[rows], pv[0])
            out.append(ActiveItem(grp, val * limit if kind == "rms" else val, float(limit), lam, lam * slope))
    lo, hi = _bounds(spec)
    for i, g in enumerate(spec.variables):
        for side, v in (("lower", lo[i]), ("upper", hi[i])):
            if abs(s_opt[i] - v) < 1e-6:
                out.append(ActiveItem(f"bound on {g} ({side}: {v:g} x start value)", float(s_opt[i]), float(v),
                                      abs(float(lam_x[i])), abs(float(lam_x[i]))))
    return out


def _before_after(p0: Params, p1: Params, spec: RedesignSpec, speeds, guideways=()) -> dict[str, dict[str, float]]:
    """Margins, eigenvalues, RMS values and comfort of both controllers, recomputed by the
    linear-analysis, random-response and guideway-stability code (full harmonic grid,
    the loop delay as its Pade filter)."""
    from ..analysis import comfort
    from ..analysis import linear

    rows: dict[str, dict[str, float]] = {}
    for tag, p in (("before", p0), ("after", p1)):
        m = build_vehicle(p, spec.model)
        dm, sl = with_loop_delay(m), with_loop_delay(build_vehicle(p, "single_loop"))

        def put(k, v, tag=tag):
            rows.setdefault(k, {})[tag] = float(v)

        for g in GAINS + tuple(spec.observer):
            put(f"controller.{g}", p[f"controller.{g}"])
        put(f"spectral abscissa, {spec.model} vehicle [1/s]", np.linalg.eigvals(dm.A).real.max())
        put("spectral abscissa, single loop [1/s]", np.linalg.eigvals(sl.A).real.max())
        lm = linear.loop_margins(sl)[0]
        put("single loop: sensitivity peak", lm.sensitivity_peak)
        put("single loop: phase margin [deg]", lm.phase_margin_deg)
        put("single loop: lower gain margin [dB]", lm.gain_margin_low_db)
        put("single loop: delay margin [ms]", 1e3 * lm.delay_margin_s)
        ms = _numeric_ms(m, p, speeds, spec.grade, spec.plates)
        put("RMS cabin vertical acceleration [m/s^2]", math.sqrt(ms["acc"]))
        put("RMS gap deviation (mean over sensors) [mm]", 1e3 * math.sqrt(ms["gap"]))
        put("RMS current deviation (mean over loops) [A]", math.sqrt(ms["current"]))
        put("RMS voltage deviation (mean over loops) [V]", math.sqrt(ms["voltage"]))
        V = speeds[0]
        rr = random_response(dm, V, ["cabin.acc_z"], spec.grade, p, plates=spec.plates)
        put(f"ISO 2631-1 W_k RMS, cabin, {V * 3.6:g} km/h [m/s^2]",
            comfort.weighted_rms_from_psd(rr.freq_hz, rr.psd_of("cabin.acc_z"), "Wk"))
        for label, sa, zeta in _guideway_figures(spec, p, m, guideways):
            put(f"on {label}: spectral abscissa, worst position [1/s]", sa)
            put(f"on {label}: least girder-mode damping, worst position", zeta)
    return rows


def _guideway_figures(spec: RedesignSpec, p: Params, model: VehicleModel, guideways):
    """``(label, spectral abscissa, least girder-mode damping)`` per guideway, the worst
    over its constrained positions, by :mod:`maglev_ctrl.analysis.guideway_stability`."""
    from ..analysis import guideway_stability as gs

    for label, sc, layout in guideways:
        reps = []
        for x in guideway_positions(spec, layout):
            cm = gs.on_guideway_model(sc, p, x, 0.0, model=model, layout=layout)
            reps.append(gs.guideway_stability_report(cm, [x], 0.0, margins=False, multiloop=False))
        yield (label, max(r.report.spectral_abscissa for r in reps), min(r.least_girder_damping for r in reps))


def write_controller_toml(result: "RedesignResult | PlacementResult", params: Params, path: str | Path) -> Path:
    """The redesigned controller as a ``[controller]`` parameter file that every command
    accepts with ``--params``."""
    path = Path(path)
    if isinstance(result, RedesignResult):
        header = (f"objective {result.objective_before:.4g} -> {result.objective_after:.4g}; active: "
                  f"{'; '.join(result.active_constraints) or 'none'}")
        source = "redesign: " + ", ".join(f"{n}={getattr(result.spec, n)!r}" for n in
                                          ("speeds_kmh", "grade", "plates", "model", "observer", "sigma_min",
                                           "ms_max", "current_rms_max_A", "voltage_rms_max_V",
                                           "guideway_sigma_min", "guideway_zeta_min"))
    else:
        header = "single-loop poles placed at " + ", ".join(f"{t:.4g}" for t in result.targets)
        source = "redesign: pole placement of the single loop at " + ", ".join(f"{t:.6g}" for t in result.targets)
    lines = [f"# UTM controller redesigned by maglev_ctrl ({header})", "", "[controller]"]
    for k, v in params.section("controller").items():  # the whole section: a file's section must be complete
        key = f"controller.{k}"
        if k in result.gains_after:
            v, src = float(result.gains_after[k]), source
        else:
            src = params.sources[key]
        value = f'"{v}"' if isinstance(v, str) else str(v).lower() if isinstance(v, bool) else repr(v)
        lines.append(f'{k} = {{ value = {value}, unit = "{params.units[key]}", source = "{src}" }}')
    with atomic_write(path) as fh:
        fh.write("\n".join(lines) + "\n")
    tomllib.loads(path.read_text())  # must parse
    return path


# --------------------------------------------------------------------------- classical route
@dataclass(frozen=True)
class PlacementResult:
    gains_before: dict[str, float]
    gains_after: dict[str, float]
    targets: tuple[complex, ...]
    poles_before: tuple[complex, ...]
    poles_after: tuple[complex, ...]
    iterations: int


def target_pole(freq_hz: float, damping: float) -> complex:
    """The upper pole of a pair with natural frequency ``freq_hz`` and damping ratio."""
    if not freq_hz > 0 or not 0 < damping < 1:
        raise ParameterError(f"pole target {freq_hz!r} Hz, damping {damping!r}; expected f > 0 and 0 < damping < 1")
    w = 2 * math.pi * freq_hz
    return complex(-damping * w, w * math.sqrt(1 - damping ** 2))


def place_loop_poles(targets: Sequence[complex], params: Params | None = None,
                     gains: Sequence[str] = ("k1", "k2", "k4", "k5"), max_iter: int = 50) -> PlacementResult:
    """The classical route: move the single levitation loop's dominant poles (each target
    the upper pole of a pair) onto targets by changing the gains, with the least change
    (minimum-norm Gauss-Newton on the relative gain changes, exact eigenvalue
    derivatives).  The other poles go where they go: check them (and the vehicle) after."""
    check_gains(tuple(gains), "place_loop_poles")
    p0 = params or default_params()
    k0 = {g: p0[f"controller.{g}"] for g in gains}
    if any(v == 0 for v in k0.values()):
        raise ParameterError(f"place_loop_poles: a gain among {list(gains)} is 0; expected nonzero start values")
    if 2 * len(targets) > len(gains):
        raise ParameterError(f"place_loop_poles: {len(targets)} pole pairs need at least {2 * len(targets)} gains, "
                             f"got {list(gains)}")
    _, (A0, _, _, _), dM = affine_gain_model(p0, "single_loop", gains)
    dA = [k0[g] * dM[g][0] for g in gains]
    s = np.ones(len(gains))

    def eig(sv):
        lam, V = np.linalg.eig(A0 + sum((si - 1) * Ai for si, Ai in zip(sv, dA)))
        return lam, V

    lam0, _ = eig(s)
    # follow the poles nearest to the targets from the start
    idx = [int(np.argmin(np.abs(lam0 - t))) for t in targets]
    cur = [lam0[i] for i in idx]
    for it in range(1, max_iter + 1):
        lam, V = eig(s)
        W = np.linalg.inv(V)
        sel = [int(np.argmin(np.abs(lam - c))) for c in cur]
        cur = [lam[j] for j in sel]
        r = np.concatenate([[(c - t).real, (c - t).imag] for c, t in zip(cur, targets)])
        if np.max(np.abs(r)) < 1e-10 * max(abs(t) for t in targets):
            break
        J = np.array([[(W[j] @ Ai @ V[:, j]) for Ai in dA] for j in sel])  # complex (n_t, n_g)
        Jr = np.vstack([np.vstack([row.real, row.imag]) for row in J])
        step = -np.linalg.pinv(Jr) @ r
        s = s + step * min(1.0, 0.5 / max(1e-12, np.max(np.abs(step))))
    else:
        raise ParameterError(f"place_loop_poles: no gains place the poles at {list(targets)} within {max_iter} "
                             f"iterations (reached {cur}); choose targets nearer the present poles")
    lam, _ = eig(s)
    if lam.real.max() >= 0:
        raise ParameterError(f"place_loop_poles: the targets are met but another pole of the loop is unstable "
                             f"({lam[np.argmax(lam.real)]:.4g}); choose other targets")
    return PlacementResult(k0, {g: float(k0[g] * si) for g, si in zip(gains, s)}, tuple(targets),
                           tuple(lam0), tuple(lam), it)
