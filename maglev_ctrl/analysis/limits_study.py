"""Where the linear design stops being true: the nonlinear-limits studies (README
'Nonlinear limits', notebook 07, ``docs/figures/make_limits.py``).

Three studies, each a library function that runs the coupled time simulation with both
magnet models (``scenario.magnet_model``) and returns a small :class:`Table` with units:

* :func:`compare_models`: linear against nonlinear magnets on one scenario (default the
  paper's base case): peaks and RMS of the gaps, currents, voltages and cabin
  acceleration, their relative differences and the largest difference of the histories;
  :func:`amplitude_scaling` checks that the difference is O(eps^2) in the irregularity
  amplitude (on a rigid track, where the irregularity is the only excitation);
* :func:`train_study`: the Sec. 5.3 train (10 vehicles, d_v = 24.2 m) over speeds: the
  smallest and largest gap of either model, contact (linear: a gap out of [0, 2 z_o];
  nonlinear: the contact events of the unilateral contacts) and the saturation time;
* :func:`step_limit`: the largest rail step (``[scenario.rail_step]``) a controller rides
  over without contact, by bisection on the step height.

"Without the voltage limit" is ``vehicle.limits.voltage_max = inf`` (:data:`NO_VOLTAGE_LIMIT`);
the current limit and the contacts stay.  Every table writes itself as CSV atomically.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from ..config.params import Params, default_params
from ..config.scenario import Scenario, apply_overrides, load_scenario
from ..simulation.atomic import atomic_write
from ..simulation.results import SimulationResult
from ..simulation.simulate import Simulation

__all__ = ["Table", "ScaledProfile", "NO_VOLTAGE_LIMIT", "NO_LIMITS", "STUDY_CHANNELS", "run_case",
           "compare_models", "ModelComparison", "amplitude_scaling", "train_study", "train_scenario",
           "step_scenario", "StepBisection", "step_limit", "has_contact", "outcome", "gap_bounds",
           "REDESIGNED_CONTROLLER", "controller_params"]

NO_VOLTAGE_LIMIT = {"vehicle.limits.voltage_max": math.inf}
NO_LIMITS = {"vehicle.limits.voltage_max": math.inf, "vehicle.limits.current_max": math.inf,
             "vehicle.limits.contact": False}
STUDY_CHANNELS = ("gaps", "currents", "voltages", "cabin")
GROUPS = (("gap", ".gap", "m"), ("current", ".current", "A"), ("voltage", ".voltage", "V"),
          ("cabin_acc_z", "cabin.acc_z", "m/s^2"))


# ---------------------------------------------------------------------------- tables
@dataclass(frozen=True)
class Table:
    """Rows of named columns with their units (SI; ``-`` for none)."""

    columns: tuple[str, ...]
    units: tuple[str, ...]
    rows: tuple[tuple, ...]

    def column(self, name: str) -> list:
        j = self.columns.index(name)
        return [r[j] for r in self.rows]

    def records(self) -> list[dict]:
        return [dict(zip(self.columns, r)) for r in self.rows]

    def where(self, **match) -> list[dict]:
        """The rows whose columns equal the given values."""
        return [r for r in self.records() if all(r[k] == v for k, v in match.items())]

    def to_csv(self, path: str | Path) -> Path:
        """Write ``name [unit]`` headers and the rows; the file is complete or absent."""
        path = Path(path)
        with atomic_write(path) as fh:
            fh.write(",".join(f"{c} [{u}]" if u != "-" else c for c, u in zip(self.columns, self.units)) + "\n")
            for r in self.rows:
                fh.write(",".join(_csv_cell(v) for v in r) + "\n")
        return path

    def markdown(self, fmt: Mapping[str, str] | None = None) -> str:
        fmt = dict(fmt or {})
        head = "| " + " | ".join(f"{c} ({u})" if u != "-" else c for c, u in zip(self.columns, self.units)) + " |"
        lines = [head, "|" + "---|" * len(self.columns)]
        for r in self.rows:
            cells = [format(v, fmt[c]) if c in fmt and isinstance(v, float) else str(v)
                     for c, v in zip(self.columns, r)]
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines)

    def to_pandas(self):
        import pandas as pd

        return pd.DataFrame(self.records())


def _csv_cell(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    s = str(v)
    return f'"{s}"' if "," in s else s


# ---------------------------------------------------------------------------- runs
class ScaledProfile:
    """An irregularity profile multiplied by ``factor`` (every channel and derivative)."""

    def __init__(self, profile: Any, factor: float):
        self.profile, self.factor = profile, float(factor)

    def __getattr__(self, name: str):
        if name in ("profile", "factor"):
            raise AttributeError(name)
        return getattr(self.profile, name)

    def evaluate_many(self, x, orders):
        return {k: self.factor * v for k, v in self.profile.evaluate_many(x, orders).items()}

    def evaluate(self, channel: str, x, order: int = 0):
        return self.factor * self.profile.evaluate(channel, x, order=order)


REDESIGNED_CONTROLLER = "redesigned_controller_3d.toml"  # in models/, with its provenance


def controller_params(name: str = "table3") -> Params:
    """The default parameters with the Table 3 controller (``"table3"``) or the shipped
    redesigned one (``"redesigned"``, :data:`REDESIGNED_CONTROLLER`)."""
    from ..config.params import load_params, models_dir

    if name == "table3":
        return default_params()
    if name == "redesigned":
        return load_params([models_dir() / REDESIGNED_CONTROLLER])
    raise ValueError(f"controller_params: name {name!r}; expected 'table3' or 'redesigned'")


def run_case(sc: Scenario, p: Params, magnet: str, scenario_sets: Mapping[str, Any] | None = None,
             param_sets: Mapping[str, Any] | None = None, profile: Any = None) -> SimulationResult:
    """One run of ``sc`` with the magnet model ``magnet`` and the given overrides."""
    sets = {"scenario.magnet_model": magnet, **dict(scenario_sets or {})}
    pp = p.with_overrides(dict(param_sets)) if param_sets else p
    return Simulation(apply_overrides(sc, sets), pp, profile=profile).run()


def gap_bounds(params: Mapping[str, Any]) -> tuple[float, float]:
    """The physical range of a nonlinear run's gap with contact on: at most ``z_o`` into the
    rail contact and at most ``z_o`` into the skid pad (``[-z_o, skid_gap + z_o]``, m; at
    the default stiffnesses 160 kN and 80 kN on one magnet, 23 and 11 F_o).  A gap beyond
    it is outside what the contact springs model: a blown-up integration (finite but huge
    gaps and forces) or an impact too hard for them (a rail step larger than the gap)."""
    z_o = float(params["vehicle.magnet.nominal_gap"])
    return -z_o, float(params["vehicle.limits.skid_gap"]) + z_o


def outcome(res: SimulationResult) -> str:
    """``"diverged"`` (the run left the modelled physics: a non-finite gap or, for a
    nonlinear run with contact on, a gap out of :func:`gap_bounds`), ``"contact"`` (a contact
    event of the nonlinear model's unilateral contacts or, for a linear-magnet run, a sensor
    gap out of [0, 2 z_o]: not physically valid) or ``"ok"``."""
    S = res.summary
    if not (math.isfinite(S["gap_min_m"]) and math.isfinite(S["gap_max_m"])) or \
            not all(np.isfinite(res[n]).all() for n in _names(res, ".gap")):
        return "diverged"
    if S.get("magnet_model", "linear") == "linear":
        return "ok" if bool(S["physically_valid"]) else "contact"
    prm = getattr(res, "params", None) or {}
    if prm.get("vehicle.limits.contact", False):
        lo, hi = gap_bounds(prm)
        if not lo <= S["gap_min_m"] <= S["gap_max_m"] <= hi:
            return "diverged"
    return "contact" if int(S["contact_events"]) > 0 else "ok"


def has_contact(res: SimulationResult) -> bool:
    """True when the run has contact or diverged (:func:`outcome`), i.e. the vehicle did not
    ride through."""
    return outcome(res) != "ok"


def _names(res: SimulationResult, suffix: str) -> list[str]:
    return [n for n in res.channels if n.endswith(suffix) and n.startswith("vehicle")]


def _group(res: SimulationResult, suffix: str) -> np.ndarray:
    names = _names(res, suffix)
    return np.vstack([res[n] for n in names]) if names else np.zeros((0, len(res.time)))


# ---------------------------------------------------------------------------- (a) linear vs nonlinear
@dataclass
class ModelComparison:
    """Linear against nonlinear magnets on one scenario: the two results and the table."""

    linear: SimulationResult
    nonlinear: SimulationResult
    table: Table

    def row(self, quantity: str) -> dict:
        return self.table.where(quantity=quantity)[0]


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a * a))) if a.size else float("nan")


def comparison_table(lin: SimulationResult, nl: SimulationResult) -> Table:
    """Peak |x| and RMS (over every channel of the group and all time) of each model, their
    relative differences (nonlinear / linear - 1) and the largest difference of the two
    histories relative to the linear peak, per quantity of :data:`GROUPS`."""
    rows = []
    for q, suffix, unit in GROUPS:
        a, b = _group(lin, suffix), _group(nl, suffix)
        if a.size == 0 or a.shape != b.shape:
            continue
        pa, pb, ra, rb = float(np.max(np.abs(a))), float(np.max(np.abs(b))), _rms(a), _rms(b)
        rows.append((q, unit, pa, pb, pb / pa - 1, ra, rb, rb / ra - 1, float(np.max(np.abs(b - a))) / pa))
    cols = ("quantity", "unit", "peak_linear", "peak_nonlinear", "peak_rel_diff", "rms_linear", "rms_nonlinear",
            "rms_rel_diff", "history_diff_rel")
    return Table(cols, ("-",) * len(cols), tuple(rows))  # values in the row's own unit (column 'unit')


def compare_models(sc: Scenario | None = None, p: Params | None = None,
                   param_sets: Mapping[str, Any] | None = None) -> ModelComparison:
    """Linear and nonlinear runs of ``sc`` (default the base case, with the gaps, currents,
    voltages and cabin recorded) and their :func:`comparison_table`.  ``param_sets`` apply
    to both (e.g. :data:`NO_LIMITS`)."""
    sc = sc or load_scenario(overrides={"scenario.output.vehicle_channels": list(STUDY_CHANNELS)})
    p = p or default_params()
    lin = run_case(sc, p, "linear", param_sets=param_sets)
    nl = run_case(sc, p, "nonlinear", param_sets=param_sets)
    return ModelComparison(lin, nl, comparison_table(lin, nl))


def amplitude_scaling(sc: Scenario | None = None, p: Params | None = None,
                      factors: Sequence[float] = (1.0, 0.5), quantity: str = "gap") -> Table:
    """The nonlinear - linear difference against the irregularity amplitude (the profile
    scaled by each factor; default scenario: the base case on a rigid track, so the
    irregularity is the only excitation; no limits and no contact, the plain Eqs. 18-19).
    The linear response at factor f is f times the one at factor 1 (exactly: the model is
    linear), so it is run once.  Columns: factor, the largest |nonlinear - linear| of the
    quantity's histories, that relative to the linear peak, and the ratio of each
    difference to the next factor's (~ (f_i / f_i+1)^2 for an O(eps^2) difference)."""
    from ..guideway.irregularity import IrregularityProfile

    sc = sc or load_scenario(overrides={"scenario.output.vehicle_channels": list(STUDY_CHANNELS),
                                        "scenario.layout.rigid_track": True})
    p = (p or default_params()).with_overrides(NO_LIMITS)
    base = IrregularityProfile.synthesize(p, sc.grade, sc.seed, sc.plates)
    suffix = dict((g[0], g[1]) for g in GROUPS)[quantity]
    lin = _group(run_case(sc, p, "linear", profile=base), suffix)
    peak = float(np.max(np.abs(lin)))
    diffs = []
    for f in factors:
        nl = _group(run_case(sc, p, "nonlinear", profile=ScaledProfile(base, f)), suffix)
        diffs.append(float(np.max(np.abs(nl - f * lin))))
    rows = []
    for i, (f, d) in enumerate(zip(factors, diffs)):
        ratio = d / diffs[i + 1] if i + 1 < len(diffs) else float("nan")
        rows.append((float(f), d, d / (f * peak), ratio))
    unit = dict((g[0], g[2]) for g in GROUPS)[quantity]
    return Table(("factor", "diff_max", "diff_rel", "ratio_to_next"), ("-", unit, "-", "-"), tuple(rows))


# ---------------------------------------------------------------------------- (b) the d_v = 24.2 m train
def train_scenario(speed_kmh: float, spacing_m: float = 24.2) -> Scenario:
    """The Sec. 5.3 train (``models/train_sec53.toml``: 10 vehicles over one 25 m girder) at
    ``spacing_m`` and ``speed_kmh``, gaps recorded (the voltages too, for the figure)."""
    from ..config.params import models_dir

    return load_scenario(models_dir() / "train_sec53.toml", {
        "scenario.vehicle_spacing_m": float(spacing_m), "scenario.speed_kmh": float(speed_kmh),
        "scenario.output.vehicle_channels": ["gaps"]})


def _train_row(speed: float, magnet: str, limit: str, res: SimulationResult, z_o: float) -> tuple:
    S = res.summary
    gaps = _group(res, ".gap")
    worst = int(np.argmin(gaps.min(axis=1))) if gaps.size else -1
    vehicle = _names(res, ".gap")[worst].split(".")[0] if worst >= 0 else ""
    nl = magnet != "linear"
    return (float(speed), magnet, limit, float(S["gap_min_m"]), float(S["gap_max_m"]), vehicle,
            outcome(res), int(S["contact_events"]) if nl else 0,
            float(S["contact_peak_force_N"]) if nl and S["contact_events"] else 0.0,
            float(S["voltage_saturation_time_s"]) if nl else float("nan"),
            float(S["girder_midspan_deflection_max_m"]),
            float(S.get("magnet_linearisation_error_max", float("nan"))) if not nl else float("nan"))


TRAIN_COLUMNS = (("speed_kmh", "km/h"), ("magnet_model", "-"), ("voltage_limit", "-"), ("gap_min", "m"),
                 ("gap_max", "m"), ("gap_min_vehicle", "-"), ("outcome", "-"), ("contact_events", "-"),
                 ("contact_peak_force", "N"), ("voltage_saturation_time", "s"), ("midspan_deflection_max", "m"),
                 ("linearisation_error_max", "-"))


def train_study(speeds_kmh: Iterable[float] = (420, 430, 440, 450, 460, 470), spacing_m: float = 24.2,
                p: Params | None = None, cases: Sequence[tuple[str, bool]] = (("linear", False), ("nonlinear", True)),
                on_run: Callable[[str], None] | None = None) -> Table:
    """Per speed and case (magnet model, voltage limit on?): the smallest and largest
    absolute gap of any sensor of any vehicle (and that vehicle), contact, the contact
    events and peak force and the voltage saturation time (nonlinear), the girder's peak
    midspan deflection and the linear run's validity figure."""
    p = p or default_params()
    z_o = p["vehicle.magnet.nominal_gap"]
    rows = []
    for v in speeds_kmh:
        sc = train_scenario(v, spacing_m)
        for magnet, vlimit in cases:
            sets = None if vlimit or magnet == "linear" else NO_VOLTAGE_LIMIT
            res = run_case(sc, p, magnet, param_sets=sets)
            limit = "-" if magnet == "linear" else ("on" if vlimit else "off")
            rows.append(_train_row(v, magnet, limit, res, z_o))
            if on_run:
                on_run(f"{v:g} km/h {magnet} limit {limit}")
    return Table(tuple(c for c, _ in TRAIN_COLUMNS), tuple(u for _, u in TRAIN_COLUMNS), tuple(rows))


# ---------------------------------------------------------------------------- (c) the rail step
def step_scenario(speed_kmh: float = 300.0, run_in_m: float = 30.0, run_out_m: float = 5.0,
                  ramp_length_m: float | None = None, dt_s: float = 1e-4, **sets: Any) -> Scenario:
    """The base case shortened for the step study: ``run_in_m`` of irregular ground (the
    20 m fade-in included), the 25 m girder with the joint at its first support, and
    ``run_out_m`` after it, with a time step that resolves the ramp (``dt_s``; 24 steps on
    the default 0.2 m ramp at 300 km/h, :data:`~maglev_ctrl.guideway.rail_step.MIN_STEPS_ON_RAMP`);
    ``sets`` are further ``scenario.*`` overrides (without the prefix)."""
    over = {"scenario.speed_kmh": float(speed_kmh), "scenario.dt_s": float(dt_s),
            "scenario.layout.run_in_m": float(run_in_m),
            "scenario.layout.run_out_m": float(run_out_m), "scenario.rail_step.position_m": float(run_in_m),
            "scenario.output.vehicle_channels": ["gaps"]}
    if ramp_length_m is not None:
        over["scenario.rail_step.ramp_length_m"] = float(ramp_length_m)
    over.update({f"scenario.{k}": v for k, v in sets.items()})
    return load_scenario(overrides=over)


@dataclass
class StepBisection:
    """The bracket of the largest step height without contact: ``ok`` (m, no contact) and
    ``fail`` (m, contact or divergence; inf if none was found up to the search limit), both
    signed like ``rail_step.height_m``; ``runs`` lists (height, :func:`outcome`, smallest
    gap, largest gap) in the order run."""

    sign: int
    ok: float
    fail: float
    tol: float
    runs: list[tuple[float, str, float, float]] = field(default_factory=list)

    @property
    def width(self) -> float:
        return abs(self.fail - self.ok)


def step_limit(sc: Scenario, p: Params, magnet: str = "nonlinear", param_sets: Mapping[str, Any] | None = None,
               sign: int = 1, tol: float = 1e-4, h_max: float = 0.016,
               on_run: Callable[[float, str], None] | None = None) -> StepBisection:
    """Bisection on the step height (``sign`` +1: the rail after the joint lower, the gap
    closes; -1: higher, the gap opens) for the largest |height| in [0, h_max] whose run rides
    through (:func:`outcome` "ok"), to within ``tol`` (m).  It assumes one threshold: every
    step below it rides through, every step above it does not.  The run without a step must be
    free of contact and the run at ``h_max`` must have one (else ``fail = inf``)."""
    if sign not in (1, -1) or not (0 < tol < h_max):
        raise ValueError(f"step_limit: sign {sign!r}, tol {tol!r}, h_max {h_max!r}; expected sign +1 or -1 and "
                         f"0 < tol < h_max")
    out = StepBisection(sign, 0.0, math.inf, tol)

    def contact(h: float) -> bool:
        res = run_case(sc, p, magnet, {"scenario.rail_step.height_m": sign * h}, param_sets)
        o = outcome(res)
        out.runs.append((sign * h, o, float(res.summary["gap_min_m"]), float(res.summary["gap_max_m"])))
        if on_run:
            on_run(sign * h, o)
        return o != "ok"

    if contact(0.0):
        raise ValueError("step_limit: the run without a step already has contact; no bracket")
    if not contact(h_max):
        return out
    lo, hi = 0.0, h_max
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if contact(mid) else (mid, hi)
    out.ok, out.fail = sign * lo, sign * hi
    return out


STEP_COLUMNS = (("controller", "-"), ("voltage_limit", "-"), ("direction", "-"), ("largest_ok", "m"),
                ("smallest_fail", "m"), ("tolerance", "m"), ("fail_outcome", "-"), ("runs", "-"))


def step_study(sc: Scenario | None = None, controllers: Sequence[str] = ("table3", "redesigned"),
               voltage_limits: Sequence[bool] = (True, False), signs: Sequence[int] = (1, -1),
               tol: float = 1e-4, h_max: float = 0.016,
               on_run: Callable[[str], None] | None = None) -> tuple[Table, dict]:
    """:func:`step_limit` of the nonlinear model for every controller (:func:`controller_params`),
    voltage limit on/off and step direction (+1: the rail after the joint lower, the gap
    closes; -1: higher, it opens) on ``sc`` (default :func:`step_scenario`).  Returns the
    table (one row per case, heights as |h| in m) and the :class:`StepBisection` per case
    ``(controller, limit, sign)``."""
    sc = sc or step_scenario()
    rows, cases = [], {}
    for ctl in controllers:
        p = controller_params(ctl)
        for vlim in voltage_limits:
            for sign in signs:
                def report(h, o, _c=(ctl, vlim)):
                    if on_run:
                        on_run(f"{_c[0]} limit {'on' if _c[1] else 'off'} h = {h * 1e3:+.3f} mm: {o}")
                b = step_limit(sc, p, "nonlinear", None if vlim else NO_VOLTAGE_LIMIT, sign, tol, h_max, report)
                cases[(ctl, vlim, sign)] = b
                at_fail = [r[1] for r in b.runs if r[0] == b.fail]
                rows.append((ctl, "on" if vlim else "off", "rail lower (gap closes)" if sign > 0 else
                             "rail higher (gap opens)", abs(b.ok), abs(b.fail), tol,
                             at_fail[0] if at_fail else "none up to h_max", len(b.runs)))
    return Table(tuple(c for c, _ in STEP_COLUMNS), tuple(u for _, u in STEP_COLUMNS), tuple(rows)), cases


# ---------------------------------------------------------------------------- figures
def _save(fig, path):
    if path is not None:
        from ..simulation.atomic import atomic_write as _aw

        path = Path(path)
        with _aw(path, "wb") as fh:
            fig.savefig(fh, format=path.suffix.lstrip(".") or "png", dpi=120)
    return fig


def plot_comparison(cmp: ModelComparison, path: str | Path | None = None,
                    names: Sequence[str] = ("bogie1.sensor1.gap", "bogie1.loop1.current", "bogie1.loop1.voltage",
                                            "cabin.acc_z")):
    """Fig. (a): the histories of both models against the first sensor's position."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.1 * len(names)), sharex=True)
    for ax, n in zip(np.atleast_1d(axes), names):
        ch = f"vehicle1.{n}"
        for res, style, lab in ((cmp.linear, "-", "linear"), (cmp.nonlinear, "--", "nonlinear")):
            ax.plot(res["vehicle1.position"], res[ch], style, lw=0.8, label=lab)
        ax.set_ylabel(f"{n}\n[{cmp.linear.units.get(ch, '-')}]", fontsize=8)
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(loc="upper left", fontsize=8)
    np.atleast_1d(axes)[-1].set_xlabel("position of the first sensor [m]")
    fig.suptitle("base case, 3D, 300 km/h: linear vs nonlinear magnets (deviations)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_train(table: Table, z_o: float, skid_gap: float, path: str | Path | None = None):
    """Fig. (b): smallest and largest gap per speed and case; contact or divergence marked."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    recs = table.records()
    for key in sorted({(r["magnet_model"], r["voltage_limit"]) for r in recs}):
        rr = [r for r in recs if (r["magnet_model"], r["voltage_limit"]) == key]
        v = [r["speed_kmh"] for r in rr]
        lab = key[0] + ("" if key[1] == "-" else f", voltage limit {key[1]}")
        line, = ax.plot(v, [1e3 * r["gap_min"] for r in rr], "o-", label=lab + ": smallest gap")
        ax.plot(v, [1e3 * min(r["gap_max"], 2.5 * skid_gap) for r in rr], "s:", color=line.get_color(),
                label=lab + ": largest gap")
        bad = [r for r in rr if r["outcome"] != "ok"]
        ax.plot([r["speed_kmh"] for r in bad], [1e3 * r["gap_min"] for r in bad], "x", color="r", ms=10, mew=2)
    ax.axhline(0, color="k", lw=0.8)
    ax.axhline(1e3 * z_o, color="gray", lw=0.6, ls="--")
    ax.axhline(1e3 * skid_gap, color="k", lw=0.8, ls="-.")
    ax.set_xlabel("speed [km/h]")
    ax.set_ylabel("absolute gap [mm]")
    ax.set_title("10 vehicles, d_v = 24.2 m, 25 m girder (red x: contact or divergence)", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def plot_steps(table: Table, path: str | Path | None = None):
    """Fig. (c): the bisection bracket of the largest rail step per case."""
    import matplotlib.pyplot as plt

    recs = table.records()
    fig, ax = plt.subplots(figsize=(8, 0.5 * len(recs) + 1.5))
    labels = [f"{r['controller']}, V limit {r['voltage_limit']}, {r['direction']}" for r in recs]
    y = np.arange(len(recs))
    ax.barh(y, [1e3 * r["largest_ok"] for r in recs], color="tab:green", label="rides over")
    ax.plot([1e3 * r["smallest_fail"] for r in recs], y, "r|", ms=14, mew=2, label="contact or divergence")
    ax.set_yticks(y, labels, fontsize=8)
    ax.set_xlabel("rail step height at the girder joint [mm]")
    ax.set_title("largest step ridden over without contact, 3D, 300 km/h, nonlinear magnets", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    return _save(fig, path)
